"""``python -m startrack`` runs the command line."""

import sys

from startrack.cli import main

sys.exit(main())
