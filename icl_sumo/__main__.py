"""``python -m icl_sumo``: the command line (see :mod:`icl_sumo.cli`)."""

import sys

from .cli import main

sys.exit(main())
