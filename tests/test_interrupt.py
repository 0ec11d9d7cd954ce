"""Ctrl-C: ``train.py`` stops with one line naming the saved generation and the command that continues it.

Each test starts real ``train.py`` processes (10-30 s on 2 cores), so they are ``slow``; the library's
interrupt path is tested quickly in tests/test_api.py.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
LINE = re.compile(r"interrupted: generation (\d+) is saved in (\S+); continue with: (.+)")
OVERRIDES = ["generations=40", "population=2", "exploitation.max_generations=10", "export=false"]


def saved_generation(run_dir: Path) -> int | None:
    try:
        return json.loads((run_dir / "checkpoint.json").read_text())["state"]["generation"]
    except (OSError, json.JSONDecodeError, KeyError):
        return None


def as_a_terminal_starts_it() -> None:
    """Ctrl-C delivered and handled by default, as in a terminal's foreground job (a child inherits an
    ignored or blocked SIGINT from its parent, and a test process may have either)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, [signal.SIGINT])


def started(run_dir: Path, ready, poll: float) -> subprocess.Popen:
    """``train.py`` running in ``run_dir``, once ``ready()`` holds (or it ended, or two minutes passed)."""
    command = [sys.executable, "train.py", f"hydra.run.dir={run_dir}", *OVERRIDES]
    process = subprocess.Popen(command, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               preexec_fn=as_a_terminal_starts_it)
    deadline = time.time() + 120
    while time.time() < deadline and process.poll() is None and not ready():
        time.sleep(poll)
    return process


@pytest.mark.slow
def test_ctrl_c_after_a_checkpoint_saves_it_and_the_printed_command_resumes(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    process = started(run_dir, lambda: saved_generation(run_dir) is not None, poll=0.05)
    assert process.poll() is None, "the run ended before its first checkpoint"
    process.send_signal(signal.SIGINT)
    time.sleep(0.02)
    process.send_signal(signal.SIGINT)  # a second Ctrl-C while it stops
    _, stderr = process.communicate(timeout=120)
    assert process.returncode == 130, stderr
    assert "Traceback" not in stderr, stderr
    last = stderr.strip().splitlines()[-1]
    match = LINE.fullmatch(last)
    assert match, last
    generation = int(match.group(1))
    assert Path(match.group(2)) == run_dir and saved_generation(run_dir) == generation  # the checkpoint is whole
    resume = shlex.split(match.group(3))
    assert resume[:2] == ["python", "train.py"] and resume[-1] == f"resume={run_dir}"
    assert all(o in resume for o in OVERRIDES)

    more = [sys.executable, *resume[1:], f"generations={generation + 1}"]  # one generation more, then stop
    result = subprocess.run(more, cwd=ROOT, capture_output=True, text=True, timeout=180,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    assert result.returncode == 0, result.stderr
    assert f"resuming after generation {generation}" in result.stderr
    rows = [json.loads(line) for line in (run_dir / "history.jsonl").read_text().splitlines()]
    assert [row["generation"] for row in rows] == list(range(generation + 2))


@pytest.mark.slow
def test_ctrl_c_before_any_checkpoint_says_nothing_is_saved(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    # the run has started writing: past its checks, in generation 0
    process = started(run_dir, (run_dir / "run.json").exists, poll=0.02)
    process.send_signal(signal.SIGINT)
    _, stderr = process.communicate(timeout=120)
    assert process.returncode == 130, stderr
    assert "Traceback" not in stderr, stderr
    assert stderr.strip().splitlines()[-1].startswith("interrupted: no generation saved yet")
