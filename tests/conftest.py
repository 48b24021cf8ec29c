"""Shared fixtures: a per-session design cache so tests never touch the user's cache."""

import os
import tempfile

import pytest

os.environ.setdefault("RSCA_GYM_CACHE", tempfile.mkdtemp(prefix="rsca_gym_test_cache_"))


@pytest.fixture(scope="session")
def designs():
    """Designs at the paper's three disturbance levels and three speeds, built once."""
    import rsca_gym as rg

    return {
        (vx, d): rg.design_rsca(rg.lateral_error_model(vx), d) for vx in (5.0, 12.0, 20.0) for d in (1e-2, 1e-3, 1e-4)
    }


@pytest.fixture
def shipped_only(monkeypatch):
    """The shipped certificates (lane-keeping-v0's, racetrack-v0's) or a quick failure: a stale
    one (any edit of a proof's source) must not make a test prove for 20 minutes."""
    from rsca_gym.adapters.highway import lane_keeping_proof as lkp
    from rsca_gym.adapters.highway import racetrack_proof as rtp

    monkeypatch.setattr(
        lkp, "compute_proven_box", lambda *a, **k: pytest.fail("stale certificate: run python scripts/prove_boxes.py")
    )
    monkeypatch.setattr(
        rtp,
        "compute_proven_box",
        lambda *a, **k: pytest.fail("stale certificate: run python scripts/prove_racetrack.py"),
    )
