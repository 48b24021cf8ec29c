"""Long proofs run in slices: content digests, a checksummed resume file, a worker pool.

A proof over a large box (``bound.prove_max_abs``) is cut into independent tasks (slices of the
box); ``run_slices`` proves them in a process pool, reports progress after each, and appends
each result to a resume file under a key that names everything the result depends on, so that a
stopped run goes on where it was. A line that does not parse or whose checksum fails is proven
again, never trusted. ``ProvenBox`` is the certificate such a proof ships. Used by the
lane-keeping and racetrack proofs (``adapters/highway/lane_keeping_proof``, ``racetrack_proof``).
"""

from __future__ import annotations

import functools
import hashlib
import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .bound import ProvenBound

__all__ = [
    "ProofError",
    "ProvenBox",
    "array_digest",
    "check_stored",
    "combine",
    "load_or_prove",
    "read_records",
    "run_slices",
    "slice_record",
    "source_digest",
]


class ProofError(RuntimeError):
    """The proof cannot be made or trusted (the residual function does not match highway-env)."""


@functools.lru_cache(maxsize=8)
def source_digest(rels: tuple[str, ...]) -> str:
    """The package's source files ``rels`` (paths relative to ``rsca_gym/``), hashed once per
    process (they cannot change under a running one)."""
    root = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for rel in rels:
        h.update((root / rel).read_bytes())
    return h.hexdigest()[:32]


@dataclass(frozen=True)
class ProvenBox:
    """A certificate: for every x in X, u in U and place s in ``s_range`` (m) of the proof's
    domain, |x_{k+1} - (A x + B u + E psi_k)| <= ``bound`` (half-widths (q,), allowance included).

    ``A, B, E``: the model it is proven for (the minimax fit); ``fit_worst``: that fit's largest
    residual on its samples; ``attained`` (q,): the largest |d_i| found at points of the domain
    (``argmax`` (q, p): the points, in the proof's variables), so ``bound / attained`` is how
    close the proof is; ``boxes``, ``seconds``, ``converged``: the branch and bound's record."""

    bound: np.ndarray
    attained: np.ndarray
    argmax: np.ndarray
    A: np.ndarray
    B: np.ndarray
    E: np.ndarray
    fit_worst: np.ndarray
    s_range: np.ndarray
    boxes: int
    seconds: float
    converged: bool

    def to_json(self, inputs: dict) -> str:
        from .design_cache import canonical

        body = {f: canonical(getattr(self, f)) for f in self.__dataclass_fields__}
        return json.dumps({"inputs": canonical(inputs), "certificate": body}, sort_keys=True, indent=1)

    @classmethod
    def from_json(cls, text: str) -> tuple[ProvenBox, dict]:
        data = json.loads(text)
        body = data["certificate"]
        vals = {}
        for f, kind in cls.__annotations__.items():
            v = body[f]
            if kind == "np.ndarray":
                vals[f] = np.array([float.fromhex(t) for t in v["data"]]).reshape(v["shape"])
            elif kind == "int":
                vals[f] = int(v)
            elif kind == "float":
                vals[f] = float.fromhex(v["f"])
            else:
                vals[f] = bool(v)
        return cls(**vals), {"inputs": data["inputs"]}


def array_digest(*arrays: np.ndarray) -> str:
    """A digest of the float64 bytes of ``arrays``, in order."""
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    return h.hexdigest()[:32]


def slice_record(task_key: str, r: ProvenBound) -> str:
    """One line of the resume file: a slice's result under the key of its task, checksummed."""
    body = {"task": task_key, **{f: [float(t).hex() for t in np.ravel(getattr(r, f))] for f in ("upper", "lower")}}
    body.update(argmax=[float(t).hex() for t in r.argmax.ravel()], boxes=r.boxes, converged=r.converged)
    body["seconds"] = float(r.seconds).hex()
    text = json.dumps(body, sort_keys=True)
    return json.dumps({"body": body, "sha256": hashlib.sha256(text.encode()).hexdigest()})


def read_records(path: Path | None) -> dict[str, ProvenBound]:
    """The intact lines of a resume file, by task key (a line that does not parse or whose
    checksum fails is skipped: that slice is proven again)."""
    out: dict[str, ProvenBound] = {}
    if path is None or not path.exists():
        return out
    for line in path.read_text().splitlines():
        try:
            rec = json.loads(line)
            body = rec["body"]
            if hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest() != rec["sha256"]:
                continue
            arr = {f: np.array([float.fromhex(t) for t in body[f]]) for f in ("upper", "lower", "argmax")}
            out[body["task"]] = ProvenBound(
                arr["upper"],
                arr["lower"],
                arr["argmax"].reshape(arr["lower"].size, -1),
                int(body["boxes"]),
                bool(body["converged"]),
                float.fromhex(body["seconds"]),
            )
        except (ValueError, KeyError, TypeError):
            continue
    return out


