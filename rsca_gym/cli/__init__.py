"""The command-line jobs, inside the package so an installed wheel can run them.

- ``rsca-train`` / ``python -m rsca_gym.train`` / ``python train.py``: ``rsca_gym.cli.train``
- ``rsca-evaluate`` / ``python -m rsca_gym.evaluate`` / ``python evaluate.py``: ``rsca_gym.cli.evaluate``

Each module exposes ``build_parser()`` and ``main(argv=None) -> int``; the entry points all call
the same ``main``.
"""
