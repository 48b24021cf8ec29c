"""Train a PPO driver (stable-baselines3) on rsca_gym/LaneKeeping-v0 under the SafetyWrapper.

The agent never leaves the road or hits an obstacle, not even while it is still learning: every
action goes through the shield (``--filter rsca``, the default). Examples:

    python train.py                                   # a few minutes on 2 cores
    python train.py --timesteps 200000 --n-envs 2 --out runs/ppo_rsca
    python train.py --filter none --out runs/ppo_unshielded   # the comparison

Writes to ``--out``: ``model.zip``, ``vecnormalize.pkl`` (with ``--normalize``), ``config.json``
(every flag), ``training_log.csv`` (one row per rollout: intervention rate, detections per
episode, violations, return, solve time), ``training.png``, and a TensorBoard log in ``tb/``.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from pathlib import Path


def parse_speed(text: str) -> tuple[float, float]:
    """ "12" -> (12, 12); "5:20" -> (5, 20)."""
    try:
        parts = [float(p) for p in text.split(":")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--speed must be a number or lo:hi in m/s, got {text!r}") from None
    if len(parts) == 1:
        parts = parts * 2
    if len(parts) != 2 or not (0 < parts[0] <= parts[1]):
        raise argparse.ArgumentTypeError(f"--speed must be a positive number or lo:hi with lo <= hi, got {text!r}")
    return parts[0], parts[1]


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--filter", choices=["rsca", "sca", "none"], default="rsca", help="safety filter (default rsca)")
    ap.add_argument(
        "--handback",
        choices=["certified", "never"],
        default="certified",
        help="give control back once the agent is certified again (default) or never",
    )
    ap.add_argument("--timesteps", type=int, default=30_000, help="total environment steps (default 30000)")
    ap.add_argument("--n-envs", type=int, default=2, help="parallel envs; SubprocVecEnv when > 1 (default 2)")
    ap.add_argument("--seed", type=int, default=0, help="seed of everything (default 0)")
    ap.add_argument(
        "--disturbance",
        type=float,
        default=None,
        help="disturbance bound |d_i| <= d; default: the paper's 1e-2/1e-3/1e-4 drawn per episode",
    )
    ap.add_argument(
        "--disturbance-mode",
        choices=["uniform", "vertex"],
        default="uniform",
        help="how d_k is drawn in the box (default uniform, the paper)",
    )
    ap.add_argument(
        "--speed", type=parse_speed, default=(5.0, 20.0), help="fixed speed '12' or range '5:20' m/s (default 5:20)"
    )
    ap.add_argument(
        "--speed-resolution",
        type=float,
        default=1.0,
        help="speeds are rounded to this (m/s) so shield designs are shared and cached (default 1)",
    )
    ap.add_argument(
        "--scenario",
        choices=["paper", "showcase"],
        default="paper",
        help="obstacles: the paper's random obstacle per episode (default) or the fixed showcase",
    )
    ap.add_argument(
        "--intervention-penalty",
        type=float,
        default=1.0,
        help="reward -= this * |a_applied - a_agent| on intervened steps (default 1.0)",
    )
    ap.add_argument(
        "--intervention-step-penalty",
        type=float,
        default=0.2,
        help="reward -= this on every intervened step (default 0.2)",
    )
    ap.add_argument("--normalize", action="store_true", help="VecNormalize rewards and observations")
    ap.add_argument("--learning-rate", type=float, default=3e-4, help="PPO learning rate (default 3e-4)")
    ap.add_argument("--n-steps", type=int, default=1024, help="PPO rollout length per env (default 1024)")
    ap.add_argument("--out", type=Path, default=Path("runs/ppo_rsca"), help="output folder (default runs/ppo_rsca)")
    ap.add_argument("--no-progress-bar", action="store_true", help="hide the progress bar")
    ap.add_argument("--device", default="cpu", help="torch device (default cpu)")
    return ap


def make_env_fn(args, rank: int):
    def _init():
        from stable_baselines3.common.monitor import Monitor

        from rsca_gym import SafetyWrapper
        from rsca_gym.envs import LaneKeepingEnv
        from rsca_gym.scenarios import PaperScenarioSampler, showcase_scenario

        if args.scenario == "showcase":
            env = LaneKeepingEnv(showcase_scenario(args.disturbance or 1e-2), disturbance_mode=args.disturbance_mode)
        else:
            sampler = PaperScenarioSampler(
                level=args.disturbance, speed_range=tuple(args.speed), speed_resolution=args.speed_resolution
            )
            env = LaneKeepingEnv(scenario_sampler=sampler, disturbance_mode=args.disturbance_mode)
        env = SafetyWrapper(
            env,
            filter=args.filter,
            handback=args.handback,
            intervention_penalty=args.intervention_penalty,
            intervention_step_penalty=args.intervention_step_penalty,
        )
        return Monitor(env)

    return _init


def train(args):
    """Run one training; returns ``(summary, model)`` (the summary is also in ``summary.json``)."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecNormalize

    from agents.callbacks import ShieldStatsCallback

    if args.timesteps <= 0:
        raise ValueError(f"--timesteps must be > 0, got {args.timesteps}")
    if args.n_envs <= 0:
        raise ValueError(f"--n-envs must be > 0, got {args.n_envs}")
    args.out.mkdir(parents=True, exist_ok=True)
    config = {
        k: (list(v) if isinstance(v, tuple) else str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()
    }
    (args.out / "config.json").write_text(json.dumps(config, indent=2))
    fns = [make_env_fn(args, i) for i in range(args.n_envs)]
    venv = SubprocVecEnv(fns) if args.n_envs > 1 else DummyVecEnv(fns)
    venv.seed(args.seed)
    if args.normalize:
        venv = VecNormalize(venv, norm_obs=True, norm_reward=True)
    n_steps = max(64, args.n_steps)
    model = PPO(
        "MlpPolicy",
        venv,
        n_steps=n_steps,
        batch_size=min(256, n_steps * args.n_envs),
        learning_rate=args.learning_rate,
        seed=args.seed,
        device=args.device,
        verbose=0,
        tensorboard_log=str(args.out / "tb"),
    )
    cb = ShieldStatsCallback()
    t0 = time.perf_counter()
    model.learn(args.timesteps, callback=cb, progress_bar=not args.no_progress_bar)
    wall = time.perf_counter() - t0
    model.save(args.out / "model.zip")
    if args.normalize:
        venv.save(str(args.out / "vecnormalize.pkl"))
    venv.close()
    with open(args.out / "training_log.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(cb.history[0]) if cb.history else ["timesteps"])
        w.writeheader()
        w.writerows(cb.history)
    _plot(cb.history, args.out / "training.png", args.filter)
    last = cb.history[-1] if cb.history else {}
    summary = {
        "filter": args.filter,
        "timesteps": int(model.num_timesteps),
        "wall_time_s": wall,
        "steps_per_s": model.num_timesteps / wall,
        "violations_total": cb.violations_total,
        "first_intervention_rate": cb.history[0]["intervention_rate"] if cb.history else None,
        "final_intervention_rate": last.get("intervention_rate"),
        "final_episode_return": last.get("episode_return"),
    }
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary, model


def _plot(history: list[dict], path: Path, filter_name: str) -> None:
    if not history:
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = [h["timesteps"] for h in history]
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.5))
    ax[0].plot(t, [100 * h["intervention_rate"] for h in history], marker="o")
    ax[0].set(xlabel="environment steps", ylabel="intervened steps (%)", title=f"intervention rate ({filter_name})")
    ax[1].plot(t, [h["violations_total"] for h in history], marker="o", color="tab:red")
    ax[1].set(xlabel="environment steps", ylabel="constraint violations (cumulative)", title="violations")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    summary, _ = train(args)
    print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
