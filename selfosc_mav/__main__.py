"""``python -m selfosc_mav``: the command line of :mod:`selfosc_mav.cli`."""

import sys

from selfosc_mav.cli import main

sys.exit(main())
