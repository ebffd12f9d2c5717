"""``python -m holostream.cli``: the ``holostream`` command."""

import sys

from holostream.cli import main

sys.exit(main())
