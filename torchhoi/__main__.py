"""``python -m torchhoi``: the command line (see :mod:`torchhoi.cli`)."""
import sys

from .cli import main

sys.exit(main())
