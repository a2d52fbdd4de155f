"""``python -m diffgz`` is the ``diffgz`` command."""

import sys

from .cli import main

sys.exit(main())
