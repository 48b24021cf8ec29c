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

__all__ = ["ProvenBox", "array_digest", "read_records", "run_slices", "slice_record", "source_digest"]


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
