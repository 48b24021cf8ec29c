"""``python -m rsca_gym``: print the RSCA design for one speed and disturbance level."""

from __future__ import annotations

import sys

from .cli._args import CLIParser, nonneg_float, positive_float


def main(argv: list[str] | None = None) -> int:
    ap = CLIParser(prog="python -m rsca_gym", description="Print the RSCA tube-MPC design.")
    ap.add_argument("--speed", type=positive_float, default=12.0, help="longitudinal speed vx in m/s (default 12)")
    ap.add_argument(
        "--disturbance", type=positive_float, default=1e-2, help="disturbance bound |d_i| <= d (default 1e-2)"
    )
    ap.add_argument(
        "--curvature", type=nonneg_float, default=1 / 500, help="curvature bound |kappa| in 1/m (default 1/500)"
    )
    a = ap.parse_args(argv)
    import rsca_gym as rg
    from rsca_gym.sets import EmptySetError

    try:
        design = rg.design_rsca(rg.lateral_error_model(a.speed), a.disturbance, curvature_bound=a.curvature)
    except (EmptySetError, ValueError) as exc:
        ap.error(f"--speed {a.speed:g} --disturbance {a.disturbance:g} --curvature {a.curvature:g}: {exc}")
    print(design.summary())
    return 0


if __name__ == "__main__":
    sys.exit(main())
