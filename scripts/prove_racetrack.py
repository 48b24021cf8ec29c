"""Prove the disturbance box of ``racetrack-v0`` at 5 Hz and 15 Hz and ship the certificates (issue 30).

    python scripts/prove_racetrack.py            # prove both (~10 min each on 2 cores; resumable), print the table
    python scripts/prove_racetrack.py --check    # only load the shipped certificates and print the table

The certificates land in ``rsca_gym/adapters/highway/certificates/racetrack_<key>.json``; any
change to the proof's source, to highway-env or to the adapter's defaults changes the key, and
``tests/test_racetrack_proof.py`` fails until this script is rerun. Prints, per frequency, the
proven bound beside the largest value found in the domain, the shipped fit's held-out maximum
(the measured D's basis) and a fresh exploration's, and whether a design exists with the proven D
(else the largest D of its shape that has one).
"""

from __future__ import annotations

import argparse
import time
import warnings
from pathlib import Path

import gymnasium as gym
import highway_env  # noqa: F401  (registers racetrack-v0)
import numpy as np

from rsca_gym.adapters.highway import HighwayRacetrackAdapter, estimate_disturbance_box
from rsca_gym.adapters.highway import racetrack_proof as rtp
from rsca_gym.adapters.highway.racetrack_fit import shipped_fit
from rsca_gym.design import DesignEnvelopeError

FREQUENCIES = (5, 15)


def make(freq: int):
    env = gym.make("racetrack-v0", config={"other_vehicles": 0, "policy_frequency": freq})
    ad = HighwayRacetrackAdapter("proven")
    obs, info = env.reset(seed=0)
    ad.on_reset(env, obs, info)
    return env, ad


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--check", action="store_true", help="no proof: load the shipped certificates and print the table")
    ap.add_argument("--episodes", type=int, default=5, help="exploration episodes of the cross-check (default 5)")
    ap.add_argument("--workers", type=int, default=2, help="processes proving the track's slices (default 2)")
    ap.add_argument(
        "--resume",
        type=Path,
        default=Path("prove_racetrack"),
        help="prefix of the files recording each finished slice (default prove_racetrack: "
        "prove_racetrack.5hz.jsonl, prove_racetrack.15hz.jsonl)",
    )
    args = ap.parse_args(argv)
    warnings.filterwarnings("ignore", message=".*is out of date.*")
    written = []
    for freq in FREQUENCIES:
        env, ad = make(freq)
        inputs, key = rtp.certificate_key(env, ad)
        path = rtp.SHIPPED / f"racetrack_{key}.json"
        if args.check:
            cert = ad.certificate(env, progress=False)
        else:
            t0, calls = time.perf_counter(), [0]

            def tick(done, slices, boxes, upper, t0=t0, calls=calls, freq=freq):
                calls[0] += 1
                rate = (time.perf_counter() - t0) / calls[0]
                print(
                    f"  {freq:>2d} Hz slice {done:>3d}/{slices}  {boxes:>11,d} boxes  bound "
                    f"{np.array2string(upper, precision=5)}  ~{rate * (slices - done) / 60:.0f} min left",
                    flush=True,
                )

            resume = args.resume.with_name(f"{args.resume.name}.{freq}hz.jsonl")
            cert = rtp.compute_proven_box(env, ad, workers=args.workers, progress=tick, resume=resume)
            if not cert.converged:
                print(f"not converged at {freq} Hz: {cert.bound}")
                return 1
            written.append((path, cert.to_json(inputs) + "\n"))
            ad._certs[key] = cert  # the report's exploration and design use it (it ships below)
            print(f"{freq} Hz: {cert.boxes:,d} boxes, {cert.seconds:.0f} s")
        report(env, ad, cert, freq, args.episodes)
    if written:
        rtp.SHIPPED.mkdir(exist_ok=True)
        for old in rtp.SHIPPED.glob("racetrack_*.json"):
            old.unlink()
        for path, text in written:
            path.write_text(text)
            print(f"wrote {path}")
    return 0


def report(env, ad, cert, freq: int, episodes: int) -> None:
    D = rtp.disturbance_of(cert.bound, cert.E)
    fit = shipped_fit(env, ad)  # the shipped fit for these caps (the measured D, another model)
    sampled = estimate_disturbance_box(
        gym.make("racetrack-v0", config={"other_vehicles": 0, "policy_frequency": freq}),
        ad,
        episodes=episodes,
        seed=1000,
        margin=1.0,
    ).ub
    print(f"\n### {freq} Hz ({cert.boxes:,d} boxes, {cert.seconds:.0f} s of slice time)")
    print("| output | proven bound | largest found in the domain | proven / found |")
    print("|---|---|---|---|")
    for name, b, a in zip(("d e_y [m]", "d e_psi [rad]", "dw [rad/s]"), cert.bound, cert.attained, strict=True):
        print(f"| {name} | {b:.5f} | {a:.5f} | {b / a:.3f} |")
    print("\n| component | proven D | exploration max (this model) | proven / exploration | shipped measured D |")
    print("|---|---|---|---|---|")
    for i, name in enumerate(("e_y [m]", "e_psi [rad]")):
        shipped = f"{fit.D[i]:.4f}" if fit is not None else "-"
        print(f"| {name} | {D[i]:.5f} | {sampled[i]:.5f} | {D[i] / sampled[i]:.2f} | {shipped} |")
    t0 = time.perf_counter()
    try:
        ad.design(env)
        print(f"\na design exists with the proven D ({time.perf_counter() - t0:.0f} s)")
    except DesignEnvelopeError as exc:
        print(f"\nno design with the proven D ({time.perf_counter() - t0:.0f} s): {exc}")


if __name__ == "__main__":
    raise SystemExit(main())
