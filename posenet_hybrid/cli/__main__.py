"""``python -m posenet_hybrid.cli ...`` is ``posenet-hybrid ...``."""

import sys

from . import main

sys.exit(main())
