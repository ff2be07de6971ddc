"""``python -m nsb``: the same command line as ``nsb`` (see :mod:`nsb.cli`)."""

import sys

from nsb.cli import main

sys.exit(main())
