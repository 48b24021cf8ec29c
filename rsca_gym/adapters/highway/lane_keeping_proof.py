"""The disturbance box of ``lane-keeping-v0`` proven, not sampled (issue 30).

The shield's residual ``d = x_{k+1} - (A x_k + B u_k + E psi_k)`` is a known function of the
state x (in the shield's X), the steering u (in U) and the car's place s0 on the lane: highway-env
advances its ``BicycleVehicle`` by one RK4 step per action (``simulation_frequency ==
policy_frequency``, which the adapter requires), and the adapter measures the state in lane
coordinates and previews psi with its ``LaneTable``. ``LaneKeepingPhysics.residual``
(``lane_keeping_physics``) is that function, written once for floats, intervals and Taylor models:

1. the world pose from x at the foot point s0 (on the exact sine centre line ``y = a sin(w s + phi)``
   of the lane's straight base): p = c(s0) + e_y n(s0), heading h(s0) + e_psi,
   ``v_y = (de_y - v sin e_psi) / cos e_psi``, ``r = de_psi + v kappa(s0)`` (kappa from the table,
   as the adapter measures it);
2. highway-env's RK4 step of its bicycle equations (arctan slip, ``f_y = 2 C (delta - theta)``);
3. the new foot point: the unique zero of ``g(s) = (p - c(s)) . c'(s)`` within ``FOOT_WINDOW`` of
   the new p's base coordinate (``g' < 0`` on the window is checked over each box, so the zero is
   unique there; interval Newton encloses it; its gradient follows the implicit-function theorem);
4. the new state as ``state()`` reads it, and the preview entry as ``LaneTable.preview`` computes
   it (the table interpolants as piecewise-linear functions, ``interval.PiecewiseLinear``).

``compute_proven_box`` bounds every component of d over X x U x (every foot point an episode
reaches) by branch and bound (``rsca_gym.bound``) on second-order Taylor models with a proven
remainder (``rsca_gym.taylor``; ``FORM``): the residual is a difference of nearly equal terms whose
second-order parts cancel too, which interval gradients (10-100x loose through the four RK4
stages) and affine forms (each product's second-order part bounded on its own) cannot keep. What
the theorem assumes, stated:

- libm's sin, cos and arctan within ``interval.LIBM_ULPS`` ulps (glibc documents 1-2);
- the adapter's foot point is the zero in the window (it polishes Newton on the lane's own
  functions; ``tests/test_proven_box.py`` checks both against 30-digit mpmath);
- ``IMPLEMENTATION_ALLOWANCE`` covers the rounding of highway-env's and the adapter's float
  arithmetic against the real-number function bounded here (it is ~1e6 times their size).
"""

from __future__ import annotations

import math
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from ...bound import ProvenBound, box_vertices, prove_max_abs
from ...model_fit import minimax_rows
from ...proof_runs import (
    ProofError,
    ProvenBox,
    array_digest,
    check_stored,
    combine,
    load_or_prove,
    run_slices,
    source_digest,
)
from .lane_keeping_physics import FOOT_WINDOW, LaneKeepingPhysics

__all__ = [
    "FOOT_WINDOW",
    "FORM",
    "IMPLEMENTATION_ALLOWANCE",
    "REL_TOL",
    "LaneKeepingPhysics",
    "ProofError",
    "ProvenBox",
    "certificate_key",
    "check_certificate",
    "compute_proven_box",
    "conformance",
    "fit_minimax_model",
    "proof_domain",
    "proven_box",
]

IMPLEMENTATION_ALLOWANCE = 1e-9  # added to every component of the proven bound (float rounding)
REL_TOL = 0.1  # the branch and bound stops when the bound is within 10 % of the largest value found
FORM = "taylor2"  # the enclosures the branch and bound runs on (``bound.prove_max_abs``'s ``form``)
BATCH = 4096  # boxes per evaluation (a Taylor2 over 4,096 boxes holds 36 x 4,096 floats per value)


# ---------------------------------------------------------------- the model that minimises the bound
def _vertex_grid(lo: np.ndarray, hi: np.ndarray, s_grid: np.ndarray) -> np.ndarray:
    """The 32 vertices of X x U (``lo[:5]``, ``hi[:5]``) at every foot point of ``s_grid``: (32 k, 6)."""
    corners = box_vertices(lo[:5], hi[:5])
    return np.c_[np.repeat(corners, s_grid.size, 0), np.tile(s_grid, corners.shape[0])]


