"""The CLI commands, one module each (``register(subparsers)``), and their shared options; see :mod:`startrack.cli`."""

__all__: list = []
