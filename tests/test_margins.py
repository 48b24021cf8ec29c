"""The arithmetic margin covers every rounding the guarantees are exposed to (mpc.ARITHMETIC_MARGIN)."""

import numpy as np
import pytest

from rsca_gym.mpc import ARITHMETIC_MARGIN, SOLVER_MARGIN
from rsca_gym.sets import HPolytope
from rsca_gym.sets._lp import use_lp_backend

UNIT_ROUNDOFF = 2.0**-53


def _gamma(n: int) -> float:
    return n * UNIT_ROUNDOFF / (1 - n * UNIT_ROUNDOFF)


@pytest.mark.parametrize("vx", [5.0, 12.0, 20.0])
@pytest.mark.parametrize("d", [1e-2, 1e-3, 1e-4])
def test_margin_covers_the_rounding_of_a_plant_step(designs, vx, d):
    """A priori bound on |fl(A x + B u + E psi + d) - (A x + B u + E psi + d)|, for the plant and for
    the shield's own x̂ (sums of at most 8 terms, Higham's gamma_n), over X x U x Psi x D."""
    des = designs[(vx, d)]
    m = des.model
    psi = max(abs(v) for v in des.psi_bound)
    terms = np.abs(m.A) @ np.abs(des.X.ub) + np.abs(m.B[:, 0]) * des.U.ub[0] + np.abs(m.E[:, 0]) * psi + des.D.ub
    bound = 2 * _gamma(8) * terms.max()
    assert bound < 1e-13 < ARITHMETIC_MARGIN / 1000


@pytest.mark.parametrize("d", [1e-2, 1e-4])
def test_tube_bounding_box_is_exact_to_far_below_the_margin(designs, d):
    des = designs[(12.0, d)]
    s = float(np.max(np.abs(des.D.ub)))
    unit = HPolytope(des.Z.H, des.Z.h / s, normalize=False)
    eye = np.eye(4)
    with use_lp_backend("highs"):
        exact = unit.support(np.vstack([eye, -eye])) * s
    zb = des.Z_box
    assert np.max(np.abs(np.concatenate([zb.ub - exact[:4], -zb.lb - exact[4:]]))) < 1e-13


@pytest.mark.parametrize("d", [1e-2, 1e-3, 1e-4])
def test_tube_slack_exceeds_the_solver_margin_at_every_level(designs, d):
    """The Theorem's candidate must satisfy the QP's rows, which are posed SOLVER_MARGIN inside:
    the tube's RPI slack is therefore larger than that in absolute terms at every level."""
    assert designs[(12.0, d)].diagnostics["tube_rpi_margin"] < -5 * SOLVER_MARGIN
