"""`python -m maskcontrol ...` runs the command line (also under `torchrun -m maskcontrol`)."""

import sys

from maskcontrol.apps.cli import main

sys.exit(main())
