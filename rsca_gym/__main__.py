"""``python -m rsca_gym``: print the RSCA design for one speed and disturbance level."""

from __future__ import annotations

import argparse

import rsca_gym as rg


def main() -> None:
    ap = argparse.ArgumentParser(prog="python -m rsca_gym", description="Print the RSCA tube-MPC design.")
    ap.add_argument("--speed", type=float, default=12.0, help="longitudinal speed vx in m/s (default 12)")
    ap.add_argument("--disturbance", type=float, default=1e-2, help="disturbance bound |d_i| <= d (default 1e-2)")
    ap.add_argument("--curvature", type=float, default=1 / 500, help="curvature bound |kappa| in 1/m (default 1/500)")
    a = ap.parse_args()
    design = rg.design_rsca(rg.lateral_error_model(a.speed), a.disturbance, curvature_bound=a.curvature)
    print(design.summary())


if __name__ == "__main__":
    main()
