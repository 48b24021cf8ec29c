"""The command-line jobs: one clear line and exit code 2 on bad input, nothing written, and the
same behaviour from every entry point (checkout script, ``python -m``, console script)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _run(args: list[str], cwd: Path = ROOT, timeout: int = 600) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    return subprocess.run(args, cwd=cwd, capture_output=True, text=True, timeout=timeout, env=env)


def _script(name: str) -> str:
    """The console script installed next to this interpreter (an editable or wheel install)."""
    path = Path(sys.executable).parent / name
    found = str(path) if path.exists() else shutil.which(name)
    if found is None:
        pytest.fail(f"console script {name} is not installed: pip install -e . creates it")
    return found


@pytest.mark.parametrize(
    "flags, names",
    [
        (["--speed", "50"], "--speed"),
        (["--speed", "5:50", "--speed-resolution", "15"], "--speed"),
        (["--disturbance", "1"], "--disturbance"),
        (["--disturbance", "-1"], "--disturbance"),
        (["--timesteps", "0"], "--timesteps"),
        (["--n-envs", "0"], "--n-envs"),
        (["--seed", "-1"], "--seed"),
        (["--torch-threads", "-2"], "--torch-threads"),
    ],
)
def test_train_refuses_bad_flags_in_one_line_before_writing(tmp_path, flags, names):
    out = tmp_path / "run"
    p = _run([sys.executable, "train.py", "--out", str(out), "--no-progress-bar", *flags])
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("rsca-train: error:") and names in lines[0], p.stderr
    assert not out.exists()  # nothing written, no worker started


def test_train_refuses_to_overwrite_a_run(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "model.zip").write_text("an earlier run")
    p = _run([sys.executable, "train.py", "--out", str(out), "--filter", "none", "--timesteps", "64"])
    assert p.returncode == 2 and "--overwrite" in p.stderr
    assert (out / "model.zip").read_text() == "an earlier run"


def test_design_printer_refuses_bad_flags_in_one_line():
    for flags in (["--speed", "50"], ["--curvature", "0.1"], ["--speed", "-3"]):
        p = _run([sys.executable, "-m", "rsca_gym", *flags])
        assert p.returncode == 2, p.stderr
        assert len(p.stderr.strip().splitlines()) == 1 and "error" in p.stderr


@pytest.mark.parametrize("job", ["train", "evaluate"])
def test_every_entry_point_has_the_same_help(job):
    texts = {
        "checkout": _run([sys.executable, f"{job}.py", "--help"]).stdout,
        "module": _run([sys.executable, "-m", f"rsca_gym.{job}", "--help"]).stdout,
        "script": _run([_script(f"rsca-{job}"), "--help"]).stdout,
    }
    assert texts["checkout"].startswith(f"usage: rsca-{job}")
    assert texts["checkout"] == texts["module"] == texts["script"]


def test_every_entry_point_writes_the_same_json(tmp_path):
    flags = ["--n", "2", "--seed", "4", "--no-progress"]
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    pa = _run([sys.executable, "evaluate.py", *flags, "--json", str(a)])
    pb = _run([_script("rsca-evaluate"), *flags, "--json", str(b)], cwd=tmp_path)
    assert pa.returncode == 0 and pb.returncode == 0, pa.stderr + pb.stderr
    assert a.read_bytes() == b.read_bytes()
    assert f"wrote {b}" in pb.stdout
    assert len(json.loads(a.read_text())["scenarios"]) == 4


def test_ctrl_c_in_training_saves_the_model_and_the_log_in_a_few_lines(tmp_path):
    """SIGINT to the whole process group (what a terminal's Ctrl-C does) once learning runs:
    exit code 130, the model and the log so far saved, a few lines and no traceback."""
    import signal
    import time

    out = tmp_path / "run"
    p = subprocess.Popen(
        [sys.executable, "train.py", "--timesteps", "400000", "--out", str(out), "--no-progress-bar"],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        env={**os.environ, "PYTHONWARNINGS": "ignore"},
        # a job started with & by a non-interactive shell ignores SIGINT, and so would its children
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    t0 = time.time()
    while not (out / "tb").exists() and time.time() - t0 < 300 and p.poll() is None:
        time.sleep(0.5)
    assert (out / "tb").exists(), "training did not start within 300 s"
    time.sleep(3)  # a few rollouts into learning
    os.killpg(p.pid, signal.SIGINT)
    try:
        _, err = p.communicate(timeout=120)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        pytest.fail("training did not stop within 120 s of Ctrl-C")
    assert p.returncode == 130, err
    assert "Traceback" not in err and len(err.strip().splitlines()) <= 3, err
    assert "interrupted after" in err and "--overwrite" in err
    assert (out / "model.zip").stat().st_size > 1000
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] is True and summary["timesteps"] > 0


def test_import_rsca_gym_registers_the_envs_and_loads_nothing_heavy():
    """``import rsca_gym`` in a fresh interpreter: the envs are registered, and neither scipy nor
    any extra (torch, stable-baselines3, highway-env, matplotlib) is imported until used."""
    code = (
        "import sys, rsca_gym, gymnasium as gym;"
        "heavy = [m for m in ('scipy', 'torch', 'stable_baselines3', 'highway_env', 'matplotlib') if m in sys.modules];"
        "assert not heavy, heavy;"
        "assert 'rsca_gym/LaneKeeping-v1' in gym.registry;"
        "env = gym.make('rsca_gym/LaneKeeping-v1'); env.reset(seed=0);"
        "assert rsca_gym.SafetyWrapper.__name__ == 'SafetyWrapper'"
    )
    p = _run([sys.executable, "-c", code])
    assert p.returncode == 0, p.stderr


def test_a_missing_extra_is_named_in_one_line(tmp_path, monkeypatch):
    """Without stable-baselines3 (hidden: not importable and not found, as if never installed),
    rsca-train and ppo: controllers name the extra to install."""
    hide = tmp_path / "hide"
    hide.mkdir()
    (hide / "sitecustomize.py").write_text("import sys\nsys.modules['stable_baselines3'] = None  # hidden\n")
    env = {**os.environ, "PYTHONPATH": f"{hide}{os.pathsep}{ROOT}", "PYTHONWARNINGS": "ignore"}
    for argv in (
        [sys.executable, "train.py", "--timesteps", "64", "--out", str(tmp_path / "run")],
        [sys.executable, "evaluate.py", "--n", "3", "--controllers", "ppo:runs/none"],
    ):
        p = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=300, env=env)
        err = p.stderr.strip().splitlines()
        assert p.returncode == 2 and len(err) == 1, p.stderr
        assert "pip install 'rsca-gym[train]'" in err[0], err
    assert not (tmp_path / "run").exists()


# ---------------------------------------------------------------- examples/train_racetrack.py
RACETRACK = str(ROOT / "examples" / "train_racetrack.py")


def test_train_racetrack_help_explains_every_option():
    p = _run([sys.executable, RACETRACK, "--help"], timeout=120)
    assert p.returncode == 0
    flags = ("--env", "--filter", "--timesteps", "--n-envs", "--seed", "--policy-frequency", "--out", "--overwrite")
    for flag in (*flags, "--torch-threads"):
        assert flag in p.stdout
    assert "Ctrl-C" in p.stdout and "(default 20000)" in p.stdout


def test_train_racetrack_refuses_bad_flags_before_any_work(tmp_path):
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "model.zip").write_text("earlier result")
    cases = [
        (["--seed", "-1"], "--seed"),
        (["--timesteps", "0"], "--timesteps"),
        (["--torch-threads", "-2"], "--torch-threads"),
        (["--policy-frequency", "10"], "--policy-frequency"),
        (["--policy-frequency", "1"], "--policy-frequency"),  # highway-v0's, not racetrack-v1's
        (["--env", "highway-v1"], "--env"),
        (["--out", str(tmp_path / "run")], "--overwrite"),
        (["--filter", "following"], "--filter following"),  # racetrack-v1's default env has no such shield
        (["--env", "highway-v0", "--vehicles", "-1", "--filter", "following"], "--vehicles"),
    ]
    for args, flag in cases:
        p = _run([sys.executable, RACETRACK, *args], timeout=120)
        assert p.returncode == 2, (args, p.stderr)
        assert len(p.stderr.strip().splitlines()) <= 2 and flag in p.stderr, p.stderr  # usage + one line
    assert (tmp_path / "run" / "model.zip").read_text() == "earlier result"
