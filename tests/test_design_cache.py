"""The design cache never trusts its files: damaged or foreign entries are rebuilt with one warning."""

from __future__ import annotations

import dataclasses
import io
import json
import multiprocessing as mp
import warnings

import numpy as np
import pytest

import rsca_gym as rg
from rsca_gym import design as design_mod
from rsca_gym.design import DesignVerificationError, verify_design
from rsca_gym.sets import HPolytope

MODEL = rg.lateral_error_model(12.0)


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("RSCA_GYM_CACHE", str(tmp_path))
    monkeypatch.setattr(design_mod, "_MEMO", {})
    return tmp_path


def _entry(cache_path):
    (f,) = list(cache_path.glob("*.npz"))
    return f


def _rebuilt(cache_path, level=1e-2):
    """Load through the cache, expecting one warning naming the damaged file; returns the design."""
    path = _entry(cache_path)
    design_mod._MEMO.clear()
    with pytest.warns(UserWarning, match=str(path.name)) as rec:
        d = rg.design_rsca(MODEL, level)
    assert len([w for w in rec if "design cache" in str(w.message)]) == 1
    # the entry was rewritten: it now loads without a warning
    design_mod._MEMO.clear()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        again = rg.design_rsca(MODEL, level)
    assert again.fingerprint == d.fingerprint
    return d


def _rewrite(path, **changes):
    """Rewrite an npz entry with some arrays (or the meta) replaced."""
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays.update(changes)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    path.write_bytes(buf.getvalue())


def test_a_valid_design_of_another_level_under_a_key_is_not_returned(cache):
    # before: design_rsca(12 m/s, 1e-2) returned the stored D = 1e-4 design (3 of 12 episodes violated)
    good = rg.design_rsca(MODEL, 1e-2)
    path = _entry(cache)
    other = rg.design_rsca(MODEL, 1e-4, cache=False)
    path.write_bytes(other.to_bytes({"inputs": "forged"}))
    d = _rebuilt(cache)
    assert d.D.ub[0] == 1e-2 and d.fingerprint == good.fingerprint


def test_a_foreign_entry_with_copied_inputs_is_not_returned(cache):
    rg.design_rsca(MODEL, 1e-2)
    path = _entry(cache)
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(str(z["meta"][()]))
    other = rg.design_rsca(MODEL, 1e-4, cache=False)
    path.write_bytes(other.to_bytes({"inputs": meta["inputs"]}))  # right inputs, wrong design
    assert _rebuilt(cache).D.ub[0] == 1e-2


@pytest.mark.parametrize(
    "damage",
    ["truncated", "empty", "flipped byte", "npy file", "json list meta", "content edited", "sets edited"],
)
def test_damaged_entries_are_rebuilt(cache, damage):
    # before: BadZipFile, EOFError, Bad CRC-32, TypeError crashed design_rsca
    good = rg.design_rsca(MODEL, 1e-2)
    path = _entry(cache)
    data = path.read_bytes()
    if damage == "truncated":
        path.write_bytes(data[: len(data) // 2])
    elif damage == "empty":
        path.write_bytes(b"")
    elif damage == "flipped byte":  # inside Z's offsets (a byte of zip metadata may be harmless)
        b = bytearray(data)
        at = data.index(np.ascontiguousarray(good.Z.h).tobytes())
        b[at + 3] ^= 0x40
        path.write_bytes(bytes(b))
    elif damage == "npy file":
        buf = io.BytesIO()
        np.save(buf, np.arange(5.0))
        path.write_bytes(buf.getvalue())
    elif damage == "json list meta":
        _rewrite(path, meta=np.array(json.dumps([1, 2, 3])))
    elif damage == "content edited":  # Z made smaller, checksum left as it was
        with np.load(path, allow_pickle=False) as z:
            h = z["Z_h"] * 0.5
        _rewrite(path, Z_h=h)
    else:  # Z made smaller and the checksum recomputed: only the LP re-certification can tell
        smaller = dataclasses.replace(good, Z=HPolytope(good.Z.H, 0.5 * good.Z.h, normalize=False))
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"][()]))
        path.write_bytes(smaller.to_bytes({"inputs": meta["inputs"]}))
        with pytest.raises(DesignVerificationError, match="tube"):
            verify_design(smaller)
    assert _rebuilt(cache).fingerprint == good.fingerprint


def test_no_flipped_byte_anywhere_gives_a_different_design(cache):
    """Flip one byte at 30 places across the file: each load either rebuilds (with the warning) or
    returns exactly the stored design (the byte was zip metadata that does not change the content)."""
    good = rg.design_rsca(MODEL, 1e-2)
    path = _entry(cache)
    data = path.read_bytes()
    rebuilt = 0
    for at in np.linspace(0, len(data) - 1, 30).astype(int):
        b = bytearray(data)
        b[at] ^= 0x40
        path.write_bytes(bytes(b))
        design_mod._MEMO.clear()
        with warnings.catch_warnings(record=True) as rec:
            warnings.simplefilter("always")
            d = rg.design_rsca(MODEL, 1e-2)
        rebuilt += any("design cache" in str(w.message) for w in rec)
        assert d.fingerprint == good.fingerprint
    assert rebuilt >= 20


def _build_into(folder: str, q) -> None:
    import os

    os.environ["RSCA_GYM_CACHE"] = folder
    import rsca_gym as rg_child

    d = rg_child.design_rsca(rg_child.lateral_error_model(12.0), 1e-2)
    q.put(d.fingerprint)


def test_two_processes_writing_one_entry_at_once(cache):
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    procs = [ctx.Process(target=_build_into, args=(str(cache), q)) for _ in range(2)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(120)
        assert p.exitcode == 0
    prints = {q.get(timeout=5), q.get(timeout=5)}
    assert len(prints) == 1
    assert not list(cache.glob("*.tmp"))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert rg.design_rsca(MODEL, 1e-2).fingerprint in prints


def test_every_input_is_part_of_the_key(cache):
    a = rg.design_rsca(MODEL, 1e-2)
    assert rg.design_rsca(MODEL, 1e-2) is a  # the in-process memo
    b = rg.design_rsca(MODEL, 1e-2, constraints=rg.LaneConstraints(max_steering=0.4))
    c = rg.design_rsca(rg.lateral_error_model(12.0, params=rg.VehicleParams(m=3000.0)), 1e-2)
    d = rg.design_rsca(MODEL, np.array([1e-2, 1e-2, 1e-2, 1e-2 + 1e-17]))
    assert len({x.fingerprint for x in (a, b, c)}) == 3
    assert d.D.ub[3] > a.D.ub[3] and len(list(cache.glob("*.npz"))) == 4
