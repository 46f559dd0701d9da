"""``python -m afmgen.cli``: the ``afmgen`` command."""

import sys

from afmgen.cli import main

sys.exit(main())
