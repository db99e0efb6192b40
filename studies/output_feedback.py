"""Design card: runs :mod:`workbench.studies.output_feedback`.

Usage::

    python studies/output_feedback.py --help
"""

import sys

from workbench.studies.output_feedback import main

if __name__ == "__main__":
    sys.exit(main())
