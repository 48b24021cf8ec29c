"""The command-line jobs: ``train`` (PPO under the shield) and ``evaluate`` (the paper's experiment).

Each job has one ``main`` here and four ways in, each kept for a reason:

==============================  ===========================================================  =================
entry                           why it exists                                                file
==============================  ===========================================================  =================
``rsca-train``, ``rsca-evaluate``  console scripts of an installed wheel (``[project.scripts]``)   pyproject.toml
``python -m rsca_gym.train``    the same without scripts on PATH (a venv not activated, CI)      rsca_gym/train.py
``python train.py``             the README's quick start from a checkout, as the design names it  train.py
``python -m rsca_gym.cli.train``  the module itself (what the other three call)                 rsca_gym/cli/train.py
==============================  ===========================================================  =================

(and the same for ``evaluate``). The shims hold no logic: each imports ``main`` and exits with it.
"""
