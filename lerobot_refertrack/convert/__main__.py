"""``python -m lerobot_refertrack.convert``: the same as ``refertrack-convert``."""

import sys

from lerobot_refertrack.convert.cli import main

sys.exit(main())
