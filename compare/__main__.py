"""``python -m compare``: the ``us-compare`` command line (:mod:`compare.cli`)."""

import sys

from compare.cli import main

sys.exit(main())
