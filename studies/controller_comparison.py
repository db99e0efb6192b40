"""Design card: runs :mod:`workbench.studies.controller_comparison`.

Usage::

    python studies/controller_comparison.py --help
"""

import sys

from workbench.studies.controller_comparison import main

if __name__ == "__main__":
    sys.exit(main())
