"""Time RSCA ``certify`` against the raw DAQP update + solve of exactly the QPs it solved.

Records every filter call (``reset`` and ``certify``, with their schedules) of shielded Pure
Pursuit episodes on three scenario families (the paper's single obstacle, multi-obstacle layouts,
traffic), replays them through a fresh filter (same calls in the same order, so the same
decisions and the same warm starts) and times:

- ``certify``: the whole call (checks, x̂, pre-check, the QP vectors, every solve, verification,
  the decision; for traffic also binding the refreshed schedule);
- ``raw DAQP``: the solver's ``update`` + ``solve`` alone, replayed per QP backend on the vectors
  that call handed over, summed over the QPs of the call (0 for calls that solved none);
- on the paper family also the same QP sequence under PIQP, and the most used Supervisor QP in
  CVXPY with parameters (OSQP, Clarabel; dev-only dependency).

It also reports how many QPs a call solves (the share of calls with more than one: the terminal
family and the alternatives cost extra solves only there). Run: ``python benchmarks/bench_certify.py``
(table) or ``--json``; ``--episodes`` per family.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import time

import numpy as np

from rsca_gym import SafetyWrapper, fast
from rsca_gym.agents import PurePursuit
from rsca_gym.envs import LaneKeepingEnv
from rsca_gym.qp import DAQPBackend, PIQPBackend
from rsca_gym.rsca import RSCA, SafetyFilter
from rsca_gym.scenarios import PaperScenarioSampler
from rsca_gym.schedule import InfeasibleStartError

FAMILIES = ("paper", "multi", "traffic")


def record_calls(family: str, episodes: int, seed: int = 0) -> list[tuple]:
    """Every ``reset``/``certify`` call of the RSCA filter over shielded Pure Pursuit episodes."""
    log: list[tuple] = []
    orig_reset, orig_certify = SafetyFilter.reset, SafetyFilter.certify

    def rec_reset(self, x0, schedule):
        log.append(("reset", self.design, np.array(x0, dtype=float), schedule))
        return orig_reset(self, x0, schedule)

    def rec_certify(self, x_k, u_o, k, constraints=None):
        log.append(("certify", np.array(x_k, dtype=float), np.array(u_o, dtype=float), k, constraints))
        return orig_certify(self, x_k, u_o, k, constraints)

    env = SafetyWrapper(LaneKeepingEnv(scenario_sampler=PaperScenarioSampler(family=family)), filter="rsca")
    pp = PurePursuit()
    SafetyFilter.reset, SafetyFilter.certify = rec_reset, rec_certify
    try:
        for ep in range(episodes):
            try:
                obs, _ = env.reset(seed=seed + ep)
            except Exception:  # a refused layout (BlockedRoadError): nothing to time
                continue
            done = False
            while not done:
                obs, _, term, trunc, _ = env.step(pp.predict(obs)[0])
                done = term or trunc
    finally:
        SafetyFilter.reset, SafetyFilter.certify = orig_reset, orig_certify
    return log


class _Recorder(DAQPBackend):
    """DAQP that logs every solve's vectors (for the raw replay); one per QP problem."""

    def __init__(self, registry: list) -> None:
        super().__init__()
        self.index = len(registry)
        registry.append(self)
        self.setup_args = None
        self.calls: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self.current: list | None = None

    def setup(self, H, G, n_bounded):
        self.setup_args = (H, G, n_bounded)
        super().setup(H, G, n_bounded)

    def solve(self, f, lower, upper):
        self.calls.append((f.copy(), lower.copy(), upper.copy()))
        if self.current is not None:
            self.current.append((self.index, len(self.calls) - 1))
        return super().solve(f, lower, upper)


def replay(log: list[tuple], solver, timed: bool, paths: tuple[bool, ...] = (False,)) -> list[tuple[list, list]]:
    """Run the logged calls through fresh filters (one per design, as the wrapper keeps them),
    one set per entry of ``paths`` (True: built on the numpy reference instead of the compiled
    checks), interleaved call by call so that a slow spell of the machine hits every path alike.
    Returns ``(times, decisions)`` per path."""
    filters: list[dict[str, SafetyFilter]] = [{} for _ in paths]
    out: list[tuple[list, list]] = [([], []) for _ in paths]
    live: list = [None for _ in paths]
    for entry in log:
        if entry[0] == "reset":
            _, design, x0, schedule = entry
            for i, numpy_path in enumerate(paths):
                f = filters[i].get(design.fingerprint)
                if f is None:
                    with fast.reference() if numpy_path else contextlib.nullcontext():
                        f = filters[i][design.fingerprint] = RSCA(design, solver=solver)
                try:
                    f.reset(x0, schedule)
                    live[i] = f
                except InfeasibleStartError:
                    live[i] = None
            continue
        _, x, u, k, constraints = entry
        for i, f in enumerate(live):
            if f is None:
                continue
            t = time.perf_counter()
            dec = f.certify(x, u, k, constraints)
            if timed:
                out[i][0].append(time.perf_counter() - t)
            out[i][1].append(dec)
    return out


