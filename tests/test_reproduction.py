"""The paper's SCA read literally (``sca-x0``) beside our default reading (``sca``), issue 15."""

from __future__ import annotations

import json

import numpy as np
import pytest

import rsca_gym as rg
from rsca_gym.cli import evaluate
from rsca_gym.constraints import LaneConstraints
from rsca_gym.corridors import lane_schedule
from rsca_gym.evaluation import wilson_interval
from rsca_gym.rsca import SCA, SCAx0

C = LaneConstraints()


def _controller_mode(cls, x_next):
    """A filter in Controller mode at step 1 (a detection at k = 0), then asked from ``x_next``."""
    des = rg.design_rsca(rg.lateral_error_model(12.0), 1e-2)
    f = cls(des, handback="never")
    x0 = np.array([7.0, 0.3, 0.0, 0.0])  # heading out of the road: full lock left is detected at once
    f.reset(x0, lane_schedule(C, 0.1, 12.0, 100))
    assert f.certify(x0, np.array([des.U.ub[0]]), 0).mode == "backup"
    return f.certify(np.asarray(x_next, dtype=float), np.array([0.0]), 1)


def test_the_literal_sca_controller_is_infeasible_on_a_graze_where_sca_is_feasible():
    graze = [C.edge_limit + 1e-4, 0.0, 0.0, 0.0]  # 0.1 mm outside X_1
    lit, ours = _controller_mode(SCAx0, graze), _controller_mode(SCA, graze)
    assert lit.controller_failure and not lit.feasible
    assert ours.mode == "controller" and ours.feasible and not ours.controller_failure
    for cls in (SCA, SCAx0):  # a clean state: both Controllers are feasible
        clean = _controller_mode(cls, [7.0, -0.2, 0.0, 0.0])
        assert clean.feasible and not clean.controller_failure


def test_every_filters_summary_is_a_recount_of_its_rows(tmp_path, capsys):
    out = tmp_path / "r.json"
    assert (
        evaluate.main(["--n", "6", "--seed", "2", "--no-progress", "--filters", "rsca,sca,sca-x0", "--json", str(out)])
        == 0
    )
    text = capsys.readouterr().out
    data = json.loads(out.read_text())
    rows = data["scenarios"]
    assert {r["filter"] for r in rows} == {"rsca", "sca", "sca-x0"}
    for e in data["summary"]["by_filter_controller"].values():
        rs = [r for r in rows if r["filter"] == e["filter"] and not r["refused"]]
        for key, failed in (
            ("controller_infeasible", lambda r: r["controller_failures"] > 0),
            ("violated", lambda r: r["violations"] > 0),
        ):
            m = e[key]
            k = sum(failed(r) for r in rs)
            assert (m["n"], m["count"]) == (len(rs), k)
            assert m["ci95"] == pytest.approx(list(wilson_interval(k, len(rs))))
            for lvl, g in m["by_level"].items():
                assert g["count"] == sum(failed(r) for r in rs if f"{r['level']:g}" == lvl)
        assert e["controller_failures"] == sum(r["controller_failures"] for r in rs)
        # the printed counts by level name their level, in the table's order 1e-2, 1e-3, 1e-4
        (line,) = [ln for ln in text.splitlines() if ln.strip().startswith(e["filter"] + "/") and "any violation" in ln]
        for key, what in (("controller_infeasible", "after a detection"), ("violated", "any violation")):
            lv = e[key]["by_level"]
            want = ", ".join(
                f"{n}: {lv[k]['count']}" for n, k in (("1e-2", "0.01"), ("1e-3", "0.001"), ("1e-4", "0.0001"))
            )
            assert f"({want})" in line.split(what, 1)[1].split(";")[0], line
    for key, e in data["summary"]["earlier_intervention"].items():
        sca = key.split("/")[0]
        assert e["against"] == sca and e["scenarios_compared"] == 6
        assert e["rsca_earlier_ci95"] == pytest.approx(list(wilson_interval(e["rsca_earlier"], 6)))
