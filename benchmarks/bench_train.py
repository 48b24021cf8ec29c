"""PPO environment steps per second with filter="none" and filter="rsca", same seed, same run.

Each configuration trains a fresh PPO for ``--timesteps`` steps (2 envs in SubprocVecEnv by
default, the machine's 2 cores) and is repeated ``--repeats`` times, alternating the filters.
Run: ``python benchmarks/bench_train.py`` (table; target: rsca >= 0.6x none) or ``--json``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile

from rsca_gym.cli import train as train_mod


def run(filter_name: str, timesteps: int, n_envs: int, seed: int) -> float:
    with tempfile.TemporaryDirectory() as d:
        args = train_mod.build_parser().parse_args(
            [
                "--filter",
                filter_name,
                "--timesteps",
                str(timesteps),
                "--n-envs",
                str(n_envs),
                "--seed",
                str(seed),
                "--out",
                d,
                "--no-progress-bar",
            ]
        )
        summary, _ = train_mod.train(args, progress=False)
    return summary["steps_per_s"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--timesteps", type=int, default=20_480)
    ap.add_argument("--n-envs", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    run("rsca", 2048, a.n_envs, a.seed)  # warm the design cache
    res: dict[str, list[float]] = {"none": [], "rsca": []}
    for _ in range(a.repeats):
        for f in ("none", "rsca"):
            res[f].append(run(f, a.timesteps, a.n_envs, a.seed))
    med = {f: statistics.median(v) for f, v in res.items()}
    out = {
        "none_steps_per_s": med["none"],
        "rsca_steps_per_s": med["rsca"],
        "ratio": med["rsca"] / med["none"],
        "timesteps": a.timesteps,
        "n_envs": a.n_envs,
    }
    if a.json:
        print(json.dumps(out))
        return
    print(f"{'filter':8s} {'PPO env steps/s':>16s} {'runs':>30s}")
    for f in ("none", "rsca"):
        print(f"{f:8s} {med[f]:16.0f} {', '.join(f'{v:.0f}' for v in res[f]):>30s}")
    print(f"ratio rsca / none: {out['ratio']:.2f} (target >= 0.6)")


if __name__ == "__main__":
    main()
