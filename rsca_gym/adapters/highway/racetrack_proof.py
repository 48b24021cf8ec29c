"""The disturbance box of ``racetrack-v0`` proven, not sampled (issue 30, second half).

The shield's residual on the racetrack (``racetrack_physics.RacetrackPhysics.residual``: highway-env's
Euler frames of its kinematic car, the track's polyline projection and the preview as the adapter
computes them) is bounded by branch and bound on second-order Taylor models (``bound.prove_max_abs``,
``FORM``) over the shield's X x U and every cell of one lap (each segment's span and the fans at
its vertices; the residual is periodic in s). Three outputs: the residual against the step's own
preview entry (e_y, e~_psi), and how far the next step's entry moves when the preview is
re-anchored there (``dw``). The certificate's D is ``bound[:2] + |E| bound[2]``: it covers the
residual against the entry anchored at the step and the one anchored a step earlier, which the
backup step uses (``racetrack.py``'s ``residual_previews``).

The model is refitted first so that its worst residual over the domain is smallest (the minimax
LP over the cells' vertices and uniform points, ``fit_minimax_model``). What the theorem assumes:

- libm's sin, cos and arctan within ``interval.LIBM_ULPS`` ulps;
- ``IMPLEMENTATION_ALLOWANCE`` covers the rounding of highway-env's and the adapter's float
  arithmetic against the real-number function bounded here, including ``Track.project``'s float
  comparisons near ties (the candidates are kept within ``racetrack_physics._TOL`` = 1e-9 m of
  their conditions; ties between the two readings of a fan are covered by both cells);
- the conformance check (``conformance``): the function equals highway-env's step and the
  adapter's readings to ``CONFORMANCE_TOL`` at random states of every kind of cell.
"""

from __future__ import annotations

import copy
import math
import time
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
from .racetrack_physics import RacetrackPhysics, _cell

__all__ = [
    "CONFORMANCE_TOL",
    "IMPLEMENTATION_ALLOWANCE",
    "REL_TOL",
    "ProofError",
    "certificate_key",
    "check_certificate",
    "compute_proven_box",
    "conformance",
    "disturbance_of",
    "fit_minimax_model",
    "proof_domain",
    "proven_box",
]

IMPLEMENTATION_ALLOWANCE = 1e-9  # added to every component of the proven bound (float rounding)
REL_TOL = 0.1  # the branch and bound stops when the bound is within 10 % of the largest value found
FORM = "taylor2"
BATCH = 4096
SLICE = 3.0  # m of track per branch-and-bound task (about 8 s each on this machine)
CONFORMANCE_TOL = 1e-9
PROOF_VERSION = 1
_SOURCES = (
    "interval.py",
    "affine.py",
    "taylor.py",
    "bound.py",
    "proof_runs.py",
    "adapters/highway/track.py",
    "adapters/highway/racetrack_physics.py",
    "adapters/highway/racetrack_proof.py",
)


def proof_domain(env, adapter, phys: RacetrackPhysics) -> tuple[np.ndarray, np.ndarray]:
    """The cells ``(lo, hi)`` ((n, 5) each: e_y, e~_psi, u~, r, code) of one lap in the shield's X x U."""
    X, U = adapter.shield_boxes(env)
    return phys.cells(0.0, phys.length, float(X.ub[0]), float(X.ub[1]), float(U.ub[0]))


def disturbance_of(bound: np.ndarray, E: np.ndarray) -> np.ndarray:
    """D (2,) from a proven ``bound`` (3,): ``bound[:2] + |E| bound[2]`` (see the module docstring)."""
    return bound[:2] + np.abs(np.asarray(E, float)[:, 0]) * bound[2]


# ---------------------------------------------------------------- sample points of the cells
def _cell_points(lo: np.ndarray, hi: np.ndarray, n_random: int, rng, every: int = 1) -> np.ndarray:
    """The 16 vertices of every ``every``-th cell and ``n_random`` uniform points in random cells ((k, 5))."""
    corners = box_vertices(np.zeros(4), np.ones(4))
    sel = np.arange(0, lo.shape[0], every)
    span = (hi - lo)[sel, :4]
    v = (lo[sel, None, :4] + corners[None] * span[:, None]).reshape(-1, 4)
    pts = np.c_[v, np.repeat(lo[sel, 4], corners.shape[0])]
    c = rng.integers(lo.shape[0], size=n_random)
    z = lo[c] + rng.uniform(0.0, 1.0, (n_random, 5)) * (hi[c] - lo[c])
    z[:, 4] = lo[c, 4]
    return np.r_[pts, z]


