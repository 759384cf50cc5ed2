"""``python -m tuning ...``: the same as ``sb3-hcmix tune ...``."""

import sys

from tuning.cli import main

sys.exit(main())
