"""``python -m daemon`` is ``intentd``."""

import sys

from daemon.apps.cli import main

sys.exit(main())
