"""Proven bounds of max |f_j| over a box by branch and bound on interval enclosures.

``prove_max_abs(f, lo, hi)`` returns, for each output ``f_j`` of ``f`` (written for
``rsca_gym.interval``: it runs on floats and on Intervals), a number ``U_j`` with
``|f_j(z)| <= U_j`` for *every* z in the box (a theorem, up to the libm assumption stated in
``interval.py``), and the largest ``|f_j|`` found at the centres of the boxes visited (``L_j``, a
lower bound of the true maximum, attained). Boxes are split in two along the variable that
contributes most to the enclosure widths (|∇f| x width) until, for every output, each box's
enclosure is within ``rel_tol`` of the best value found (``U_j <= (1 + rel_tol) L_j``), or the
box budget runs out (then ``U_j`` is still proven, only looser; ``converged`` says which).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .interval import enclose

__all__ = ["ProvenBound", "box_vertices", "prove_max_abs"]


def box_vertices(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The 2^p vertices ((2^p, p)) of the box ``[lo, hi]`` ((p,) each)."""
    return np.array(np.meshgrid(*zip(lo, hi, strict=True), indexing="ij")).reshape(len(lo), -1).T


@dataclass(frozen=True)
class ProvenBound:
    """``upper`` (q,): proven sup of |f_j|; ``lower`` (q,): the largest |f_j| attained at a
    visited point (``argmax``: (q, p) those points); ``boxes``: boxes evaluated; ``converged``:
    ``upper <= (1 + rel_tol) lower`` for every output."""

    upper: np.ndarray
    lower: np.ndarray
    argmax: np.ndarray
    boxes: int
    converged: bool
    seconds: float


def prove_max_abs(
    f: Callable[..., list],
    lo: np.ndarray,
    hi: np.ndarray,
    *,
    rel_tol: float = 0.05,
    abs_tol: float | np.ndarray = 0.0,
    max_boxes: int = 2_000_000,
    batch: int = 16384,
    initial_splits: np.ndarray | None = None,
    seed_points: np.ndarray | None = None,
    known_lower: np.ndarray | None = None,
    progress: Callable[[int, np.ndarray, np.ndarray], None] | None = None,
    form: str = "mean_value",
) -> ProvenBound:
    """Proven ``max |f_j|`` over the box ``[lo, hi]`` ((p,) each), or over the union of boxes
    ``lo[k], hi[k]`` ((k, p) each: cells of a domain that is not one box); see the module docstring.
    A variable whose range is a point in every box (a cell's label) is never cut.

        ``abs_tol`` (scalar or (q,)): a box also counts as done for output j when its enclosure is
        within ``abs_tol_j`` of the best value. ``initial_splits`` ((p,) ints): the box is first cut
        into this many equal parts per variable (a grid), which helps periodic variables.
        ``seed_points`` ((k, p)): points of the box where f is evaluated first, so that the best value
        starts high (the box's vertices, where residual maxima often lie) and boxes close sooner.
        ``known_lower`` ((q,)): values |f_j| attains somewhere (e.g. elsewhere in a larger box this one
        is a slice of): a box closes against them too; the bound stays a bound of this box.
        ``progress(boxes, upper, lower, pending)`` is called after every batch (``pending``: boxes still open).
    """
    import time

    from . import affine, taylor

    forms = {
        "mean_value": enclose,
        "affine": affine.enclose,
        "monotone": affine.enclose_monotone,
        "taylor2": taylor.enclose,
    }
    if form not in forms:
        raise ValueError(f"prove_max_abs: form must be one of {sorted(forms)}, got {form!r}")
    enclosure = forms[form]
    t0 = time.perf_counter()
    cells_lo, cells_hi = np.atleast_2d(np.asarray(lo, float)), np.atleast_2d(np.asarray(hi, float))
    if cells_lo.ndim != 2 or cells_lo.shape != cells_hi.shape or np.any(~(cells_lo <= cells_hi)):
        raise ValueError(f"prove_max_abs: need lo <= hi of one shape, got {lo} and {hi}")
    lo, hi = cells_lo.min(axis=0), cells_hi.max(axis=0)  # the hull
    p = lo.size
    cuts = np.ones(p, int) if initial_splits is None else np.asarray(initial_splits, int)
    q_lo, q_hi = _grid(cells_lo, cells_hi, cuts)
    stack_lo, stack_hi = [q_lo], [q_hi]
    domain = (cells_hi - cells_lo).max(axis=0)  # the widest cell's widths (the split's scale)
    lower = upper = argmax = None
    done_upper = None
    seed_at = None
    if seed_points is not None:
        pts = np.clip(np.atleast_2d(np.asarray(seed_points, float)), lo, hi)
        seed_at = (
            np.nan_to_num(np.abs(np.stack([np.asarray(v, float) for v in f(*pts.T)], axis=1))),
            pts,
        )  # the largest enclosure bound among the boxes already closed, per output
    boxes = 0
    while stack_lo:
        b_lo, b_hi = np.concatenate(stack_lo), np.concatenate(stack_hi)
        stack_lo, stack_hi = [], []
        if b_lo.shape[0] > batch:  # work on the newest boxes first (depth first keeps memory small)
            stack_lo.append(b_lo[:-batch])
            stack_hi.append(b_hi[:-batch])
            b_lo, b_hi = b_lo[-batch:], b_hi[-batch:]
        e_lo, e_hi, at_c, gmag, *where = enclosure(f, b_lo, b_hi)
        boxes += b_lo.shape[0]
        mid = 0.5 * (b_lo + b_hi)
        # the points where the values at_c were attained: the box centres, or per output (m, q, p)
        pts = where[0] if where else np.broadcast_to(mid[:, None, :], (mid.shape[0], at_c.shape[1], p))
        at = np.abs(at_c)  # values attained at the centres (up to rounding)
        box_up = np.nan_to_num(np.maximum(np.abs(e_lo), np.abs(e_hi)), nan=np.inf)
        at = np.nan_to_num(at, nan=0.0)
        if lower is None:
            q = at.shape[1]
            lower, argmax, done_upper = np.zeros(q), np.zeros((q, p)), np.zeros(q)
            tol_abs = np.broadcast_to(np.asarray(abs_tol, float), (q,))
            if seed_at is not None:
                k = np.argmax(seed_at[0], axis=0)
                lower, argmax = seed_at[0][k, np.arange(q)].copy(), seed_at[1][k].copy()
        best = np.argmax(at, axis=0)
        for j in range(lower.size):
            if at[best[j], j] > lower[j]:
                lower[j], argmax[j] = at[best[j], j], pts[best[j], j]
        best_known = lower if known_lower is None else np.maximum(lower, known_lower)
        target = np.maximum((1.0 + rel_tol) * best_known, best_known + tol_abs)
        open_ = np.any(box_up > target, axis=1)
        if boxes >= max_boxes:
            open_[:] = False  # out of budget: close everything at its current enclosure
        closed = ~open_
        if np.any(closed):
            done_upper = np.maximum(done_upper, box_up[closed].max(axis=0))
        if np.any(open_):
            o_lo, o_hi = b_lo[open_], b_hi[open_]
            width = (e_hi - e_lo)[open_]
            g = _split_dim(o_lo, o_hi, gmag[open_], box_up[open_] > target[None, :], width, domain)
            m = np.arange(o_lo.shape[0])
            cut = 0.5 * (o_lo[m, g] + o_hi[m, g])
            left_hi, right_lo = o_hi.copy(), o_lo.copy()
            left_hi[m, g], right_lo[m, g] = cut, cut
            stack_lo += [o_lo, right_lo]
            stack_hi += [left_hi, o_hi]
        upper = done_upper.copy()
        pending = sum(b.shape[0] for b in stack_lo)
        if progress is not None:
            progress(boxes, upper, lower, pending)
        if not pending:
            break
    assert upper is not None and lower is not None and argmax is not None
    ref = lower if known_lower is None else np.maximum(lower, known_lower)
    conv = bool(np.all(upper <= np.maximum((1.0 + rel_tol) * ref, ref + tol_abs) * (1 + 1e-12)))
    return ProvenBound(upper, lower, argmax, boxes, conv and boxes < max_boxes, time.perf_counter() - t0)


