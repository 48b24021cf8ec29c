import json

import pytest

from rsca_gym.cli import evaluate
from rsca_gym.evaluation import Job, run_job, summarize, wilson_interval
from rsca_gym.obstacles import Obstacle
from rsca_gym.scenarios import Scenario


def _run(tmp_path, name, *extra):
    out = tmp_path / f"{name}.json"
    assert evaluate.main(["--n", "6", "--seed", "3", "--no-progress", "--json", str(out), *extra]) == 0
    return out


def test_summary_is_a_recount_of_the_rows(tmp_path):
    data = json.loads(_run(tmp_path, "a", "--filters", "rsca,sca,none").read_text())
    rows = data["scenarios"]
    assert {
        "scenario",
        "filter",
        "controller",
        "success",
        "detections",
        "first_detection_distance_m",
        "violations",
    } <= set(rows[0])
    assert len(rows) == 6 * 3
    for key, e in data["summary"]["by_filter_controller"].items():
        rs = [r for r in rows if f"{r['filter']}/{r['controller']}" == key]
        assert e["scenarios"] == len(rs)
        assert e["successes"] == sum(r["success"] for r in rs)
        assert e["violations"] == sum(r["violations"] for r in rs)
        assert e["detections_per_scenario"] == pytest.approx(sum(r["detections"] for r in rs) / len(rs))
        assert sum(v["failures"] for v in e["failures_by_level"].values()) == len(rs) - e["successes"]
        assert e["success_ci95"] == pytest.approx(list(wilson_interval(e["successes"], len(rs))))
    assert data["summary"]["by_filter_controller"]["rsca/pure-pursuit"]["successes"] == 6
    assert data["summary"]["by_filter_controller"]["none/pure-pursuit"]["successes"] == 0  # PP hits every obstacle


def test_same_seed_byte_identical_json_for_any_worker_count(tmp_path):
    a = _run(tmp_path, "w1", "--workers", "1").read_bytes()
    b = _run(tmp_path, "w2", "--workers", "2").read_bytes()
    assert a == b


def test_ray_backend_gives_the_same_json(tmp_path):
    pytest.importorskip("ray")
    a = _run(tmp_path, "local").read_bytes()
    b = _run(tmp_path, "ray", "--backend", "ray").read_bytes()
    assert a == b


def test_constructed_sca_failure_is_counted():
    # a wide obstacle at high speed and the largest disturbance, worst-case noise: the nominal
    # plan grazes the obstacle's bound and the disturbance pushes the car over it
    sc = Scenario(speed=20.0, disturbance_bound=1e-2, obstacles=(Obstacle.centered(60.0, 8.0, 2.5),))
    rows = [run_job(Job(0, sc, f, "pure-pursuit", seed=1, disturbance_mode="vertex")) for f in ("sca", "rsca")]
    sca, rsca = rows
    assert not sca.success and sca.violations > 0
    assert rsca.success and rsca.violations == 0
    s = summarize(rows)
    assert s["by_filter_controller"]["sca/pure-pursuit"]["failures"] == 1
    assert s["by_filter_controller"]["rsca/pure-pursuit"]["failures"] == 0


def test_wilson_interval_known_values():
    lo, hi = wilson_interval(0, 120)
    assert lo == 0.0 and hi == pytest.approx(0.0310, abs=5e-4)
    lo, hi = wilson_interval(83, 120)  # 69 %
    assert lo == pytest.approx(0.6052, abs=2e-3) and hi == pytest.approx(0.7671, abs=2e-3)


@pytest.mark.parametrize(
    "argv, msg",
    [
        (["--filters", "cbf"], "unknown filter"),
        (["--controllers", "joystick"], "unknown controller"),
        (["--controllers", "ppo:/nonexistent/run"], "no trained policy"),
        (["--n", "0"], "--n"),
        (["--workers", "0"], "--workers"),
        (["--plots", "README.md"], "--plots README.md is a file"),
    ],
)
def test_bad_input(argv, msg, capsys):
    with pytest.raises(SystemExit) as exc:
        evaluate.main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and msg in err[0] and err[0].startswith("rsca-evaluate: error:"), err


