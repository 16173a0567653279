"""`python -m soma_drake COMMAND ...`: see soma_drake.cli."""

import sys

from soma_drake.cli import main

sys.exit(main())
