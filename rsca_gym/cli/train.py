"""Train a PPO driver (stable-baselines3) on the lane-keeping env under the SafetyWrapper.

The agent never leaves the road or hits an obstacle, not even while it is still learning: every
action goes through the shield (``--filter rsca``, the default). Examples:

    rsca-train                                              # 30,720 steps, 2 envs, ~1.5 min on 2 cores
    rsca-train --timesteps 100352 --out runs/ppo_rsca       # the README's experiment
    rsca-train --timesteps 100352 --filter none --out runs/ppo_none   # the comparison

(``python train.py`` and ``python -m rsca_gym.train`` are the same command.) The total is
rounded up to whole PPO rollouts (``--n-steps`` x ``--n-envs`` steps each), as stable-baselines3
trains. Every flag is checked, and every shield design the run needs is built (or read from the
cache), before anything is written or any worker starts.

Writes to ``--out`` (refused if it exists, unless ``--overwrite``): ``model.zip``,
``vecnormalize.pkl`` (with ``--normalize``), ``config.json`` (every flag), ``training_log.csv``
(one row per rollout: intervention rate, detections per episode, violations, return, certify
solve time), ``training.png``, ``summary.json`` and a TensorBoard log in ``tb/``.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import shutil
import sys
import time
from pathlib import Path

from rsca_gym.cli._args import CLIParser, nonneg_float, positive_float, positive_int, seed_int

SCENARIO_FAMILIES = ("paper", "showcase", "multi", "traffic", "slalom", "gap", "dense", "boxed-in")


def parse_speed(text: str) -> tuple[float, float]:
    """ "12" -> (12, 12); "5:20" -> (5, 20)."""
    try:
        parts = [float(p) for p in text.split(":")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number or lo:hi in m/s, got {text!r}") from None
    if len(parts) == 1:
        parts = parts * 2
    if len(parts) != 2 or not all(math.isfinite(p) for p in parts) or not (0 < parts[0] <= parts[1]):
        raise argparse.ArgumentTypeError(f"must be a positive number or lo:hi with 0 < lo <= hi, got {text!r}")
    return parts[0], parts[1]


def build_parser() -> argparse.ArgumentParser:
    ap = CLIParser(prog="rsca-train", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--filter", choices=["rsca", "sca", "none"], default="rsca", help="safety filter (default rsca)")
    ap.add_argument(
        "--handback",
        choices=["certified", "never"],
        default="certified",
        help="give control back once the agent is certified again (default) or never",
    )
    ap.add_argument(
        "--timesteps",
        type=positive_int,
        default=30_720,
        help="environment steps, rounded up to whole rollouts (default 30720 = 15 rollouts of 2 x 1024)",
    )
    ap.add_argument("--n-envs", type=positive_int, default=2, help="parallel envs; SubprocVecEnv when > 1 (default 2)")
    ap.add_argument("--seed", type=seed_int, default=0, help="seed of everything (default 0)")
    ap.add_argument(
        "--disturbance",
        type=positive_float,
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
        type=positive_float,
        default=1.0,
        help="speeds are rounded to this (m/s) so shield designs are shared and cached (default 1)",
    )
    ap.add_argument(
        "--scenarios",
        "--scenario",
        dest="scenarios",
        choices=SCENARIO_FAMILIES,
        default="paper",
        help="obstacles per episode: the paper's random obstacle (default), the fixed showcase, "
        "multi-obstacle layouts, traffic (1-3 slower cars with uncertain speeds, drawn per step), or the "
        "layouts of issue 24: slalom, gap, dense, boxed-in (slower cars on both sides)",
    )
    ap.add_argument(
        "--intervention-penalty",
        type=nonneg_float,
        default=1.0,
        help="reward -= this * |a_applied - a_agent| on intervened steps (default 1.0)",
    )
    ap.add_argument(
        "--intervention-step-penalty",
        type=nonneg_float,
        default=0.2,
        help="reward -= this on every intervened step (default 0.2)",
    )
    ap.add_argument("--normalize", action="store_true", help="VecNormalize rewards and observations")
    ap.add_argument("--learning-rate", type=positive_float, default=3e-4, help="PPO learning rate (default 3e-4)")
    ap.add_argument("--n-steps", type=positive_int, default=1024, help="PPO rollout length per env (default 1024)")
    ap.add_argument("--out", type=Path, default=Path("runs/ppo_rsca"), help="output folder (default runs/ppo_rsca)")
    ap.add_argument("--overwrite", action="store_true", help="replace an existing --out folder")
    ap.add_argument(
        "--no-progress-bar", "--no-progress", dest="no_progress_bar", action="store_true", help="hide the progress bars"
    )
    ap.add_argument("--device", default="cpu", help="torch device (default cpu)")
    ap.add_argument(
        "--torch-threads",
        type=int,
        default=1,
        help="torch's intra-op threads in the training process (default 1: with SubprocVecEnv workers on a "
        "small machine more threads fight the workers for the cores; stable-baselines3 advises 1 for small "
        "MLP policies on CPU; 0 keeps torch's own default)",
    )
    return ap


def _speeds(lo: float, hi: float, resolution: float) -> list[float]:
    """Every speed the sampler can draw in [lo, hi] at ``resolution`` (m/s)."""
    from rsca_gym.scenarios import _round_speed

    k0, k1 = math.floor(lo / resolution), math.ceil(hi / resolution)
    return sorted({_round_speed(k * resolution, resolution, lo, hi) for k in range(k0, k1 + 1)})


def design_pairs(args) -> list[tuple[float, float]]:
    """The (speed, disturbance level) pairs whose shield designs the run needs."""
    from rsca_gym.scenarios import PAPER_LEVELS

    if args.filter == "none":
        return []
    if args.scenarios == "showcase":
        return [(12.0, args.disturbance or 1e-2)]
    levels = (args.disturbance,) if args.disturbance is not None else PAPER_LEVELS
    return [(v, d) for v in _speeds(*args.speed, args.speed_resolution) for d in levels]


def check_designs(args, progress: bool = True) -> None:
    """Build (or load) every design the run needs; ``ValueError`` naming the flag if one does not exist."""
    from tqdm import tqdm

    from rsca_gym.design import design_rsca
    from rsca_gym.model import lateral_error_model
    from rsca_gym.sets import EmptySetError

    pairs = design_pairs(args)
    for vx, d in tqdm(pairs, desc="shield designs", disable=not progress or not pairs, file=sys.stderr):
        try:
            # the designs the env's adapter asks for: continuous time (e_y held between samples too)
            design_rsca(lateral_error_model(vx), d, between=(0,))
        except EmptySetError as exc:
            given = f"--disturbance {d:g}" if args.disturbance is not None else f"the paper's level {d:g}"
            raise ValueError(f"--speed {vx:g} with {given}: {exc}") from None


def make_env_fn(args, rank: int):
    def _init():
        from stable_baselines3.common.monitor import Monitor

        from rsca_gym import SafetyWrapper
        from rsca_gym.envs import LaneKeepingEnv
        from rsca_gym.scenarios import PaperScenarioSampler, showcase_scenario

        if args.scenarios == "showcase":
            env = LaneKeepingEnv(showcase_scenario(args.disturbance or 1e-2), disturbance_mode=args.disturbance_mode)
        else:
            sampler = PaperScenarioSampler(
                level=args.disturbance,
                speed_range=tuple(args.speed),
                speed_resolution=args.speed_resolution,
                family=args.scenarios,
            )
            env = LaneKeepingEnv(
                scenario_sampler=sampler,
                disturbance_mode=args.disturbance_mode,
                obstacle_speed_mode="uniform" if args.scenarios in ("traffic", "boxed-in") else "constant",
            )
        env = SafetyWrapper(
            env,
            filter=args.filter,
            handback=args.handback,
            intervention_penalty=args.intervention_penalty,
            intervention_step_penalty=args.intervention_step_penalty,
        )
        return Monitor(env)

    return _init


def rollout_total(args) -> int:
    """``--timesteps`` rounded up to whole rollouts of ``--n-steps`` x ``--n-envs`` steps."""
    per = max(64, args.n_steps) * args.n_envs
    return per * math.ceil(args.timesteps / per)


def validate(args, progress: bool = True) -> None:
    """Every check that can fail, before anything is written (``ValueError`` naming the flag)."""
    if args.out.exists() and not args.out.is_dir():
        raise ValueError(f"--out {args.out} is a file, not a folder")
    if args.out.exists() and any(args.out.iterdir()) and not args.overwrite:
        raise ValueError(f"--out {args.out} exists and is not empty: pass --overwrite to replace it")
    if args.torch_threads < 0:
        raise ValueError(f"--torch-threads must be >= 0 (0: torch's default), got {args.torch_threads}")
    from rsca_gym.extras import ensure_installed, require

    extras = ("torch", "stable_baselines3", "tensorboard", "matplotlib")
    ensure_installed(extras, "rsca-train")  # a MissingExtraError is a ValueError: one line, exit 2
    check_designs(args, progress)  # (before torch is imported: a bad --speed is refused in a second)
    for module in extras:
        require(module, "rsca-train")  # installed but broken: the same line


def train(args, progress: bool = True, validated: bool = False):
    """Run one training; returns ``(summary, model)`` (the summary is also in ``summary.json``).

    Raises ``ValueError`` naming the flag for bad input, before anything is written.
    """
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecNormalize

    from rsca_gym.agents.callbacks import ShieldStatsCallback

    if not validated:  # (main validated already: one "shield designs" bar, not two)
        validate(args, progress)
    if args.torch_threads:
        import torch

        torch.set_num_threads(args.torch_threads)
    total = rollout_total(args)
    if args.out.exists() and args.overwrite:
        shutil.rmtree(args.out)
    args.out.mkdir(parents=True, exist_ok=True)
    config = {
        k: (list(v) if isinstance(v, tuple) else str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()
    }
    (args.out / "config.json").write_text(json.dumps(config, indent=2))
    try:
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
    except KeyboardInterrupt:  # Ctrl-C before the first step: leave nothing a rerun would refuse
        shutil.rmtree(args.out, ignore_errors=True)
        raise
    if str(model.device) != str(args.device):  # e.g. --device cuda on a CPU machine: record what ran
        config["device"] = str(model.device)
        (args.out / "config.json").write_text(json.dumps(config, indent=2))
    cb = ShieldStatsCallback()
    t0 = time.perf_counter()
    interrupted = False
    try:
        model.learn(total, callback=cb, progress_bar=progress and not args.no_progress_bar)
    except KeyboardInterrupt:  # Ctrl-C: keep what was learnt (the policy lives in this process)
        interrupted = True
    wall = time.perf_counter() - t0
    model.save(args.out / "model.zip")
    if args.normalize:
        venv.save(str(args.out / "vecnormalize.pkl"))
    try:
        venv.close()
    except (EOFError, BrokenPipeError, ConnectionResetError):  # workers already stopped by the Ctrl-C
        pass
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
        "interrupted": interrupted,
    }
    summary = _strict(summary)
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=False))
    return summary, model


def _strict(obj):
    """JSON-ready values: a NaN or infinite float (e.g. a mean over no episode) becomes null."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _strict(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_strict(v) for v in obj]
    return obj


