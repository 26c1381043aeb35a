"""``python -m flatslip.core.benchmark``."""

import sys

from flatslip.core.benchmark import main

sys.exit(main())
