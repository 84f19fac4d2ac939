"""``python -m mitsuspray.cli``: the same as the ``mitsuspray`` command."""

import sys

from mitsuspray.cli import main

sys.exit(main())