def fit_minimax_model(phys: RacetrackPhysics, lo: np.ndarray, hi: np.ndarray, seed: int = 0):
    """``(A, B, E, worst)``: per state component, the row [A_i B_i E_i] minimising the largest
    |residual_i| over the vertices of every 5th cell and 20,000 uniform points (one LP per row,
    ``model_fit.minimax_rows``). Only a choice of model: the bound is then proven for it."""
    pts = _cell_points(lo, hi, 20_000, np.random.default_rng(seed), every=5)
    d = np.array(phys.residual(*pts.T)[:2]).T
    i, kind = _cell(pts[:, 4])
    pre = phys._before(*pts[:, :4].T, i, kind)
    feats = np.c_[pts[:, :3], pre["psi0"] - pre["psi1"]]
    x1 = d + feats @ np.c_[phys.A, phys.B, phys.E].T
    rows, worst = minimax_rows(feats, x1)
    return rows[:, :2], rows[:, 2:3], rows[:, 3:4], worst


# ---------------------------------------------------------------- conformance with highway-env
def conformance(env, adapter, phys: RacetrackPhysics, n: int = 64, seed: int = 0) -> float:
    """Largest difference between ``phys``'s three outputs and highway-env's own step read by a
    fresh adapter on a private copy of the env, over ``n`` random points of random cells (fans
    within their triangles). Where the adapter reads the pose on another segment (on a vertex's
    inside, or a fan's float tie, see ``racetrack_physics``), the residual is compared at the
    cell of that reading."""
    from .racetrack import HighwayRacetrackAdapter

    sim = copy.deepcopy(env.unwrapped)
    ad = HighwayRacetrackAdapter(**_caps(adapter))
    ad.on_reset(sim, None, {})
    lo, hi = proof_domain(sim, ad, phys)
    rng = np.random.default_rng(seed)
    veh, tr = sim.vehicle, ad.track
    worst = 0.0
    for _ in range(n):
        c = int(rng.integers(lo.shape[0]))
        z = rng.uniform(lo[c], hi[c])
        z[4] = lo[c, 4]
        i, kind = divmod(int(z[4]), 3)
        if kind:
            theta = phys.hs[i + 1] - phys.hs[i] if kind == 1 else phys.hs[i] - phys.hs[i - 1]
            z[3] = math.copysign(min(abs(z[3]), abs(z[0]) * math.tan(abs(float(theta)))), z[3])
        px, py, s = phys.pose(z[:1], z[3:4], z[4:5])
        psi0 = float(tr.heading_rates(s, z[:1], phys.v, phys.ts, 1)[0, 0])
        veh.position = np.array([px[0], py[0]])
        veh.heading = float(tr.heading_at(s[0])) + z[1] + phys.X1 * psi0
        veh.speed = phys.v
        ad._s, ad._fp_key, ad._pv_key, ad._prev_preview = None, None, None, None
        xs = ad.state(sim)
        w_before = ad.preview(sim, 2)
        if abs(xs[0] - z[0]) > 1e-9:  # read on another segment (a tie): that cell's point
            s_read, e_read, _ = ad._foot_point(sim)
            z = _reading(phys, i, (z[3] + (kind == 1) * phys.seg[i], z[0]), (s_read, e_read), z[2], xs[1])
        sim.step(ad.to_action(np.array([z[2]])))
        x1 = ad.state(sim)
        w_after = ad.preview(sim, 2)
        d_env = np.r_[x1 - (phys.A @ xs + phys.B[:, 0] * z[2] + phys.E[:, 0] * w_before[0]), w_after[0] - w_before[1]]
        d = np.array([np.asarray(t).ravel()[0] for t in phys.residual(*[np.array([t]) for t in z])])
        worst = max(worst, float(np.max(np.abs(d - d_env))))
    return worst


