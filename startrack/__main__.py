"""``python -m startrack`` runs the command line."""

import sys

try:
    from startrack.cli import main
except KeyboardInterrupt:  # Ctrl-C while the package loads: the same one line as during a command
    print("startrack: interrupted", file=sys.stderr)
    sys.exit(130)

__all__: list = []

if __name__ == "__main__":
    sys.exit(main())
