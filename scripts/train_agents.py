"""Train the policies committed in ``agents/`` (fixed seeds, this machine's CPU torch, one thread):

- ``agents/lane_keeping_paper``: PPO under the RSCA shield on LaneKeeping-v1, the paper's
  scenario family (speeds 5-20 m/s, all three disturbance levels), 100,352 steps, seed 0;
- ``agents/lane_keeping_traffic``: the same on the traffic family, 51,200 steps, seed 0;
- ``agents/racetrack``: PPO under the shield on racetrack-v0 as it comes (5 Hz, one IDM car),
  12,288 steps, seed 0 (``examples/train_racetrack.py``).

    python scripts/train_agents.py [--only lane_keeping_paper ...]

About 10 min on 2 cores. Each folder keeps what loading needs (``model.zip``, ``config.json``)
and the run's ``summary.json`` and log, not its TensorBoard log or figure. The lane-keeping ones
load with ``rsca-evaluate --controllers ppo:agents/NAME``; the racetrack one with
``stable_baselines3.PPO.load("agents/racetrack/model.zip")``.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
AGENTS = {
    "lane_keeping_paper": ["train.py", "--timesteps", "100000", "--scenarios", "paper"],
    "lane_keeping_traffic": ["train.py", "--timesteps", "51200", "--scenarios", "traffic"],
    "racetrack": ["examples/train_racetrack.py", "--timesteps", "12288", "--filter", "rsca"],
}
KEEP = {"model.zip", "config.json", "summary.json", "training_log.csv", "log.csv", "vecnormalize.pkl"}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", nargs="+", choices=sorted(AGENTS), help="train only these")
    a = ap.parse_args()
    for name in a.only or list(AGENTS):
        out = ROOT / "agents" / name
        script, *flags = AGENTS[name]
        cmd = [sys.executable, str(ROOT / script), *flags, "--seed", "0", "--out", str(out), "--overwrite"]
        if script == "train.py":
            cmd.append("--no-progress-bar")
        print(f"== {name}: {' '.join(cmd[1:])}", flush=True)
        subprocess.run(cmd, cwd=ROOT, check=True)
        for p in out.iterdir():
            if p.name not in KEEP:
                shutil.rmtree(p) if p.is_dir() else p.unlink()
        print(f"kept {sorted(p.name for p in out.iterdir())} in {out}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
