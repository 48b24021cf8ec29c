"""highway-v0's IDM/MOBIL traffic against its longitudinal envelopes (issue 26, step 4).

    python scripts/idm_envelopes.py --episodes 20 --steps 200 --hz 5

Per policy frequency: episodes of highway-v0 at its defaults (50 cars, the ego idle in its lane),
every other car checked on every simulation frame against its envelope over ``--frames`` frames,
refreshed at every policy instant (``rsca_gym.adapters.highway.idm_envelope.audit_envelopes``).
Prints the car-frames checked, those outside (all of them by cars that had crashed into each
other, if the proof holds), refresh breaches, premise violations, the largest |acceleration|,
speeds and courses seen, the envelopes' median width at their last frame, how far a car went past
the lane centres it targeted, how often MOBIL could move a car to another lane within an
envelope's frames, the lane changes per car-minute, and the time per envelope refresh.
"""

from __future__ import annotations

import argparse
import sys
import warnings

import gymnasium as gym
import highway_env  # noqa: F401
import numpy as np

from rsca_gym.adapters.highway.idm_envelope import EnvelopeAudit, audit_envelopes

warnings.filterwarnings("ignore", message=".*is out of date.*")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=5)
    p.add_argument("--steps", type=int, default=100, help="policy steps per episode (fewer if the ego crashes)")
    p.add_argument("--hz", type=int, nargs="+", default=[5])
    p.add_argument("--frames", type=int, default=30, help="envelope length in simulation frames (30: 2 s)")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    for name in ("episodes", "steps", "frames"):
        if getattr(a, name) < 1:
            print(f"error: --{name} must be >= 1, got {getattr(a, name)}", file=sys.stderr)
            return 2
    for hz in a.hz:
        if hz < 1 or 15 % hz:
            print(f"error: --hz must divide highway-env's 15 Hz simulation, got {hz}", file=sys.stderr)
            return 2
    print(
        "| Hz | episodes | car-frames | outside (crashed cars) | refresh breaches | premise violations "
        "| max abs(a) m/s² | speeds seen m/s | max course fast / slow rad | width at last frame m (median) "
        "| lateral overshoot m | MOBIL may change lanes within the envelope | lane changes per car-minute "
        "| envelope ms |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for hz in a.hz:
        audit = EnvelopeAudit()
        for ep in range(a.episodes):
            env = gym.make("highway-v0", config={"policy_frequency": hz, "duration": -(-a.steps // hz)})
            env.reset(seed=a.seed + ep)
            audit_envelopes(env, a.steps, a.frames, audit=audit)
            env.close()
            print(
                f"  {hz} Hz episode {ep + 1}/{a.episodes}: {audit.car_frames} car-frames", file=sys.stderr, flush=True
            )
        lo, hi = audit.speed_range
        print(
            f"| {hz} | {a.episodes} | {audit.car_frames} | {audit.outside} ({audit.outside_crashed}) "
            f"| {audit.refresh_breaches} | {audit.heading + audit.course} | {audit.acc_max:.2f} | {lo:.1f}-{hi:.1f} "
            f"| {audit.course_fast:.3f} / {audit.course_slow:.3f} | {np.median(audit.widths):.1f} | {audit.overshoot:.3f} "
            f"| {100 * audit.decidable / max(audit.car_instants, 1):.0f} % "
            f"| {audit.lane_changes / max(audit.car_instants / hz / 60, 1e-9):.2f} "
            f"| {1e3 * audit.envelope_s / max(audit.instants, 1):.2f} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
