"""Design card: runs :mod:`workbench.studies.margins_map`.

Usage::

    python studies/margins_map.py --help
"""

import sys

from workbench.studies.margins_map import main

if __name__ == "__main__":
    sys.exit(main())
