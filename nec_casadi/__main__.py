"""``python -m nec_casadi`` is the ``nec`` command."""

import sys

from .cli import main

sys.exit(main())
