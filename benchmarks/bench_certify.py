"""Time one RSCA certify call (N = 30) against the raw QP solves of the same problems.

Records the Supervisor problems of the paper's showcase (obstacle 50 m ahead on the centre line,
12 m/s, d = 1e-2, a centre-line tracking driver) and times, on exactly those instances:

- ``certify``: the whole step (x̂, pre-check, vectors, solve, verification, decision);
- raw solve, default backend (DAQP): the solver call alone on prebuilt vectors;
- raw solve, other backend (PIQP);
- the same QP written in CVXPY with parameters (dev-only dependency), solved by OSQP and Clarabel.

Run: ``python benchmarks/bench_certify.py`` (table) or ``--json`` (one JSON object).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

import rsca_gym as rg
from rsca_gym.constraints import LaneConstraints
from rsca_gym.corridors import lane_schedule
from rsca_gym.obstacles import Obstacle
from rsca_gym.qp import DAQPBackend, PIQPBackend
from rsca_gym.rsca import RSCA


def record_instances(vx=12.0, d=1e-2):
    """Run the showcase once; return the filter, the schedule, and the operating steps (x_k, u_o, k)."""
    des = rg.design_rsca(rg.lateral_error_model(vx), d)
    c = LaneConstraints()
    steps = 120
    sch = lane_schedule(c, 0.1, vx, steps + 1, [Obstacle.centered(50.0, 5.0, 2.0)])
    f = RSCA(des)
    x = np.zeros(4)
    f.reset(x, sch)
    rng = np.random.default_rng(0)
    rec = []
    for k in range(steps):
        u_o = np.clip(np.array([-0.05 * x[0] - 0.6 * x[2] - 0.05 * x[1]]), -0.59, 0.59)
        if f.mode == "operating":
            rec.append((x.copy(), u_o.copy(), k))
        dec = f.certify(x, u_o, k)
        x = des.model.A @ x + des.model.B @ dec.u_applied + rng.uniform(-d, d, 4)
    return des, sch, rec


def time_certify(des, sch, rec, repeats):
    f = RSCA(des)
    out = []
    for _ in range(repeats):
        f.reset(np.zeros(4), sch)
        for x, u, k in rec:  # the recorded steps in order reproduce the same decisions
            t = time.perf_counter()
            f.certify(x, u, k)
            out.append(time.perf_counter() - t)
    return np.array(out)


def qp_vectors(des, sch, rec):
    """The (f, lower, upper) vectors each recorded step hands to the solver."""
    f = RSCA(des)
    f.reset(np.zeros(4), sch)
    mpc = f._sup_mpc
    vecs = []
    captured = {}

    class Spy:
        name = "spy"

        def setup(self, H, G, nb):
            pass

        def solve(self, fv, lo, up):
            captured["v"] = (fv.copy(), lo.copy(), up.copy())
            return inner.solve(fv, lo, up)

    inner = mpc.backend
    mpc.backend = Spy()
    for x, u, k in rec:
        captured.clear()
        f.certify(x, u, k)
        if "v" in captured:
            vecs.append(captured["v"])
    mpc.backend = inner
    return mpc, vecs


def time_backend(backend, mpc, vecs, repeats):
    backend.setup(mpc.H, mpc.G, mpc.nu)
    out, feasible = [], 0
    for _ in range(repeats):
        for fv, lo, up in vecs:
            t = time.perf_counter()
            r = backend.solve(fv, lo, up)
            out.append(time.perf_counter() - t)
            feasible += r.status == "optimal"
    return np.array(out), feasible // repeats


def time_cvxpy(mpc, vecs, solver):
    import cvxpy as cp

    nb = mpc.nu
    z = cp.Variable(mpc.nz)
    fp = cp.Parameter(mpc.nz)
    lo = cp.Parameter(mpc.G.shape[0] + nb)
    up = cp.Parameter(mpc.G.shape[0] + nb)
    Hs = 0.5 * (mpc.H + mpc.H.T)
    L = np.linalg.cholesky(Hs + 1e-12 * np.eye(mpc.nz))
    G_ext = np.vstack([np.eye(nb, mpc.nz), mpc.G])
    cons = [G_ext @ z >= lo, G_ext @ z <= up]
    prob = cp.Problem(cp.Minimize(0.5 * cp.sum_squares(L.T @ z) + fp @ z), cons)
    out, feasible = [], 0
    for fv, lov, upv in vecs:
        fp.value = fv
        lo.value = np.maximum(lov, -1e20)
        up.value = np.minimum(upv, 1e20)
        t = time.perf_counter()
        prob.solve(solver=solver)
        out.append(time.perf_counter() - t)
        feasible += prob.status == "optimal"
    return np.array(out), feasible


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=50, help="passes over the recorded instances")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--no-cvxpy", action="store_true", help="skip the CVXPY rows")
    a = ap.parse_args()
    des, sch, rec = record_instances()
    certify = time_certify(des, sch, rec, a.repeats)
    mpc, vecs = qp_vectors(des, sch, rec)
    raw, feas_d = time_backend(DAQPBackend(), mpc, vecs, a.repeats)
    piqp_t, feas_p = time_backend(PIQPBackend(), mpc, vecs, max(1, a.repeats // 5))
    rows = [("certify (whole step, DAQP)", certify), ("raw solve DAQP (default)", raw), ("raw solve PIQP", piqp_t)]
    res = {
        "instances": len(vecs),
        "feasible_daqp": feas_d,
        "feasible_piqp": feas_p,
        "certify_median_us": 1e6 * float(np.median(certify)),
        "certify_p99_us": 1e6 * float(np.percentile(certify, 99)),
        "raw_solve_median_us": 1e6 * float(np.median(raw)),
        "raw_solve_p99_us": 1e6 * float(np.percentile(raw, 99)),
        "piqp_median_us": 1e6 * float(np.median(piqp_t)),
    }
    if not a.no_cvxpy:
        for solver in ("OSQP", "CLARABEL"):
            try:
                t, feas = time_cvxpy(mpc, vecs, solver)
            except Exception as exc:  # solver not installed
                print(f"(CVXPY with {solver} skipped: {exc})")
                continue
            rows.append((f"CVXPY + {solver}", t))
            res[f"cvxpy_{solver.lower()}_median_us"] = 1e6 * float(np.median(t))
            res[f"feasible_cvxpy_{solver.lower()}"] = feas
        if "cvxpy_osqp_median_us" in res:
            res["cvxpy_median_us"] = res["cvxpy_osqp_median_us"]
    if a.json:
        print(json.dumps(res))
        return
    base = res["raw_solve_median_us"]
    print(
        f"Supervisor TMPC, N = 30, {mpc.nz} variables, {mpc.G.shape[0]} rows + {mpc.nu} bounds; {len(vecs)} instances"
    )
    print(f"{'what':32s} {'median us':>10s} {'p99 us':>10s} {'/ raw DAQP':>11s}")
    for name, t in rows:
        med, p99 = 1e6 * np.median(t), 1e6 * np.percentile(t, 99)
        print(f"{name:32s} {med:10.1f} {p99:10.1f} {med / base:10.2f}x")
    print(f"feasible verdicts: DAQP {feas_d}, PIQP {feas_p} of {len(vecs)}")
    if "cvxpy_median_us" in res:
        print(f"certify is {res['cvxpy_median_us'] / res['certify_median_us']:.0f}x faster than CVXPY + OSQP")


if __name__ == "__main__":
    main()
