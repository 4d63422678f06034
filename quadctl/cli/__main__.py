"""``python -m quadctl.cli …``: the ``quadctl`` command."""

import sys

from quadctl.cli import main

sys.exit(main())
