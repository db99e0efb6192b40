"""Design card: runs :mod:`workbench.studies.robustness_mc` (same flags as ``workbench study``).

Usage::

    python studies/robustness_mc.py --help
"""

import sys

from workbench.studies.robustness_mc import main

if __name__ == "__main__":
    sys.exit(main())