def test_plots_are_written(tmp_path):
    evaluate.main(["--n", "3", "--no-progress", "--plots", str(tmp_path / "figs")])
    for f in ("showcase.png", "success_rates.png", "detection_distances.png"):
        assert (tmp_path / "figs" / f).stat().st_size > 5000


def test_outputs_are_checked_before_any_work(tmp_path, capsys):
    """An existing file is not replaced without --overwrite, and an unwritable place is named,
    both in one line with exit code 2 before a single episode runs."""
    existing = tmp_path / "old.json"
    existing.write_text("keep me")
    blocker = tmp_path / "afile"
    blocker.write_text("x")
    cases = [
        (["--json", str(existing)], "exists: pass --overwrite"),
        (["--csv", str(blocker / "sub" / "rows.csv")], "cannot write into"),
        (["--json", "/proc/rsca.json"], "cannot write into /proc"),
    ]
    for argv, msg in cases:
        with pytest.raises(SystemExit) as exc:
            evaluate.main(["--n", "3", "--no-progress", *argv])
        assert exc.value.code == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and msg in err[0], err
    assert existing.read_text() == "keep me"
    figs = tmp_path / "figs"
    figs.mkdir()
    (figs / "showcase.png").write_bytes(b"old")
    with pytest.raises(SystemExit):
        evaluate.main(["--n", "3", "--no-progress", "--plots", str(figs)])
    assert "already holds showcase.png" in capsys.readouterr().err
    assert evaluate.main(["--n", "3", "--no-progress", "--json", str(existing), "--overwrite"]) == 0
    assert json.loads(existing.read_text())["summary"]


def test_a_zero_success_bar_is_labelled_and_histogram_fills_match_their_outlines(tmp_path, monkeypatch):
    """Figures: a filter with 0 % success still shows its value (no bar height to see), and each
    histogram fill has the colour of its outline and legend entry."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rsca_gym import plots

    figs = []
    monkeypatch.setattr(plt, "close", lambda fig=None: figs.append(fig))
    summary = {
        "by_filter_controller": {
            "rsca/pp": {"failures_by_level": {"0.01": {"n": 5, "failures": 0}}},
            "none/pp": {"failures_by_level": {"0.01": {"n": 5, "failures": 5}}},
        }
    }
    plots.success_bars(summary, tmp_path / "s.png")
    texts = [t.get_text() for t in figs[-1].axes[0].texts]
    assert "0 %\nn=5" in texts and "100 %\nn=5" in texts
    from types import SimpleNamespace

    rows = [
        SimpleNamespace(filter=f, first_detection_distance_m=d)  # the two fields the histogram reads
        for f, d in [("rsca", 3.0), ("rsca", 4.0), ("sca", 5.0), ("sca", 6.0)]
    ]
    plots.detection_histogram(rows, tmp_path / "h.png")
    ax = figs[-1].axes[0]
    outlines = [p for p in ax.patches if not p.get_fill()]
    fills = [p for p in ax.patches if p.get_fill()]
    assert {matplotlib.colors.to_hex(p.get_edgecolor()) for p in outlines} == {
        matplotlib.colors.to_hex(p.get_facecolor()) for p in fills
    }


def test_tables_list_the_filters_in_the_order_given(capsys):
    assert evaluate.main(["--n", "3", "--no-progress", "--filters", "sca,rsca,none"]) == 0
    lines = [ln.split()[0] for ln in capsys.readouterr().out.splitlines() if ln.endswith("m") or "%" in ln]
    first = [ln for ln in lines if ln.endswith("/pure-pursuit")][:3]
    assert first == ["sca/pure-pursuit", "rsca/pure-pursuit", "none/pure-pursuit"], first