def fit_minimax_model(phys: LaneKeepingPhysics, lo: np.ndarray, hi: np.ndarray, seed: int = 0):
    """``(A, B, E, worst)``: per state component, the row [A_i B_i E_i] minimising the largest
    |residual_i| over sample points of the box ``[lo, hi]`` ((6,): x, u, s0): its 64 vertex
    combinations of (x, u) at every metre of s0, and 20,000 uniform points. One LP per row
    (``model_fit.minimax_rows``). The fit is only a choice of model: the bound is then proven for
    it over the box."""
    s_grid = np.clip(np.arange(math.floor(lo[5]), math.ceil(hi[5]) + 1.0), lo[5], hi[5])
    pts = _vertex_grid(lo, hi, s_grid)
    rng = np.random.default_rng(seed)
    pts = np.r_[pts, rng.uniform(lo, hi, (20_000, 6))]
    d = np.array(phys.residual(*pts.T)).T
    feats = np.c_[pts[:, :5], phys.preview0(pts[:, 5])]  # x, u, psi
    x1 = d + feats @ np.c_[phys.A, phys.B, phys.E].T  # the next state itself
    rows, worst = minimax_rows(feats, x1)
    return rows[:, :4], rows[:, 4:5], rows[:, 5:6], worst


# ---------------------------------------------------------------- conformance with highway-env
CONFORMANCE_TOL = 1e-9  # largest |formula - highway-env| accepted per component


def conformance(
    env, adapter, phys: LaneKeepingPhysics, lo: np.ndarray, hi: np.ndarray, n: int = 64, seed: int = 0
) -> float:
    """Largest difference between ``phys``'s next state and highway-env's own step (a private
    copy of the env), over ``n`` random (x, u, s0) of the box: the residual bounded is the
    simulator's, not a transcription with a slip in it. Also checks that the adapter's foot
    point lies in the window the uniqueness argument covers."""
    import copy

    sim = copy.deepcopy(env.unwrapped)
    lane, veh = sim.lane, sim.vehicle
    rng = np.random.default_rng(seed)
    worst = 0.0
    for _ in range(n):
        z = rng.uniform(lo, hi)
        x, u, s0 = z[:4], z[4], z[5]
        h = float(lane.heading_at(s0))
        c = lane.position(s0, 0.0)
        veh.position = np.array([c[0] - x[0] * math.sin(h), c[1] + x[0] * math.cos(h)])
        veh.heading = h + x[2]
        veh.lateral_speed = (x[1] - veh.speed * math.sin(x[2])) / math.cos(x[2])
        veh.yaw_rate = x[3] + veh.speed * adapter.lane_table(sim).curvature(s0)
        xs = adapter.state(sim)
        s_code = adapter._foot_point(sim)[0]
        sim.step(adapter.to_action(np.array([u])))
        x1 = adapter.state(sim)
        s1_code = adapter._foot_point(sim)[0]
        px1 = float(sim.vehicle.position[0])
        if abs(s1_code - px1) > FOOT_WINDOW:
            raise ProofError(f"the adapter's foot point {s1_code:.4f} m is outside the window around {px1:.4f} m")
        d = np.array(phys.residual(*[np.array([t]) for t in (*xs, u, s_code)])).ravel()
        pred = (
            phys.A @ xs
            + phys.B[:, 0] * u
            + phys.E[:, 0] * float(adapter.lane_table(sim).preview(s_code, float(veh.speed), phys.ts, 1)[0])
        )
        worst = max(worst, float(np.max(np.abs(x1 - pred - d))))
    return worst


# ---------------------------------------------------------------- the certificate
PROOF_VERSION = 2
_SOURCES = (
    "interval.py",
    "affine.py",
    "taylor.py",
    "bound.py",
    "proof_runs.py",
    "adapters/highway/lane_keeping_physics.py",
    "adapters/highway/lane_keeping_proof.py",
)


def proof_domain(env, adapter) -> tuple[np.ndarray, np.ndarray]:
    """The box ``(lo, hi)`` ((6,): x, u, s0) the proof covers: the shield's X and U, and every foot
    point an episode reaches (from ``start_s`` on, up to 1.25 v ts per step for ``max_steps`` + 1
    steps, 1 m either side)."""
    X, U = adapter.shield_boxes(env)
    reach = 1.25 * float(env.unwrapped.vehicle.speed) * adapter.policy_period(env) * (adapter.max_steps + 1)
    s_lo, s_hi = adapter.start_s[0] - 1.0, adapter.start_s[1] + reach + 1.0
    return np.r_[X.lb, U.lb, s_lo], np.r_[X.ub, U.ub, s_hi]


