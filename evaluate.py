"""``python evaluate.py``: the same job as ``rsca-evaluate`` from a checkout (see ``rsca_gym/cli/evaluate.py``). Why this shim exists: ``rsca_gym/cli/__init__.py``."""

import sys

from rsca_gym.cli.evaluate import main

if __name__ == "__main__":
    sys.exit(main())
