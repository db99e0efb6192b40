"""Design card: runs :mod:`workbench.studies.tuning`.

Usage::

    python studies/tuning.py --help
"""

import sys

from workbench.studies.tuning import main

if __name__ == "__main__":
    sys.exit(main())
