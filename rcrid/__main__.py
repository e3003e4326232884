"""``python -m rcrid`` runs the command-line interface."""

import sys

from rcrid.cli import main

sys.exit(main())