def run_slices(
    prove: Callable[[tuple], ProvenBound],
    tasks: Sequence[tuple],
    keys: Sequence[str],
    *,
    workers: int = 1,
    resume: Path | None = None,
    progress: Callable[[int, int, int, np.ndarray], None] | None = None,
) -> list[ProvenBound]:
    """``prove(task)`` for every task (in ``workers`` processes; ``prove`` must be a module-level
    function), the results in the tasks' order. Tasks whose key has an intact record in
    ``resume`` are taken from it; every new result is appended there. ``progress(done, tasks,
    boxes, upper)`` after every task (``upper``: the largest bound so far)."""
    n = len(tasks)
    results: dict[int, ProvenBound] = {}
    done = read_records(resume)
    for i, k in enumerate(keys):
        if k in done:
            results[i] = done[k]
    todo = [i for i in range(n) if i not in results]

    def finished(i: int, r: ProvenBound) -> None:
        results[i] = r
        if resume is not None:
            with open(resume, "a") as fh:
                fh.write(slice_record(keys[i], r) + "\n")
        if progress is not None:
            up = np.max([q.upper for q in results.values()], axis=0)
            progress(len(results), n, sum(q.boxes for q in results.values()), up)

    if workers == 1:
        for i in todo:
            finished(i, prove(tasks[i]))
    else:
        from concurrent.futures import ProcessPoolExecutor, as_completed

        with ProcessPoolExecutor(max_workers=workers) as pool:
            futs = {pool.submit(prove, tasks[i]): i for i in todo}
            for f in as_completed(futs):
                finished(futs[f], f.result())
    return [results[i] for i in range(n)]


def combine(results: Sequence[ProvenBound], known: np.ndarray, known_arg: np.ndarray, **fields) -> ProvenBox:
    """The slices' results as one certificate: the largest bound plus ``fields["allowance"]``,
    the largest attained value (``known`` from before the slices included) and where, the boxes
    and the seconds summed (a resumed run's too) plus ``fields["setup"]``; the model and the
    rest from ``fields`` (A, B, E, fit_worst, s_range)."""
    upper = np.max([r.upper for r in results], axis=0)
    lower, argmax = known.copy(), known_arg.copy()
    for r in results:
        better = r.lower > lower
        lower[better], argmax[better] = r.lower[better], r.argmax[better]
    return ProvenBox(
        bound=upper + fields.pop("allowance"),
        attained=lower,
        argmax=argmax,
        boxes=int(sum(r.boxes for r in results)),
        seconds=fields.pop("setup") + float(sum(r.seconds for r in results)),
        converged=all(r.converged for r in results),
        **fields,
    )


def check_stored(
    cert: ProvenBox,
    residual: Callable[..., list],
    points: np.ndarray,
    conformance_error: Callable[[], float],
    tol: float,
) -> None:
    """The re-checks of a stored certificate (raises ``ProofError``): a converged finite bound,
    its model (``residual``) attains the values it records at its points, no residual at
    ``points`` ((k, p)) exceeds its bound, and the residual function still matches the
    simulator's step (``conformance_error()`` <= ``tol``)."""
    q = cert.attained.size
    if not (np.all(np.isfinite(cert.bound)) and cert.bound.shape == (q,) and cert.converged):
        raise ProofError(f"the certificate's bound is not a converged finite ({q},) box")
    at = np.abs(np.array(residual(*cert.argmax.T)))
    got = at[np.arange(q), np.arange(q)]
    if not np.allclose(got, cert.attained, rtol=1e-9, atol=1e-15):
        raise ProofError(f"the certificate's model attains {got}, not the recorded {cert.attained}")
    d = np.abs(np.array(residual(*points.T))).max(axis=1)
    if np.any(d > cert.bound):
        raise ProofError(f"a residual {d} exceeds the certificate's bound {cert.bound}")
    err = conformance_error()
    if err > tol:
        raise ProofError(f"the residual function differs from this highway-env's step by {err:.3g}")


def load_or_prove(
    name: str,
    inputs: dict,
    shipped: Path,
    check: Callable[[ProvenBox], None],
    compute: Callable[[Callable], ProvenBox],
    desc: str,
    progress: bool = True,
) -> ProvenBox:
    """A certificate ``name``: shipped in ``shipped``, else from the user's cache
    (``design_cache.cache_dir() / "proofs"``), else ``compute(tick)`` (a tqdm bar counting slices
    with ``progress``) and stored there. An entry is used only if its inputs equal ``inputs``
    exactly and ``check`` passes; otherwise one warning and a rebuild (``design_cache.load``)."""
    from . import design_cache

    def decode(data: bytes):
        return ProvenBox.from_json(data.decode())

    for folder in (shipped, design_cache.cache_dir() / "proofs"):
        cert = design_cache.load(folder / name, inputs, decode, lambda c, meta: check(c))
        if cert is not None:
            return cert
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(desc=desc, unit=" slices", mininterval=1.0)

    def tick(done, slices, boxes, upper):
        if bar is not None:
            bar.total, bar.n = slices, done
            bar.set_postfix_str(f"{boxes:,d} boxes, bound <= " + np.array2string(upper, precision=4), refresh=False)
            bar.refresh()

    try:
        cert = compute(tick)
    finally:
        if bar is not None:
            bar.close()
    if not cert.converged:
        raise ProofError(f"the bound did not converge within the box budget: {cert.bound}")
    design_cache.store(design_cache.cache_dir() / "proofs" / name, cert.to_json(inputs).encode())
    return cert
