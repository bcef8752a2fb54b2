"""``python -m grinding_force_estimator`` is the ``gfe`` command."""

import sys

from grinding_force_estimator.cli import main

if __name__ == '__main__':
    sys.exit(main())