def proof_inputs(env, adapter, phys: LaneKeepingPhysics, rel_tol: float = REL_TOL) -> dict:
    """Everything the certificate depends on (its cache key): the vehicle, speed, period, lane,
    the adapter's tables (digest), the domain, the tolerance, highway-env's version, and a
    digest of the source of the proof (this module, ``interval``, ``bound``)."""
    import highway_env

    lo, hi = proof_domain(env, adapter)
    scalars = {f: getattr(phys, f) for f in ("v", "ts", "l_f", "l_r", "C_f", "C_r", "mass", "I_z", "a", "w", "phi")}
    t = adapter.lane_table(env)
    return {
        "what": "lane-keeping-v0 residual bound",
        "version": PROOF_VERSION,
        "source": source_digest(_SOURCES),
        "highway_env": str(highway_env.__version__),
        "physics": scalars,
        "rk4_model": [phys.A, phys.B, phys.E],
        "tables": array_digest(t.s, t.kappa, t.arc, t.heading),
        "domain": [lo, hi],
        "rel_tol": float(rel_tol),
        "form": FORM,
        "allowance": IMPLEMENTATION_ALLOWANCE,
    }


SLICE = 3.0  # m of lane per branch-and-bound task (5-30 s each at REL_TOL on this machine)


def known_values(
    phys: LaneKeepingPhysics, lo: np.ndarray, hi: np.ndarray, n_s: int = 1241, starts: int = 4, n_random: int = 2000
) -> tuple[np.ndarray, np.ndarray]:
    """``(values (4,), points (4, 6))``: residual values |d_i| attained in the box ``[lo, hi]``
    ((6,): x, u, s0), found before the branch and bound so that its boxes close against them from
    the start. Candidates: the 32 vertices of X x U at ``n_s`` foot points and ``n_random``
    uniform points (seed 0); each output's ``starts`` best of either kind are polished by
    L-BFGS-B (the maxima lie inside X x U in de_y, de_psi and u, where the vertices' local
    maxima do not lead). Only lower bounds: the proven bound does not depend on them, only how
    soon boxes close."""
    from scipy.optimize import minimize

    grid = _vertex_grid(lo, hi, np.linspace(lo[5], hi[5], n_s))
    rand = np.random.default_rng(0).uniform(lo, hi, (n_random, 6))
    vals, pts = np.zeros(4), np.zeros((4, 6))
    scale = np.where(hi > lo, hi - lo, 1.0)

    def value(z: np.ndarray, i: int) -> float:
        return abs(float(np.asarray(phys.residual(*[np.array([c]) for c in z])[i]).ravel()[0]))

    for seeds in (grid, rand):
        at = np.abs(np.array(phys.residual(*seeds.T))).T  # (k, 4)
        for i in range(4):
            for k in np.argsort(-at[:, i], kind="stable")[:starts]:
                if at[k, i] > vals[i]:
                    vals[i], pts[i] = at[k, i], seeds[k]
                r = minimize(
                    lambda t, i=i: -value(lo + t * scale, i),
                    (seeds[k] - lo) / scale,
                    method="L-BFGS-B",
                    bounds=[(0.0, 1.0)] * 6,
                )
                z = np.clip(lo + np.asarray(r.x) * scale, lo, hi)
                v = value(z, i)
                if v > vals[i]:
                    vals[i], pts[i] = v, z
    return vals, pts


def _prove_slice(args) -> ProvenBound:
    """One task: the bound over a slice ``[lo, hi]`` of the lane. Its boxes close against the
    values ``known`` found along the whole lane and those ``known_values`` finds in the slice
    (whose points are evaluated first, so the slice's best value starts near its maximum: found
    only late, depth first, it would leave the early boxes split to a tolerance several times
    finer than ``rel_tol``)."""
    phys, lo, hi, rel_tol, max_boxes, known = args
    cuts = np.array([2, 2, 2, 2, 2, max(1, math.ceil((hi[5] - lo[5]) / 1.5))])
    _, local_pts = known_values(phys, lo, hi, n_s=13)
    return prove_max_abs(
        phys.residual,
        lo,
        hi,
        rel_tol=rel_tol,
        max_boxes=max_boxes,
        initial_splits=cuts,
        seed_points=local_pts,
        known_lower=known,
        form=FORM,
        batch=BATCH,
    )


