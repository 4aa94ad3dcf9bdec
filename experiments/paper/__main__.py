"""``python -m experiments.paper FIGURE [key=value ...]``."""

import sys

from experiments.paper import main

sys.exit(main())
