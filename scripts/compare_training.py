"""Plot two train.py runs side by side (intervention rate and cumulative violations over steps).

Run: ``python scripts/compare_training.py runs/ppo_rsca runs/ppo_none`` (writes
``runs/training_comparison.png``, next to the runs; ``--out PATH`` to put it elsewhere).
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt


def load(run: Path) -> tuple[str, list[dict]]:
    cfg = json.loads((run / "config.json").read_text())
    with open(run / "training_log.csv") as f:
        rows = [{k: float(v) for k, v in r.items()} for r in csv.DictReader(f)]
    return cfg["filter"], rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("runs", type=Path, nargs="+", help="train.py output folders")
    ap.add_argument("--out", type=Path, default=None, help="figure path (default: next to the first run)")
    a = ap.parse_args()
    for run in a.runs:
        if not (run / "training_log.csv").exists():
            ap.error(f"{run} is not a train.py output folder (no training_log.csv)")
    if a.out is None:
        a.out = a.runs[0].resolve().parent / "training_comparison.png"
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.4))
    for run in a.runs:
        name, rows = load(run)
        t = [r["timesteps"] for r in rows]
        ax[0].plot(t, [100 * r["intervention_rate"] for r in rows], label=name)
        ax[1].plot(t, [r["violations_total"] for r in rows], label=name)
        ax[2].plot(t, [r["episode_return"] for r in rows], label=name)
    ax[0].set(xlabel="environment steps", ylabel="intervened steps (%)", title="shield interventions")
    ax[1].set(
        xlabel="environment steps", ylabel="violations (cumulative)", title="constraint violations while learning"
    )
    ax[2].set(xlabel="environment steps", ylabel="mean episode return", title="return (incl. intervention penalty)")
    for x in ax:
        x.legend()
    fig.tight_layout()
    a.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(a.out, dpi=100)
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
