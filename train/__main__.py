"""``python -m train`` is the ``ema-degradation`` console script."""

import sys

from .cli import main

sys.exit(main())
