"""Every snippet in README.md runs as pasted: Python blocks are executed in a fresh interpreter,
and every shell command line's script exists and its flags parse."""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
BLOCKS = re.findall(r"```(\w+)\n(.*?)```", README, flags=re.S)
PYTHON = [code for lang, code in BLOCKS if lang == "python"]
SHELL = [line for lang, code in BLOCKS if lang == "bash" for line in code.splitlines() if line.strip()]


@pytest.mark.parametrize("code", PYTHON, ids=[f"python-{i}" for i in range(len(PYTHON))])
def test_python_snippet_runs_as_pasted(code, tmp_path):
    env = {**os.environ, "MPLBACKEND": "Agg"}
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=600, env=env)
    assert p.returncode == 0, f"README snippet failed:\n{code}\n--- stderr ---\n{p.stderr[-3000:]}"


def _commands(line: str) -> list[list[str]]:
    line = line.split("  #")[0].split(" # ")[0]
    return [shlex.split(part) for part in line.split("&&") if part.strip()]


def test_shell_commands_name_real_scripts_and_valid_flags():
    from rsca_gym.cli import evaluate, train

    parsers = {"train": train.build_parser, "evaluate": evaluate.build_parser}
    checked = 0
    for line in SHELL:
        for argv in _commands(line):
            if argv[:2] == ["python", "-m"] and argv[2] in ("venv", "pytest"):
                continue
            if argv[0] in ("python3", ".", "pip", "source", "d=$(mktemp", "cd"):
                continue
            if argv[0] in ("rsca-train", "rsca-evaluate"):
                job, args = argv[0][5:], argv[1:]
            elif argv[0] == "python" and argv[1] in ("train.py", "evaluate.py"):
                job, args = argv[1][:-3], argv[2:]
            elif argv[:2] == ["python", "-m"] and argv[2] in ("rsca_gym.train", "rsca_gym.evaluate"):
                job, args = argv[2].split(".")[1], argv[3:]
            elif argv[0] == "python" and argv[1].endswith(".py"):
                assert (ROOT / argv[1]).exists(), f"README runs {argv[1]}, which does not exist"
                checked += 1
                continue
            elif argv[:2] == ["python", "-m"] and argv[2] == "rsca_gym":
                checked += 1
                continue
            else:
                pytest.fail(f"README command not understood by this test: {' '.join(argv)}")
            parsers[job]().parse_args(args)  # exits with code 2 on a bad flag
            checked += 1
    assert checked >= 5


class _PasteChecker:
    """The interactive interpreter's reading of a pasted block, without running it: a statement
    after an indented block with no blank line between them is a SyntaxError there (not in a file)."""

    def __init__(self) -> None:
        import code

        outer = self
        self.errors: list[str] = []

        class Console(code.InteractiveConsole):
            def runcode(self, code_obj):  # compile only
                return None

            def showsyntaxerror(self, filename=None, **kwargs):
                outer.errors.append("syntax error")

        self.console = Console()

    def paste(self, block: str) -> list[str]:
        more = False
        for line in block.splitlines():
            more = self.console.push(line)
        if more:
            self.console.push("")
        return self.errors


@pytest.mark.parametrize("code", PYTHON, ids=[f"python-{i}" for i in range(len(PYTHON))])
def test_python_snippet_pastes_into_the_interactive_interpreter(code):
    assert _PasteChecker().paste(code) == [], f"this block fails when pasted into python's prompt:\n{code}"
