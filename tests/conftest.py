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
