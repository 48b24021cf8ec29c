"""The on-disk design cache: entries keyed by every input, checked on load, written atomically.

A design is expensive (0.2-0.5 s of LPs) and its guarantees depend on every input, so an entry
records the canonical form of all inputs next to the design. ``load`` returns an entry only if
it reads back, its recorded inputs equal the requested ones exactly, its content checksum
matches and the caller's ``check`` (the design's own LP re-certification) passes; otherwise it
warns once naming the file and returns ``None``, and the caller rebuilds and overwrites it.
``store`` writes to a temporary file in the same folder and renames it, so readers never see a
partial entry and two processes writing the same entry at once both leave a valid one.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

__all__ = ["cache_dir", "cache_key", "canonical", "load", "store"]

T = TypeVar("T")


def cache_dir() -> Path:
    """Design cache folder: ``$RSCA_GYM_CACHE`` or ``~/.cache/rsca_gym/designs``."""
    root = os.environ.get("RSCA_GYM_CACHE")
    return Path(root) if root else Path.home() / ".cache" / "rsca_gym" / "designs"


def canonical(value: Any) -> Any:
    """A JSON value that identifies ``value`` exactly (floats as ``float.hex``, arrays with shape).

    Handles numbers, strings, None, bools, numpy arrays, sequences, dicts and frozen dataclasses
    (by their fields), so a design input can never be reduced to a rounded or partial form.
    """
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        v = float(value)
        return {"f": v.hex()} if math.isfinite(v) else {"f": repr(v)}
    if isinstance(value, np.ndarray):
        a = np.ascontiguousarray(value, dtype=float)
        return {"shape": list(a.shape), "data": [float(v).hex() for v in a.reshape(-1)]}
    if isinstance(value, dict):
        return {str(k): canonical(v) for k, v in sorted(value.items(), key=lambda kv: str(kv[0]))}
    if isinstance(value, (list, tuple)):
        return [canonical(v) for v in value]
    fields = getattr(value, "__dataclass_fields__", None)
    if fields is not None:
        return {"type": type(value).__name__, **{f: canonical(getattr(value, f)) for f in fields}}
    raise TypeError(f"cannot form a cache key from a {type(value).__name__}")


def cache_key(inputs: dict) -> str:
    """SHA-256 (32 hex digits) of the canonical inputs."""
    text = json.dumps(canonical(inputs), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:32]


def load(
    path: Path,
    inputs: dict,
    decode: Callable[[bytes], tuple[T, dict]],
    check: Callable[[T, dict], None],
) -> T | None:
    """The entry at ``path`` if it is sound for ``inputs``, else ``None`` (with one warning).

    ``decode(bytes) -> (obj, meta)`` may raise anything on damaged data; ``meta["inputs"]`` must
    equal ``canonical(inputs)``; ``check(obj, meta)`` raises if the object fails its own checks.
    """
    if not path.exists():
        return None
    try:
        obj, meta = decode(path.read_bytes())
        if not isinstance(meta, dict) or meta.get("inputs") != canonical(inputs):
            raise ValueError("it was built for other inputs")
        check(obj, meta)
    except Exception as exc:  # every way a file can be damaged or foreign: rebuild, never crash or trust
        warnings.warn(f"rsca_gym design cache entry {path} is not usable ({exc}); rebuilding it", stacklevel=3)
        return None
    return obj


def store(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (temporary file in the same folder, then rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