def _grid(cells_lo: np.ndarray, cells_hi: np.ndarray, cuts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each cell ``[lo_k, hi_k]`` ((k, p) each) cut into ``cuts`` (p,) equal parts per variable: (n, p) each."""
    p = cuts.size
    idx = np.stack(np.meshgrid(*[np.arange(c) for c in cuts], indexing="ij"), axis=-1).reshape(-1, p)
    parts_lo, parts_hi = [], []
    for c_lo, c_hi in zip(cells_lo, cells_hi, strict=True):
        grids = [np.linspace(c_lo[i], c_hi[i], cuts[i] + 1) for i in range(p)]
        q_lo = np.stack([grids[i][idx[:, i]] for i in range(p)], axis=1)
        q_hi = np.stack([grids[i][idx[:, i] + 1] for i in range(p)], axis=1)
        q_lo[:, cuts == 1], q_hi[:, cuts == 1] = c_lo[cuts == 1], c_hi[cuts == 1]  # exact ends
        parts_lo.append(q_lo)
        parts_hi.append(q_hi)
    return np.concatenate(parts_lo), np.concatenate(parts_hi)


def _split_dim(
    lo: np.ndarray,
    hi: np.ndarray,
    gmag: np.ndarray,
    open_out: np.ndarray,
    width: np.ndarray | None = None,
    domain: np.ndarray | None = None,
) -> np.ndarray:
    """Per box, the variable to cut: the largest sum over the still-open outputs of
    max |∂f_j/∂z_i| x width_i (``gmag``: (m, q, p)), plus the share of the enclosure's ``width``
    ((m, q)) those terms do not explain (a Taylor model's remainder, which a table's deviation
    over a wide range can dominate) given out by the box's widths relative to the ``domain``
    ((p,)): cutting only the variables the polynomial part names would leave a remainder owed
    to another one, and the box would never close. A box whose enclosure is unknown (infinite)
    for an open output is cut along its widest variable relative to the domain."""
    w = hi - lo
    contrib = gmag * w[:, None, :]  # (m, q, p)
    if width is not None and domain is not None:
        rest = np.nan_to_num(width - contrib.sum(axis=2), nan=0.0, posinf=0.0)  # unexplained width (m, q)
        rel = np.where(domain > 0, w / np.where(domain > 0, domain, 1.0), 0.0)
        share = rel / np.maximum(rel.sum(axis=1, keepdims=True), 1e-300)
        contrib = contrib + np.maximum(rest, 0.0)[:, :, None] * share[:, None, :]
    score = np.einsum("mq,mqp->mp", open_out.astype(float), contrib)
    if width is not None and domain is not None:
        unknown = np.any(open_out & ~np.isfinite(width), axis=1)
        if np.any(unknown):
            score[unknown] = rel[unknown]
    score[w <= 0.0] = -math.inf
    return np.argmax(score, axis=1)