def _same(a, b) -> bool:
    """The same mode and the same applied input, to the bit."""
    return a.mode == b.mode and a.u_applied.tobytes() == b.u_applied.tobytes()


def measure(family: str, episodes: int) -> dict:
    log = record_calls(family, episodes)
    registry: list[_Recorder] = []
    per_call: list[list] = []
    current: list = []

    def factory(role):
        r = _Recorder(registry)
        r.current = current
        return r

    # recording replay: which QPs (backend, solve index) each certify call made
    orig = SafetyFilter.certify

    def tracking(self, *a, **kw):
        current.clear()
        dec = orig(self, *a, **kw)
        per_call.append(list(current))
        return dec

    SafetyFilter.certify = tracking
    try:
        ((_, rec_decisions),) = replay(log, factory, timed=False)
    finally:
        SafetyFilter.certify = orig
    # timed replay with plain DAQP backends: the same calls, the same decisions
    # timed replay, the compiled and the numpy reference path side by side, call by call
    (times, decisions), (times_np, decisions_np) = replay(log, "daqp", timed=True, paths=(False, True))
    same = all(_same(a, b) and _same(a, c) for a, b, c in zip(rec_decisions, decisions, decisions_np, strict=True))
    # raw replay: each backend's solves in their original order (the same warm starts)
    raw = {}
    for r in registry:
        b = DAQPBackend()
        b.setup(*r.setup_args)
        for j, (fv, lo, up) in enumerate(r.calls):
            t = time.perf_counter()
            b.solve(fv, lo, up)
            raw[(r.index, j)] = time.perf_counter() - t
    raw_call = np.array([sum(raw[q] for q in qs) for qs in per_call])
    cert, cert_np = np.array(times), np.array(times_np)
    qps = np.array([len(qs) for qs in per_call])
    res = {
        "family": family,
        "episodes": episodes,
        "calls": int(cert.size),
        "decisions_identical": bool(same and len(rec_decisions) == len(decisions)),
        "certify_median_us": 1e6 * float(np.median(cert)),
        "certify_p99_us": 1e6 * float(np.percentile(cert, 99)),
        "raw_daqp_median_us": 1e6 * float(np.median(raw_call)),
        "raw_daqp_p99_us": 1e6 * float(np.percentile(raw_call, 99)),
        "ratio_of_medians": float(np.median(cert) / np.median(raw_call)),
        "compiled": fast.enabled(),
        "certify_numpy_median_us": 1e6 * float(np.median(cert_np)),
        "numpy_ratio_of_medians": float(np.median(cert_np) / np.median(raw_call)),
        "overhead_median_us": 1e6 * float(np.median(cert - raw_call)),
        "mean_qps_per_call": float(qps.mean()),
        "share_more_than_one_qp": float(np.mean(qps > 1)),
        "share_no_qp": float(np.mean(qps == 0)),
    }
    one = qps == 1
    if one.any():
        res["one_qp_certify_median_us"] = 1e6 * float(np.median(cert[one]))
        res["one_qp_raw_median_us"] = 1e6 * float(np.median(raw_call[one]))
        res["one_qp_ratio_of_medians"] = float(np.median(cert[one]) / np.median(raw_call[one]))
    if family == "paper":
        res.update(other_solvers(registry))
    return res


