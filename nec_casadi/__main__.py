"""``python -m nec_casadi`` is the ``nec`` command."""

import sys

from nec_casadi.cli.main import main

sys.exit(main())
