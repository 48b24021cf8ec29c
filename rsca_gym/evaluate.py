"""``python -m rsca_gym.evaluate``: the same job as ``rsca-evaluate`` (see ``rsca_gym.cli.evaluate``). Why this shim exists: ``rsca_gym/cli/__init__.py``."""

import sys

from rsca_gym.cli.evaluate import main

if __name__ == "__main__":
    sys.exit(main())
