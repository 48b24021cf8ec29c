"""Train PPO on ``racetrack-v1`` with and without the shield: ``examples/train_highway.py`` with
``--env racetrack-v1`` as the default (every flag and output is described there).

    python examples/train_racetrack.py --filter rsca --timesteps 20000 --out runs/racetrack_rsca
    python examples/train_racetrack.py --filter none --timesteps 20000 --out runs/racetrack_none
"""

from __future__ import annotations

from train_highway import main

if __name__ == "__main__":
    raise SystemExit(main(default_env="racetrack-v1"))