def _reading(phys: RacetrackPhysics, i: int, q: tuple[float, float], reading: tuple[float, float], u: float, ep):
    """The cell point of the pose ``q`` (in segment i's frame) that the adapter reads as
    ``reading`` = (s, e_y) on another segment than the cell's (on a vertex's inside, or a float
    tie; see ``racetrack_physics``): the segment and clamp near i that reproduce it."""
    s_read, e_read = reading
    for k in range(i - 3, i + 4):
        rx, ry, cs, sn = phys._frame(np.array([i]), np.array([k]))
        t_raw = float(((q[0] - rx) * cs + (q[1] - ry) * sn)[0])
        e = float(((q[1] - ry) * cs - (q[0] - rx) * sn)[0])
        t = min(max(t_raw, 0.0), float(phys.seg[k]))
        s_off = (phys.sv[k] + t - s_read + phys.length / 2) % phys.length - phys.length / 2
        if abs(e - e_read) <= 1e-9 and abs(s_off) <= 1e-9:
            kind, r = (1, t_raw - phys.seg[k]) if t_raw > phys.seg[k] else (2, t_raw) if t_raw < 0 else (0, t_raw)
            return np.array([e, ep, u, r, 3 * k + kind])
    raise ProofError(f"the adapter's reading (s, e_y) = {reading} is no segment's near {i}")


def _caps(adapter) -> dict:
    return {"max_heading_error": adapter.max_heading_error, "max_slip": adapter.max_slip}


# ---------------------------------------------------------------- the proof in slices
def known_values(phys: RacetrackPhysics, lo: np.ndarray, hi: np.ndarray, n_random: int = 2000, starts: int = 3):
    """``(values (3,), points (3, 5))``: |outputs| attained in the cells ``lo, hi``, so that the
    branch and bound's boxes close against them from the start: every cell's vertices and
    ``n_random`` uniform points, each output's ``starts`` best polished by L-BFGS-B inside its
    cell. Lower bounds only: the proven bound does not depend on them."""
    from scipy.optimize import minimize

    pts = _cell_points(lo, hi, n_random, np.random.default_rng(0))
    at = np.abs(np.array(phys.residual(*pts.T))).T
    vals, best = np.zeros(3), np.zeros((3, 5))
    cell_of = {float(c): k for k, c in enumerate(lo[:, 4])}
    for j in range(3):
        for k in np.argsort(-at[:, j], kind="stable")[:starts]:
            if at[k, j] > vals[j]:
                vals[j], best[j] = at[k, j], pts[k]
            c = cell_of[float(pts[k, 4])]
            a, b = lo[c, :4], hi[c, :4]
            scale = np.where(b > a, b - a, 1.0)

            def neg(t, j=j, code=pts[k, 4], a=a, scale=scale):
                z = a + t * scale
                return -abs(float(np.asarray(phys.residual(*[np.array([v]) for v in (*z, code)])[j]).ravel()[0]))

            r = minimize(neg, (pts[k, :4] - a) / scale, method="L-BFGS-B", bounds=[(0.0, 1.0)] * 4)
            z = np.r_[np.clip(a + np.asarray(r.x) * scale, a, b), pts[k, 4]]
            v = -neg((z[:4] - a) / scale)
            if v > vals[j]:
                vals[j], best[j] = v, z
    return vals, best


def _prove_slice(args) -> ProvenBound:
    """One task: the bound over the cells of a slice of the track, its boxes closing against
    the lap's ``known`` values and the slice's own (whose points are evaluated first)."""
    phys, lo, hi, rel_tol, max_boxes, known = args
    _, local = known_values(phys, lo, hi, n_random=500)
    return prove_max_abs(
        phys.residual,
        lo,
        hi,
        rel_tol=rel_tol,
        max_boxes=max_boxes,
        initial_splits=np.array([4, 2, 2, 1, 1]),
        seed_points=local,
        known_lower=known,
        form=FORM,
        batch=BATCH,
    )


def proof_inputs(env, adapter, phys: RacetrackPhysics, rel_tol: float = REL_TOL) -> dict:
    """Everything the certificate depends on (its cache key): speed, periods, frames, the car,
    the steady-cornering gains, the linearised model the fit starts from, the track's tables
    (digest), the domain's caps, the tolerance, highway-env's version and the proof's source."""
    import highway_env

    X, U = adapter.shield_boxes(env)
    return {
        "what": "racetrack-v0 residual bound",
        "version": PROOF_VERSION,
        "source": source_digest(_SOURCES),
        "highway_env": str(highway_env.__version__),
        "physics": {f: getattr(phys, f) for f in ("v", "ts", "dt", "frames", "half_length", "X1", "U1", "half")},
        "linear_model": [phys.A, phys.B, phys.E],
        "track": array_digest(phys.vx, phys.vy, phys.ux, phys.uy, phys.seg, phys.sv, phys.hs, phys.kappa.ys),
        "domain": [X.lb, X.ub, U.lb, U.ub],
        "rel_tol": float(rel_tol),
        "form": FORM,
        "allowance": IMPLEMENTATION_ALLOWANCE,
    }


