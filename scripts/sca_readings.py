"""How often the SCA's Controller is infeasible after a detection, for each reading of the paper.

The paper reports 31 % SCA failures, measured as "the feasibility of the Controller MPC after a
detection event". Its SCA is specified loosely; this script runs the same scenarios (the paper's
distribution, Pure Pursuit, the same uniform noise per scenario as ``rsca-evaluate``) under each
reading and prints the Controller-infeasible rate and the rate of any constraint violation:

    python scripts/sca_readings.py            # the 120 paper scenarios, seed 0 (about 2 min)
    python scripts/sca_readings.py --n 1000 --seed 1
"""

from __future__ import annotations

import argparse
import sys

from tqdm import tqdm

from rsca_gym.agents import PurePursuit
from rsca_gym.envs import LaneKeepingEnv
from rsca_gym.evaluation import wilson_interval
from rsca_gym.rsca import InfeasibleStartError
from rsca_gym.scenarios import paper_scenarios
from rsca_gym.wrappers import SafetyWrapper

READINGS = {
    "sca: x̃_0 free, no terminal set, open-loop backup ū*_{0|k-1} (filter='sca')": ("sca", {}, 4.5),
    "  + terminal set": ("sca", {"nominal_terminal": True}, 4.5),
    "  + Controller horizon N": ("sca", {"controller_horizon": 30}, 4.5),
    "  + point car (car length 0)": ("sca", {}, 0.0),
    "sca-x0: x̃_0 = x_k ∈ X_k (the paper's CMPC with Z = D = {0}, filter='sca-x0')": ("sca-x0", {}, 4.5),
    "  + point car": ("sca-x0", {}, 0.0),
    "backup ū*_{1|k-1} (an off-by-one reading)": ("sca", {"backup_step": 1}, 4.5),
    "rsca (for reference)": ("rsca", {}, 4.5),
}


def run(filter_name: str, options: dict, car_length: float, scenarios, seed: int, progress: bool) -> dict:
    env = SafetyWrapper(
        LaneKeepingEnv(terminate_on_violation=False, car_length=car_length),
        filter=filter_name,
        handback="never",
        filter_options=options,
        infeasible_start="raise",
    )
    out = {"n": 0, "infeasible": 0, "violated": 0, "refused": 0, "max_depth_m": 0.0}
    base = 1_000_003 * seed
    for i, sc in enumerate(tqdm(scenarios, desc=filter_name, disable=not progress, file=sys.stderr, leave=False)):
        try:
            obs, _ = env.reset(seed=base + i, options={"scenario": sc})
        except InfeasibleStartError:
            out["refused"] += 1
            continue
        pp, done, failed, violated = PurePursuit(), False, False, False
        while not done:
            obs, _, term, trunc, info = env.step(pp.predict(obs)[0])
            failed |= info["shield"]["controller_failure"]
            violated |= bool(info["constraint_violation"])
            out["max_depth_m"] = max(out["max_depth_m"], info["violation_depth_m"])
            done = term or trunc
        out["n"] += 1
        out["infeasible"] += failed
        out["violated"] += violated
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=120, help="scenarios (default 120)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the scenarios and the noise (default 0)")
    ap.add_argument("--no-progress", action="store_true")
    a = ap.parse_args(argv)
    scenarios = paper_scenarios(n=a.n, seed=a.seed)
    print(f"| SCA reading ({a.n} paper scenarios, seed {a.seed}) | Controller infeasible | any violation | max depth |")
    print("|---|---|---|---|")
    for name, (flt, options, car_length) in READINGS.items():
        r = run(flt, options, car_length, scenarios, a.seed, not a.no_progress)
        cells = []
        for key in ("infeasible", "violated"):
            lo, hi = wilson_interval(r[key], r["n"])
            cells.append(f"{r[key]} / {r['n']} ({100 * r[key] / r['n']:.1f} %, CI {100 * lo:.1f}-{100 * hi:.1f})")
        refused = f", {r['refused']} refused" if r["refused"] else ""
        print(f"| {name}{refused} | {cells[0]} | {cells[1]} | {1000 * r['max_depth_m']:.2f} mm |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
