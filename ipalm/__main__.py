"""``python -m ipalm``: the ``ipalm`` command."""

import sys

from ipalm.cli import main

sys.exit(main())
