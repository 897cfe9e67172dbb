"""``python -m annfw``: the same command line as the ``annfw`` script."""

import sys

from annfw.cli import main

sys.exit(main())
