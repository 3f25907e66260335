"""`python -m sitl_stub`: run the SITL stub (see sitl_stub/cli.py)."""

import sys

from .cli import main

sys.exit(main())
