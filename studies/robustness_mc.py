"""Design card: runs :mod:`workbench.studies.robustness_mc`.

Usage::

    python studies/robustness_mc.py --help
"""

import sys

from workbench.studies.robustness_mc import main

if __name__ == "__main__":
    sys.exit(main())
