"""Design card: runs :mod:`workbench.studies.paper_reproduction`.

Usage::

    python studies/paper_reproduction.py --help
"""

import sys

from workbench.studies.paper_reproduction import main

if __name__ == "__main__":
    sys.exit(main())