def other_solvers(registry: list[_Recorder], cvxpy_instances: int = 300) -> dict:
    """PIQP on every recorded QP sequence; CVXPY on the most used backend's first instances."""
    out = {}
    t_piqp = []
    for r in registry:
        b = PIQPBackend()
        b.setup(*r.setup_args)
        for fv, lo, up in r.calls:
            t = time.perf_counter()
            b.solve(fv, lo, up)
            t_piqp.append(time.perf_counter() - t)
    out["piqp_per_qp_median_us"] = 1e6 * float(np.median(t_piqp))
    busiest = max(registry, key=lambda r: len(r.calls))
    d = DAQPBackend()
    d.setup(*busiest.setup_args)
    t_d = []
    for fv, lo, up in busiest.calls[:cvxpy_instances]:
        t = time.perf_counter()
        d.solve(fv, lo, up)
        t_d.append(time.perf_counter() - t)
    out["daqp_per_qp_median_us"] = 1e6 * float(np.median(t_d))
    try:
        import cvxpy as cp
    except ImportError:
        return out
    H, G, nb = busiest.setup_args
    nz = H.shape[0]
    z = cp.Variable(nz)
    fp, lo, up = cp.Parameter(nz), cp.Parameter(G.shape[0] + nb), cp.Parameter(G.shape[0] + nb)
    L = np.linalg.cholesky(0.5 * (H + H.T) + 1e-12 * np.eye(nz))
    G_ext = np.vstack([np.eye(nb, nz), G])
    prob = cp.Problem(cp.Minimize(0.5 * cp.sum_squares(L.T @ z) + fp @ z), [G_ext @ z >= lo, G_ext @ z <= up])
    for solver in ("OSQP", "CLARABEL"):
        ts = []
        try:
            for fv, lov, upv in busiest.calls[:cvxpy_instances]:
                fp.value, lo.value, up.value = fv, np.maximum(lov, -1e20), np.minimum(upv, 1e20)
                t = time.perf_counter()
                prob.solve(solver=solver)
                ts.append(time.perf_counter() - t)
        except Exception as exc:  # solver not installed
            print(f"(CVXPY with {solver} skipped: {exc})")
            continue
        out[f"cvxpy_{solver.lower()}_per_qp_median_us"] = 1e6 * float(np.median(ts))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=40, help="shielded episodes recorded per family")
    ap.add_argument("--families", default=",".join(FAMILIES), help="comma-separated subset of paper,multi,traffic")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    a = ap.parse_args()
    fams = [s.strip() for s in a.families.split(",") if s.strip()]
    bad = [s for s in fams if s not in FAMILIES]
    if bad:
        ap.error(f"unknown family {bad[0]!r}; choose from {', '.join(FAMILIES)}")
    res = {fam: measure(fam, a.episodes) for fam in fams}
    if a.json:
        print(json.dumps(res))
        return
    print(f"certify vs the raw DAQP update + solve of the same QPs ({a.episodes} Pure Pursuit episodes per family)")
    head = f"{'family':8s} {'calls':>6s} {'certify med/p99 us':>19s} {'raw med/p99 us':>15s} {'ratio':>6s}"
    head += f" {'numpy path us':>13s} {'ratio':>6s}"
    print(head + f" {'1-QP ratio':>10s} {'QPs/call':>8s} {'>1 QP':>6s} {'0 QP':>6s}  same")
    for fam, r in res.items():
        print(
            f"{fam:8s} {r['calls']:6d} {r['certify_median_us']:9.1f}/{r['certify_p99_us']:<9.1f}"
            f" {r['raw_daqp_median_us']:7.1f}/{r['raw_daqp_p99_us']:<7.1f} {r['ratio_of_medians']:5.2f}x"
            f" {r['certify_numpy_median_us']:13.1f} {r['numpy_ratio_of_medians']:5.2f}x"
            f" {r.get('one_qp_ratio_of_medians', float('nan')):9.2f}x {r['mean_qps_per_call']:8.2f}"
            f" {100 * r['share_more_than_one_qp']:5.1f}% {100 * r['share_no_qp']:5.1f}%  {r['decisions_identical']}"
        )
    p = res.get("paper", {})
    if "daqp_per_qp_median_us" in p:
        print("one QP alone (the paper family's most used Supervisor problem), median us:")
        names = {
            "daqp_per_qp_median_us": "DAQP",
            "piqp_per_qp_median_us": "PIQP (all QPs)",
            "cvxpy_osqp_per_qp_median_us": "CVXPY + OSQP",
            "cvxpy_clarabel_per_qp_median_us": "CVXPY + Clarabel",
        }
        for key, name in names.items():
            if key in p:
                print(f"  {name:18s} {p[key]:9.1f}  ({p[key] / p['daqp_per_qp_median_us']:.1f}x DAQP)")
    print("ratio: median certify / median raw; 1-QP: the same over calls that solved exactly one QP;")
    print(
        f"numpy path: the same calls through filters on the numpy reference (compiled checks in use: {fast.enabled()});"
    )
    print("same: identical decisions (mode, u_applied to the bit) across the recording, compiled and numpy replays")


if __name__ == "__main__":
    main()
