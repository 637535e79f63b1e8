"""``python -m tuner.cli``: the ``aligntune`` console script."""

from __future__ import annotations

import sys

from tuner.cli.main import main

sys.exit(main())