def _plot(history: list[dict], path: Path, filter_name: str) -> None:
    if not history:
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    t = [h["timesteps"] for h in history]
    fig, ax = plt.subplots(1, 3, figsize=(14, 3.5))
    ax[0].plot(t, [100 * h["intervention_rate"] for h in history], marker="o")
    ax[0].set(xlabel="environment steps", ylabel="intervened steps (%)", title=f"intervention rate ({filter_name})")
    ax[0].set_ylim(bottom=0)
    ax[1].plot(t, [h["episode_return"] for h in history], marker="o", color="tab:green")
    ax[1].set(xlabel="environment steps", ylabel="mean episode return", title="return (incl. intervention penalty)")
    viol = [h["violations_total"] for h in history]
    ax[2].plot(t, viol, marker="o", color="tab:red")
    ax[2].set(xlabel="environment steps", ylabel="constraint violations (cumulative)", title="violations")
    ax[2].set_ylim(0, max(1, max(viol)) * 1.05)
    ax[2].yaxis.set_major_locator(MaxNLocator(integer=True))
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    total = rollout_total(args)
    try:
        try:
            validate(args, progress=not args.no_progress_bar)
        except ValueError as exc:
            ap.error(str(exc))
        note = "" if total == args.timesteps else f" (--timesteps {args.timesteps} rounded up to whole rollouts)"
        print(
            f"training PPO for {total:,} steps{note}: {args.n_envs} env(s) x {max(64, args.n_steps)} steps a "
            f"rollout, filter {args.filter}, scenarios {args.scenarios}, into {args.out}/",
            flush=True,
        )
        summary, _ = train(args, progress=not args.no_progress_bar, validated=True)
    except KeyboardInterrupt:  # before the first rollout (designs, workers): nothing is kept
        print("\ninterrupted before training started: nothing written", file=sys.stderr)
        return 130
    print(json.dumps(summary, indent=2))
    files = ["model.zip", "config.json", "training_log.csv", "training.png", "summary.json", "tb/"]
    if args.normalize:
        files.insert(1, "vecnormalize.pkl")
    print(f"wrote {', '.join(files)} in {args.out}/")
    if summary["interrupted"]:
        print(
            f"interrupted after {summary['timesteps']:,} steps: the model and the log so far are saved in {args.out}/; "
            f"evaluate it with rsca-evaluate --controllers ppo:{args.out}, or rerun with --overwrite to start over",
            file=sys.stderr,
        )
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
