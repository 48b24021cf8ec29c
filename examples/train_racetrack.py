"""Train PPO (stable-baselines3, the env's own occupancy-grid observation) on ``racetrack-v0`` with
and without the shield, and count what happens while it learns.

Run: ``python examples/train_racetrack.py --filter rsca --timesteps 20000 --out runs/racetrack_rsca``
and the same with ``--filter none``; each writes ``log.csv`` (per rollout: crashes, off-road steps,
intervention rate, breaches, mean return) and ``summary.json``. The env runs at ``policy_frequency``
15 (what the shield needs, see the README) with one IDM car and 40 s episodes.
"""

from __future__ import annotations

import argparse
import csv
import json
import time
import warnings
from pathlib import Path

import gymnasium as gym
import highway_env  # noqa: F401  (registers racetrack-v0)
import numpy as np
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

from rsca_gym import SafetyWrapper
from rsca_gym.adapters.highway import HighwayRacetrackAdapter

CONFIG = {"policy_frequency": 15, "other_vehicles": 1, "duration": 40}


def make_env(shielded: bool):
    def _init():
        warnings.simplefilter("ignore")
        env = gym.make("racetrack-v0", config=CONFIG)
        if shielded:
            env = SafetyWrapper(env, adapter=HighwayRacetrackAdapter())
        return Monitor(env)

    return _init


class RacetrackStats(BaseCallback):
    """Per rollout: crashes, off-road steps, intervened steps, breaches, episodes and their mean return."""

    def __init__(self) -> None:
        super().__init__()
        self.rows: list[dict] = []
        self.totals = {"crashes": 0, "off_road": 0}
        self._new()

    def _new(self) -> None:
        self._c = {"steps": 0, "crashes": 0, "off_road": 0, "intervened": 0, "breaches": 0, "returns": []}

    def _on_rollout_start(self) -> None:
        self._new()

    def _on_step(self) -> bool:
        for info in self.locals["infos"]:
            c = self._c
            c["steps"] += 1
            c["crashes"] += bool(info.get("crashed", False))
            c["off_road"] += not bool(info.get("rewards", {}).get("on_road_reward", True))
            sh = info.get("shield")
            if sh is not None:
                c["intervened"] += sh["intervened"]
                c["breaches"] += sh["assumption_breach"]
            if "episode" in info:
                c["returns"].append(float(info["episode"]["r"]))
        return True

    def _on_rollout_end(self) -> None:
        c = self._c
        self.totals["crashes"] += c["crashes"]
        self.totals["off_road"] += c["off_road"]
        self.rows.append(
            {
                "timesteps": int(self.num_timesteps),
                "crashes": c["crashes"],
                "off_road_steps": c["off_road"],
                "intervention_rate": c["intervened"] / max(c["steps"], 1),
                "breaches": c["breaches"],
                "episodes": len(c["returns"]),
                "mean_return": float(np.mean(c["returns"])) if c["returns"] else float("nan"),
            }
        )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--filter", choices=["rsca", "none"], default="rsca")
    p.add_argument("--timesteps", type=int, default=20_000)
    p.add_argument("--n-envs", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=Path("runs/racetrack_rsca"))
    a = p.parse_args()
    if a.timesteps < 1:
        p.error(f"--timesteps must be >= 1, got {a.timesteps}")
    if a.n_envs < 1:
        p.error(f"--n-envs must be >= 1, got {a.n_envs}")
    a.out.mkdir(parents=True, exist_ok=True)
    fns = [make_env(a.filter == "rsca") for _ in range(a.n_envs)]
    venv = SubprocVecEnv(fns) if a.n_envs > 1 else DummyVecEnv(fns)
    venv.seed(a.seed)
    model = PPO("MlpPolicy", venv, n_steps=512, batch_size=128, seed=a.seed, device="cpu", verbose=0)
    cb = RacetrackStats()
    t0 = time.perf_counter()
    model.learn(a.timesteps, callback=cb)
    wall = time.perf_counter() - t0
    venv.close()
    model.save(a.out / "model.zip")
    with open(a.out / "log.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(cb.rows[0]))
        w.writeheader()
        w.writerows(cb.rows)
    summary = {
        "filter": a.filter,
        "timesteps": int(model.num_timesteps),
        "wall_time_s": wall,
        "steps_per_s": model.num_timesteps / wall,
        "crashes_while_learning": cb.totals["crashes"],
        "off_road_steps_while_learning": cb.totals["off_road"],
        "first_intervention_rate": cb.rows[0]["intervention_rate"],
        "last_intervention_rate": cb.rows[-1]["intervention_rate"],
        "breaches": sum(r["breaches"] for r in cb.rows),
        "final_mean_return": cb.rows[-1]["mean_return"],
    }
    (a.out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