def compute_proven_box(
    env,
    adapter,
    *,
    rel_tol: float = REL_TOL,
    max_boxes: int = 20_000_000,
    workers: int = 1,
    progress=None,
    resume: Path | None = None,
) -> ProvenBox:
    """Fit the minimax model, check the residual function against highway-env, and prove the
    bound by branch and bound over ``proof_domain`` (about 12 minutes on 2 workers): the lane is cut into slices of
    ``SLICE`` m, proven by ``workers`` processes (each slice closes boxes against the values
    ``known_values`` finds along the whole lane; ``max_boxes`` is each slice's budget), and the
    bound is the largest of theirs. ``progress(done, slices, boxes, upper)`` after every slice.
    ``resume``: a file where each finished slice is recorded (keyed by everything its result
    depends on, checksummed), so that a stopped run goes on where it was."""
    from ... import design_cache

    t0 = time.perf_counter()
    rk4 = LaneKeepingPhysics.from_env(env, adapter)
    lo, hi = proof_domain(env, adapter)
    err = conformance(env, adapter, rk4, lo, hi)
    if err > CONFORMANCE_TOL:
        raise ProofError(f"the residual function differs from highway-env's step by {err:.3g} (> {CONFORMANCE_TOL:g})")
    A, B, E, worst = fit_minimax_model(rk4, lo, hi)
    phys = replace(rk4, A=A, B=B, E=E)
    known, known_arg = known_values(phys, lo, hi)
    setup = time.perf_counter() - t0
    n = max(1, math.ceil((hi[5] - lo[5]) / SLICE))
    edges = np.linspace(lo[5], hi[5], n + 1)
    base = design_cache.cache_key(proof_inputs(env, adapter, rk4, rel_tol))
    tasks, keys = [], []
    for i in range(n):
        s_lo, s_hi = lo.copy(), hi.copy()
        s_lo[5], s_hi[5] = edges[i], edges[i + 1]
        tasks.append((phys, s_lo, s_hi, rel_tol, max_boxes, known))
        keys.append(f"{base}:{array_digest(s_lo, s_hi, known, A, B, E, np.array([rel_tol, max_boxes]))}")
    ordered = run_slices(_prove_slice, tasks, keys, workers=workers, resume=resume, progress=progress)
    return combine(
        ordered,
        known,
        known_arg,
        allowance=IMPLEMENTATION_ALLOWANCE,
        setup=setup,
        A=A,
        B=B,
        E=E,
        fit_worst=worst,
        s_range=np.array([lo[5], hi[5]]),
    )


def check_certificate(cert: ProvenBox, env, adapter) -> None:
    """Re-check a stored certificate (raises ``ProofError``): its model reproduces the values it
    claims to attain, no residual at the box's vertices and 2,000 random points exceeds its
    bound, and the residual function still matches this highway-env's step."""
    rk4 = LaneKeepingPhysics.from_env(env, adapter)
    lo, hi = proof_domain(env, adapter)
    phys = replace(rk4, A=cert.A, B=cert.B, E=cert.E)
    rng = np.random.default_rng(12345)
    corners = box_vertices(lo[:5], hi[:5])
    pts = np.r_[np.c_[corners, rng.uniform(lo[5], hi[5], corners.shape[0])], rng.uniform(lo, hi, (2000, 6))]
    check_stored(
        cert, phys.residual, pts, lambda: conformance(env, adapter, rk4, lo, hi, n=16, seed=7), CONFORMANCE_TOL
    )


SHIPPED = Path(__file__).with_name("certificates")


def certificate_key(env, adapter) -> tuple[dict, str]:
    """``(inputs, key)``: everything the certificate for this env and adapter depends on, and its
    cache key (``design_cache.cache_key`` of the inputs)."""
    from ... import design_cache

    inputs = proof_inputs(env, adapter, LaneKeepingPhysics.from_env(env, adapter))
    return inputs, design_cache.cache_key(inputs)


def proven_box(env, adapter, *, progress: bool = True, inputs_key: tuple[dict, str] | None = None) -> ProvenBox:
    """The certificate for this env and adapter: shipped with the package, else from the user's
    cache (``design_cache.cache_dir() / "proofs"``), else computed (about 20 minutes on one process, with a progress
    bar) and stored there. Any entry is used only if its inputs equal these exactly and it
    passes ``check_certificate``; otherwise one warning and a rebuild. ``inputs_key``: what
    ``certificate_key`` gives, if the caller has it already."""
    inputs, key = certificate_key(env, adapter) if inputs_key is None else inputs_key
    return load_or_prove(
        f"lane_keeping_{key}.json",
        inputs,
        SHIPPED,
        lambda cert: check_certificate(cert, env, adapter),
        lambda tick: compute_proven_box(env, adapter, progress=tick),
        "proving D for lane-keeping-v0 (once per configuration)",
        progress,
    )
