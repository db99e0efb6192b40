"""Design card: runs :mod:`workbench.studies.realistic_boom`.

Usage::

    python studies/realistic_boom.py --help
"""

import sys

from workbench.studies.realistic_boom import main

if __name__ == "__main__":
    sys.exit(main())
