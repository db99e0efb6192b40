"""Design card: runs :mod:`workbench.studies.hydraulic`.

Usage::

    python studies/hydraulic.py --help
"""

import sys

from workbench.studies.hydraulic import main

if __name__ == "__main__":
    sys.exit(main())
