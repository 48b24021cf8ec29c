"""``python train.py``: the same job as ``rsca-train`` from a checkout (see ``rsca_gym/cli/train.py``)."""

import sys

from rsca_gym.cli.train import main

if __name__ == "__main__":
    sys.exit(main())
