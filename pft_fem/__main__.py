"""``python -m pft_fem`` is the ``pft`` command."""

import sys

from .cli import main

sys.exit(main())
