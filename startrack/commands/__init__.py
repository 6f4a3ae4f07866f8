"""CLI commands, one module each; see startrack.cli."""
