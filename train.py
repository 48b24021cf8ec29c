"""``python train.py``: the same job as ``rsca-train`` from a checkout (see ``rsca_gym/cli/train.py``). Why this shim exists: ``rsca_gym/cli/__init__.py``."""

import sys

from rsca_gym.cli.train import main

if __name__ == "__main__":
    sys.exit(main())
