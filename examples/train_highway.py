"""Train PPO (stable-baselines3, the env's own observation) on a highway-env env with and without
the shield, and count what happens while it learns.

    python examples/train_highway.py --env racetrack-v1 --filter rsca --timesteps 20000 --out runs/racetrack_rsca
    python examples/train_highway.py --env highway-v0 --filter none --timesteps 20000 --out runs/highway_none

Each run writes ``model.zip``, ``log.csv`` (per rollout: crashes, off-road steps, intervention
rate, breaches, acceleration clips, mean return and speed) and ``summary.json`` (strict JSON: a
missing value is null) into ``--out``, and prints one line per rollout while it learns. The envs:
racetrack-v1 as it comes (``--policy-frequency`` 5, one IDM car; 15 Hz works too, a fit is
shipped for both, see the README) under ``HighwayRacetrackAdapter``; highway-v0 with
``ContinuousAction`` (acceleration and steering), 1, 5 or 15 Hz, with ``--vehicles`` other vehicles
(default 0; with traffic ``HighwayEnvAdapter`` runs the RSCA with the fail-safe shield as its
guard, ``--filter following`` the fail-safe shield alone). Both with 40 s episodes. Ctrl-C stops the
run and keeps the model and the log so far. One torch thread per process by default: with
SubprocVecEnv workers, torch's own threads fight them for the cores (6x slower measured on 2).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import multiprocessing
import signal
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

from rsca_gym.cli._args import CLIParser, nonneg_float, positive_int, seed_int

# torch, stable-baselines3 and highway-env (seconds to import) are imported once the flags are
# checked: a bad flag is refused at once

# each env's configuration (and the policy frequency of --policy-frequency) and the frequencies it takes
CONFIGS = {
    "racetrack-v1": ({"other_vehicles": 1, "duration": 40}, (5, 15)),
    "highway-v0": ({"action": {"type": "ContinuousAction"}, "vehicles_count": 0, "duration": 40}, (1, 5, 15)),
}


def make_env(
    shielded: bool | str,
    policy_frequency: int = 5,
    env_id: str = "racetrack-v1",
    penalties=(0.0, 0.0),
    scale_steering: bool = False,
    vehicles: int = 0,
):
    """``shielded``: ``True`` (the RSCA), ``"following"`` (``FollowingWrapper``), ``"passive"`` (its
    accounting of collisions by fault, the agent's actions sent unchanged) or ``False``."""

    def _init():
        import gymnasium as gym
        import highway_env  # noqa: F401  (registers racetrack-v1 and highway-v0)
        from stable_baselines3.common.monitor import Monitor

        from rsca_gym import SafetyWrapper
        from rsca_gym.adapters.highway import FollowingWrapper, HighwayEnvAdapter, HighwayRacetrackAdapter

        warnings.simplefilter("ignore")
        if multiprocessing.parent_process() is not None:  # a SubprocVecEnv worker: Ctrl-C is the main process's
            signal.signal(signal.SIGINT, signal.SIG_IGN)
        config = {**CONFIGS[env_id][0], "policy_frequency": policy_frequency}
        if env_id == "highway-v0":
            config["vehicles_count"] = vehicles
        env = gym.make(env_id, config=config)
        if shielded in ("following", "passive"):
            env = FollowingWrapper(env, passive=shielded == "passive")
        elif shielded:
            adapter = HighwayRacetrackAdapter() if env_id == "racetrack-v1" else HighwayEnvAdapter()
            env = SafetyWrapper(
                env, adapter=adapter, intervention_penalty=penalties[0], intervention_step_penalty=penalties[1]
            )
        if scale_steering:  # the agent's steering action [-1, 1] onto the shield's slip bound at reset
            probe = gym.make(env_id, config={**CONFIGS[env_id][0], "policy_frequency": policy_frequency})
            probe.reset(seed=0)
            ad = HighwayEnvAdapter()
            ad.on_reset(probe, None, {})
            _, U = ad.shield_boxes(probe)
            scale = np.array([1.0, float(ad.action_for(ad.steering_of(U.ub))[0])])
            env = gym.wrappers.TransformAction(env, lambda a: np.asarray(a, dtype=np.float64) * scale, env.action_space)
        return Monitor(env)

    return _init


def rollout_stats():
    """The SB3 callback that counts, per rollout, crashes, off-road steps, intervened steps,
    breaches, episodes and their mean return (``rows``), and prints a line for each."""
    from stable_baselines3.common.callbacks import BaseCallback

    class RacetrackStats(BaseCallback):
        """Per rollout: crashes, off-road steps, intervened steps, breaches, episodes and their mean return."""

        def __init__(self) -> None:
            super().__init__()
            self.rows: list[dict] = []
            self.totals = {"crashes": 0, "off_road": 0, "at_fault": 0}
            self._new()

        def _new(self) -> None:
            self._c = {"steps": 0, "crashes": 0, "off_road": 0, "intervened": 0, "breaches": 0, "acc_clipped": 0}
            self._c["at_fault"] = 0
            self._c.update(returns=[], speed=0.0)

        def _on_rollout_start(self) -> None:
            self._new()

        def _on_step(self) -> bool:
            for info in self.locals["infos"]:
                c = self._c
                c["steps"] += 1
                c["crashes"] += bool(info.get("crashed", False))
                c["off_road"] += not bool(info.get("rewards", {}).get("on_road_reward", True))
                c["speed"] += float(info.get("speed", 0.0))
                sh = info.get("shield")
                if sh is not None and "collisions" in sh:  # FollowingWrapper's report
                    c["intervened"] += sh["clipped"] and not sh["passive"]
                    c["breaches"] += len(sh["breaches"]) + sh["ego_breach"]
                    c["at_fault"] += sum(col.ego_at_fault for col in sh["collisions"])
                elif sh is not None:
                    c["intervened"] += sh["intervened"]
                    c["breaches"] += sh["assumption_breach"]
                    c["acc_clipped"] += sh["acceleration_clipped"]
                    c["at_fault"] += sum(col.ego_at_fault for col in sh.get("guard", {}).get("collisions", []))
                if "episode" in info:
                    c["returns"].append(float(info["episode"]["r"]))
            return True

        def _on_rollout_end(self) -> None:
            c = self._c
            if not c["steps"]:
                return
            self.totals["crashes"] += c["crashes"]
            self.totals["off_road"] += c["off_road"]
            self.totals["at_fault"] += c["at_fault"]
            self.rows.append(
                {
                    "timesteps": int(self.num_timesteps),
                    "crashes": c["crashes"],
                    "at_fault": c["at_fault"],
                    "off_road_steps": c["off_road"],
                    "intervention_rate": c["intervened"] / max(c["steps"], 1),
                    "breaches": c["breaches"],
                    "acceleration_clipped_rate": c["acc_clipped"] / max(c["steps"], 1),
                    "mean_speed": c["speed"] / max(c["steps"], 1),
                    "episodes": len(c["returns"]),
                    "mean_return": float(np.mean(c["returns"])) if c["returns"] else None,
                }
            )
            r = self.rows[-1]
            ret = "-" if r["mean_return"] is None else f"{r['mean_return']:.1f}"
            print(
                f"{r['timesteps']:>8d} steps  crashes {r['crashes']:3d} (at fault {r['at_fault']})  off-road {r['off_road_steps']:4d}  "
                f"intervened {100 * r['intervention_rate']:5.1f} %  breaches {r['breaches']:3d}  "
                f"episodes {r['episodes']:3d}  mean return {ret}  mean speed {r['mean_speed']:.1f} m/s",
                flush=True,
            )

    return RacetrackStats()


def parse(argv: list[str] | None = None, default_env: str = "racetrack-v1") -> argparse.Namespace:
    p = CLIParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument(
        "--env",
        choices=sorted(CONFIGS),
        default=default_env,
        help=f"the highway-env env (default {default_env})",
    )
    p.add_argument(
        "--filter",
        choices=["rsca", "following", "none"],
        default="rsca",
        help="shield the agent (rsca; following: highway-v0 in traffic, FollowingWrapper) or not (default rsca)",
    )
    p.add_argument(
        "--vehicles",
        type=int,
        default=None,
        help="highway-v0: other vehicles (default 0; 50, highway-v0's own, with --filter following)",
    )
    p.add_argument(
        "--timesteps", type=positive_int, default=20_000, help="environment steps to learn for (default 20000)"
    )
    p.add_argument(
        "--n-envs", type=positive_int, default=2, help="parallel envs; >1 runs SubprocVecEnv workers (default 2)"
    )
    p.add_argument("--seed", type=seed_int, default=0, help="seed of the envs and of PPO (default 0)")
    p.add_argument(
        "--policy-frequency",
        type=int,
        choices=[1, 5, 15],
        default=5,
        help="actions per second: 5 or 15 on racetrack-v1 (5 its own); 1 (its own), 5 or 15 on highway-v0 (default 5)",
    )
    p.add_argument(
        "--out", type=Path, default=None, help="output folder (default runs/ENV_FILTER, e.g. runs/racetrack_rsca)"
    )
    p.add_argument("--overwrite", action="store_true", help="replace the files of an existing --out folder")
    p.add_argument(
        "--scale-steering",
        action="store_true",
        help="highway-v0: map the steering action [-1, 1] onto the shield's slip bound (a fifth of the range at 5 Hz)",
    )
    p.add_argument(
        "--intervention-penalty",
        type=nonneg_float,
        default=0.0,
        help="shielded: reward -= this * |a_applied - a_agent| on intervened steps (default 0)",
    )
    p.add_argument(
        "--intervention-step-penalty",
        type=nonneg_float,
        default=0.0,
        help="shielded: reward -= this on every intervened step (default 0)",
    )
    p.add_argument(
        "--torch-threads", type=int, default=1, help="torch threads per process; 0 keeps torch's default (default 1)"
    )
    a = p.parse_args(argv)
    if a.scale_steering and a.env != "highway-v0":
        p.error("--scale-steering is for --env highway-v0")
    if (a.filter == "following" or a.vehicles is not None) and a.env != "highway-v0":
        p.error("--filter following and --vehicles are for --env highway-v0")
    if a.vehicles is None:
        a.vehicles = 50 if a.filter == "following" else 0
    if a.vehicles < 0:
        p.error(f"--vehicles must be >= 0, got {a.vehicles}")
    if a.scale_steering and a.filter == "following":
        p.error("--scale-steering is for --filter rsca")
    if a.out is None:
        a.out = Path("runs") / f"{a.env.split('-')[0]}_{a.filter}"
    if a.policy_frequency not in CONFIGS[a.env][1]:
        p.error(f"--policy-frequency {a.policy_frequency} is not one of {a.env}'s: {CONFIGS[a.env][1]}")
    if a.torch_threads < 0:
        p.error(f"--torch-threads must be >= 0, got {a.torch_threads}")
    if a.out.exists() and not a.out.is_dir():
        p.error(f"--out {a.out} is a file: give a folder")
    if a.out.is_dir() and any(a.out.iterdir()) and not a.overwrite:
        p.error(f"--out {a.out} exists and is not empty: pass --overwrite to replace its files")
    parent = a.out
    while not parent.exists():
        parent = parent.parent
    try:  # a probe file: nothing is learned for a result that cannot be written
        tempfile.TemporaryFile(dir=parent).close()
    except OSError as exc:
        p.error(f"--out {a.out}: cannot write into {parent} ({exc.strerror or exc})")
    return a


def _finite(v):
    return v if not isinstance(v, float) or math.isfinite(v) else None


def main(argv: list[str] | None = None, default_env: str = "racetrack-v1") -> int:
    a = parse(argv, default_env)
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    if a.torch_threads:
        import torch

        torch.set_num_threads(a.torch_threads)
    penalties = (a.intervention_penalty, a.intervention_step_penalty)
    mode = {"rsca": True, "following": "following", "none": "passive" if a.vehicles else False}[a.filter]
    fns = [make_env(mode, a.policy_frequency, a.env, penalties, a.scale_steering, a.vehicles) for _ in range(a.n_envs)]
    hz = a.policy_frequency
    print(f"{a.env} at {hz} Hz, {a.n_envs} env(s), filter {a.filter}: building the envs ...", flush=True)
    venv = SubprocVecEnv(fns) if a.n_envs > 1 else DummyVecEnv(fns)
    venv.seed(a.seed)
    model = PPO("MlpPolicy", venv, n_steps=512, batch_size=128, seed=a.seed, device="cpu", verbose=0)
    cb = rollout_stats()
    t0 = time.perf_counter()
    interrupted = False
    print(f"learning {a.timesteps} steps (a line per rollout of {512 * a.n_envs} steps) ...", flush=True)
    try:
        model.learn(a.timesteps, callback=cb)
    except KeyboardInterrupt:
        interrupted = True
    wall = time.perf_counter() - t0
    try:
        venv.close()
    except (BrokenPipeError, EOFError, ConnectionResetError):  # workers already gone after Ctrl-C
        pass
    a.out.mkdir(parents=True, exist_ok=True)
    model.save(a.out / "model.zip")
    if cb.rows:
        with open(a.out / "log.csv", "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(cb.rows[0]))
            w.writeheader()
            w.writerows(cb.rows)
    summary = {
        "env": a.env,
        "filter": a.filter,
        "status": "interrupted" if interrupted else "finished",
        "timesteps": int(model.num_timesteps),
        "wall_time_s": wall,
        "steps_per_s": model.num_timesteps / max(wall, 1e-9),
        "torch_threads": a.torch_threads,
        "intervention_penalty": a.intervention_penalty,
        "intervention_step_penalty": a.intervention_step_penalty,
        "scale_steering": a.scale_steering,
        "policy_frequency": a.policy_frequency,
        "vehicles": a.vehicles if a.env == "highway-v0" else None,
        "crashes_while_learning": cb.totals["crashes"],
        "at_fault_crashes_while_learning": cb.totals["at_fault"],
        "off_road_steps_while_learning": cb.totals["off_road"],
        "first_intervention_rate": cb.rows[0]["intervention_rate"] if cb.rows else None,
        "last_intervention_rate": cb.rows[-1]["intervention_rate"] if cb.rows else None,
        "breaches": sum(r["breaches"] for r in cb.rows),
        "final_mean_return": cb.rows[-1]["mean_return"] if cb.rows else None,
        "final_mean_speed": cb.rows[-1]["mean_speed"] if cb.rows else None,
        "acceleration_clipped_rate_last": cb.rows[-1]["acceleration_clipped_rate"] if cb.rows else None,
    }
    summary = {k: _finite(v) for k, v in summary.items()}
    (a.out / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=False))
    if interrupted:
        print(f"interrupted after {model.num_timesteps} steps: model and log so far in {a.out}", file=sys.stderr)
        print(f"rerun with --out {a.out} --overwrite to start again", file=sys.stderr)
        return 130
    print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
