"""``python -m experiments.deepsea FIGURE [key=value ...]`` or ``... report``."""

import sys

from experiments.deepsea import main

sys.exit(main())
