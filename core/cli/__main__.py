"""``python -m flatslip.core.cli``."""

import sys

from flatslip.core.cli import main

sys.exit(main())
