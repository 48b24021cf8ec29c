"""``python -m rsca_gym.train``: the same job as ``rsca-train`` (see ``rsca_gym.cli.train``)."""

import sys

from rsca_gym.cli.train import main

if __name__ == "__main__":
    sys.exit(main())