def _linear(env, adapter) -> RacetrackPhysics:
    """The physics with the linearised model (the fit's starting point, and the inputs' key)."""
    m = adapter.linear_model(env)
    return RacetrackPhysics.from_env(env, adapter, model=(m.A, m.B, m.E))


def compute_proven_box(
    env,
    adapter,
    *,
    rel_tol: float = REL_TOL,
    max_boxes: int = 5_000_000,
    workers: int = 1,
    progress=None,
    resume: Path | None = None,
) -> ProvenBox:
    """Check the residual function against highway-env, fit the minimax model, and prove the
    bound over one lap in slices of ``SLICE`` m (``workers`` processes; ``max_boxes`` per slice;
    ``progress(done, slices, boxes, upper)`` after each; ``resume`` as in ``proof_runs``)."""
    from ... import design_cache

    t0 = time.perf_counter()
    lin = _linear(env, adapter)
    err = conformance(env, adapter, lin)
    if err > CONFORMANCE_TOL:
        raise ProofError(f"the residual function differs from highway-env's step by {err:.3g} (> {CONFORMANCE_TOL:g})")
    lo, hi = proof_domain(env, adapter, lin)
    A, B, E, worst = fit_minimax_model(lin, lo, hi)
    phys = RacetrackPhysics.from_env(env, adapter, model=(A, B, E))
    known, known_arg = known_values(phys, lo, hi)
    setup = time.perf_counter() - t0
    n = max(1, math.ceil(phys.length / SLICE))
    edges = np.linspace(0.0, phys.length, n + 1)
    s_cell = phys.sv[(lo[:, 4] // 3).astype(int)]
    base = design_cache.cache_key(proof_inputs(env, adapter, lin, rel_tol))
    tasks, keys = [], []
    for k in range(n):
        sel = (s_cell >= edges[k]) & ((s_cell < edges[k + 1]) | (k == n - 1))
        tasks.append((phys, lo[sel], hi[sel], rel_tol, max_boxes, known))
        keys.append(f"{base}:{array_digest(lo[sel], hi[sel], known, A, B, E, np.array([rel_tol, max_boxes]))}")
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
        s_range=np.array([0.0, phys.length]),
    )


def check_certificate(cert: ProvenBox, env, adapter) -> None:
    """Re-check a stored certificate (raises ``ProofError``): its model reproduces the values it
    claims to attain, no output at 4,000 points of the cells (their vertices included) exceeds its
    bound, and the residual function still matches this highway-env's step."""
    phys = RacetrackPhysics.from_env(env, adapter, model=(cert.A, cert.B, cert.E))
    lo, hi = proof_domain(env, adapter, phys)
    pts = _cell_points(lo, hi, 2000, np.random.default_rng(12345), every=max(1, lo.shape[0] // 125))
    check_stored(cert, phys.residual, pts, lambda: conformance(env, adapter, phys, n=16, seed=7), CONFORMANCE_TOL)


SHIPPED = Path(__file__).with_name("certificates")


def certificate_key(env, adapter) -> tuple[dict, str]:
    """``(inputs, key)``: everything the certificate for this env and adapter depends on, and its key."""
    from ... import design_cache

    inputs = proof_inputs(env, adapter, _linear(env, adapter))
    return inputs, design_cache.cache_key(inputs)


def proven_box(env, adapter, *, progress: bool = True) -> ProvenBox:
    """The certificate for this env and adapter: shipped with the package, else from the user's
    cache, else computed (about 16 minutes on one process, with a progress bar) and stored there.
    An entry is used only if its inputs equal these exactly and it passes ``check_certificate``."""
    inputs, key = certificate_key(env, adapter)
    return load_or_prove(
        f"racetrack_{key}.json",
        inputs,
        SHIPPED,
        lambda cert: check_certificate(cert, env, adapter),
        lambda tick: compute_proven_box(env, adapter, progress=tick),
        "proving D for racetrack-v0 (once per configuration)",
        progress,
    )
