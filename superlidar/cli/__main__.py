"""`python -m superlidar.cli <command> ...` (also what torchrun launches for DDP training)."""

import sys

from superlidar.cli import main

sys.exit(main())
