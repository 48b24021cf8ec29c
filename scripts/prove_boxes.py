"""Prove the disturbance box of ``lane-keeping-v0`` and ship it with the package (issue 30).

    python scripts/prove_boxes.py            # prove (~12 min on 2 cores; resumable), write the certificate, print the table
    python scripts/prove_boxes.py --check    # only compare the shipped certificate with a fresh
                                             # exploration (no proof)

The certificate lands in ``rsca_gym/adapters/highway/certificates/`` under its input key; any
change to the proof's source, to highway-env or to the adapter's defaults changes the key, and
``tests/test_proven_box.py`` fails until this script is rerun. Prints the proven bound beside the
largest residual found in the box, the sampled maxima of two exploration drivers (the adapter's,
and ``CornerExploration``, which rides the corners of X where the bound's maxima lie) and their ratios.
"""

from __future__ import annotations

import argparse
import time
import warnings
from pathlib import Path

import gymnasium as gym
import highway_env  # noqa: F401  (registers lane-keeping-v0)
import numpy as np

from rsca_gym.adapters.highway import HighwayLaneKeepingAdapter, estimate_disturbance_box
from rsca_gym.adapters.highway import lane_keeping_proof as lkp
from rsca_gym.adapters.highway.lane_keeping_exploration import CornerExploration


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--check", action="store_true", help="no proof: load the shipped certificate and cross-check it")
    ap.add_argument(
        "--episodes", type=int, default=10, help="the adapter's exploration episodes of the cross-check (default 10)"
    )
    ap.add_argument("--corner-episodes", type=int, default=60, help="CornerExploration's episodes (default 60)")
    ap.add_argument("--max-boxes", type=int, default=20_000_000, help="each slice's box budget (default 20,000,000)")
    ap.add_argument("--workers", type=int, default=2, help="processes proving the lane's slices (default 2)")
    ap.add_argument(
        "--resume",
        type=Path,
        default=Path("prove_boxes.resume.jsonl"),
        help="file recording each finished slice, so that a stopped run goes on (default prove_boxes.resume.jsonl)",
    )
    args = ap.parse_args(argv)
    warnings.filterwarnings("ignore", message=".*is out of date.*")
    env = gym.make("lane-keeping-v0")
    ad = HighwayLaneKeepingAdapter("proven", model_fit="minimax")  # the model the proof is for
    obs, info = env.reset(seed=0)
    ad.on_reset(env, obs, info)
    inputs, key = lkp.certificate_key(env, ad)
    path = lkp.SHIPPED / f"lane_keeping_{key}.json"
    if args.check:
        cert = ad.certificate(env, progress=False)
    else:
        t0 = time.perf_counter()

        calls = [0]

        def tick(done, slices, boxes, upper):
            calls[0] += 1
            rate = (time.perf_counter() - t0) / calls[0]  # s per slice in this run
            print(
                f"  slice {done:>3d}/{slices}  {boxes:>12,d} boxes  bound {np.array2string(upper, precision=5)}"
                f"  ~{rate * (slices - done) / 60:.0f} min left",
                flush=True,
            )

        cert = lkp.compute_proven_box(
            env, ad, max_boxes=args.max_boxes, workers=args.workers, progress=tick, resume=args.resume
        )
        if not cert.converged:
            print(f"not converged: {cert.bound}")
            return 1
        lkp.SHIPPED.mkdir(exist_ok=True)
        for old in lkp.SHIPPED.glob("lane_keeping_*.json"):
            old.unlink()
        path.write_text(cert.to_json(inputs) + "\n")
        print(f"wrote {path} ({cert.boxes:,d} boxes, {cert.seconds:.0f} s)")
    explore = gym.make("lane-keeping-v0")
    sampled = estimate_disturbance_box(explore, ad, episodes=args.episodes, seed=1000, margin=1.0).ub
    corner = CornerExploration(ad, explore, seed=1000)
    cornered = estimate_disturbance_box(
        explore, ad, policy=corner, episodes=args.corner_episodes, seed=1000, margin=1.0
    ).ub
    names = ("e_y [m]", "de_y [m/s]", "e_psi [rad]", "de_psi [rad/s]")
    print(
        "\n| component | proven D | largest found in the box | proven / found "
        "| exploration max (adapter's / corners') | proven / exploration |"
    )
    print("|---|---|---|---|---|---|")
    for i, n in enumerate(names):
        b, a, e, c = cert.bound[i], cert.attained[i], sampled[i], cornered[i]
        print(f"| {n} | {b:.4g} | {a:.4g} | {b / a:.3f} | {e:.4g} / {c:.4g} | {b / max(e, c):.2f} |")
    print(f"\nfit's worst sample residual {np.array2string(cert.fit_worst, precision=4)}; s0 in {cert.s_range} m")
    print(f"branch and bound: {cert.boxes:,d} boxes, {cert.seconds:.0f} s (proof, fit and conformance check)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
