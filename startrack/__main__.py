"""``python -m startrack`` runs the command line."""

import sys

from startrack.cli import main

__all__: list = []

if __name__ == "__main__":
    sys.exit(main())
