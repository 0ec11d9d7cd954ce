"""One run per directory: the lock file of :func:`~eant_torch.run.directory.claim_run_dir`.

The in-process tests write lock files naming real processes (this test's
parent, a process that has exited, a zombie); the last test starts two real
``train.py`` runs on one directory at the same time.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import re
import socket
import subprocess
import sys
import time
from datetime import datetime
from pathlib import Path

import pytest

from eant_torch.run.directory import (LOCK, RunDirError, RunDirInUse, check_run_dir, claim_run_dir,
                                      clear_artefacts, lock_holder)

ROOT = Path(__file__).resolve().parent.parent
IN_USE = re.compile(r"^error: (?P<dir>\S+) is in use by run pid (?P<pid>\d+) on host (?P<host>\S+) since "
                    r"\d{4}-\d\d-\d\d \d\d:\d\d:\d\d UTC; wait for it or remove (?P<lock>\S+) if that process is gone$")


def write_lock(run_dir: Path, *, pid: int, host: str | None = None, started: str = "2026-01-01T00:00:00+00:00") -> None:
    run_dir.mkdir(parents=True, exist_ok=True)
    record = {"pid": pid, "host": host or socket.gethostname(), "started": started, "token": "theirs"}
    (run_dir / LOCK).write_text(json.dumps(record))


def exited_pid() -> int:
    process = subprocess.Popen([sys.executable, "-c", ""])
    process.wait()
    return process.pid


def test_the_lock_names_this_process_and_goes_at_the_end(tmp_path: Path) -> None:
    with claim_run_dir(tmp_path) as run_dir:
        holder = json.loads((tmp_path / LOCK).read_text())
        assert run_dir == tmp_path and holder == lock_holder(tmp_path)
        assert holder["pid"] == os.getpid() and holder["host"] == socket.gethostname()
        assert abs(time.time() - datetime.fromisoformat(holder["started"]).timestamp()) < 60
    assert not (tmp_path / LOCK).exists()


@pytest.mark.parametrize("error", [RuntimeError, KeyboardInterrupt])
def test_the_lock_goes_on_an_exception_and_on_ctrl_c(tmp_path: Path, error: type[BaseException]) -> None:
    with pytest.raises(error):
        with claim_run_dir(tmp_path):
            assert (tmp_path / LOCK).exists()
            raise error()
    assert not (tmp_path / LOCK).exists()


def test_a_live_holder_is_refused_with_one_line_naming_it(tmp_path: Path) -> None:
    write_lock(tmp_path, pid=os.getppid(), started="2999-01-01T00:00:00+00:00")  # a process that runs
    before = (tmp_path / LOCK).read_text()
    with pytest.raises(RunDirInUse) as refused:
        with claim_run_dir(tmp_path):
            pytest.fail("claimed a held directory")
    match = IN_USE.match(f"error: {refused.value}")
    assert match, refused.value
    assert match["pid"] == str(os.getppid()) and match["lock"] == str(tmp_path / LOCK)
    assert isinstance(refused.value, RunDirError)  # a ConfigError: exit code 2 through training.main
    assert (tmp_path / LOCK).read_text() == before


def test_a_lock_of_another_host_is_never_taken_over(tmp_path: Path) -> None:
    write_lock(tmp_path, pid=exited_pid(), host="another-host.example")
    with pytest.raises(RunDirInUse, match="on host another-host.example"):
        with claim_run_dir(tmp_path):
            pass


@pytest.mark.parametrize("how", ["exited", "zombie", "pid_reused"])
def test_a_stale_lock_is_taken_over(tmp_path: Path, how: str) -> None:
    zombie = None
    if how == "exited":
        write_lock(tmp_path, pid=exited_pid())
    elif how == "zombie":  # killed, its parent (this test) has not reaped it yet
        zombie = subprocess.Popen([sys.executable, "-c", ""])
        deadline = time.time() + 30
        while time.time() < deadline and Path(f"/proc/{zombie.pid}/stat").exists() and \
                Path(f"/proc/{zombie.pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z":
            time.sleep(0.01)
        write_lock(tmp_path, pid=zombie.pid)
    else:  # the PID now belongs to a process that started after the lock was taken
        write_lock(tmp_path, pid=os.getppid(), started="2000-01-01T00:00:00+00:00")
    try:
        with claim_run_dir(tmp_path):
            assert lock_holder(tmp_path)["pid"] == os.getpid()
    finally:
        if zombie is not None:
            zombie.wait()
    assert not (tmp_path / LOCK).exists()


def _claim_and_hold(run_dir: str, start, results) -> None:
    start.wait()
    try:
        with claim_run_dir(run_dir):
            results.put(("claimed", os.getpid()))
            time.sleep(1.0)  # long enough for the others to find the lock held
    except RunDirInUse as error:
        results.put(("refused", str(error)))


@pytest.mark.skipif(sys.platform != "linux", reason="fork")
def test_of_several_processes_finding_one_stale_lock_exactly_one_takes_it(tmp_path: Path) -> None:
    write_lock(tmp_path, pid=exited_pid())
    context = multiprocessing.get_context("fork")
    start, results = context.Barrier(4), context.Queue()
    processes = [context.Process(target=_claim_and_hold, args=(str(tmp_path), start, results)) for _ in range(4)]
    for process in processes:
        process.start()
    outcomes = [results.get(timeout=60) for _ in processes]
    for process in processes:
        process.join(timeout=60)
    claimed = [detail for outcome, detail in outcomes if outcome == "claimed"]
    assert len(claimed) == 1, outcomes
    assert all(f"in use by run pid {claimed[0]} " in detail for outcome, detail in outcomes if outcome == "refused")
    assert not (tmp_path / LOCK).exists()


def test_an_unreadable_lock_is_refused_not_taken(tmp_path: Path) -> None:
    (tmp_path / LOCK).write_text("{not json")
    with pytest.raises(RunDirInUse, match=r"its lock .*\.lock is unreadable .*remove it if no run uses"):
        with claim_run_dir(tmp_path):
            pass
    assert (tmp_path / LOCK).read_text() == "{not json"


def test_claims_nest_in_one_process(tmp_path: Path) -> None:
    with claim_run_dir(tmp_path):
        with claim_run_dir(tmp_path):
            assert (tmp_path / LOCK).exists()
        assert (tmp_path / LOCK).exists()  # the outer claim still holds it
    assert not (tmp_path / LOCK).exists()


def test_a_refused_claim_leaves_no_directory_it_made(tmp_path: Path) -> None:
    (tmp_path / "blocker").write_text("")
    with pytest.raises(RunDirError, match="blocker is a file"):
        with claim_run_dir(tmp_path / "blocker" / "run"):
            pass
    run_dir = tmp_path / "new"
    with claim_run_dir(run_dir):
        assert run_dir.is_dir()
    assert not run_dir.exists()


def test_the_lock_is_no_result_and_no_artefact(tmp_path: Path) -> None:
    with claim_run_dir(tmp_path):
        assert check_run_dir(tmp_path) is False  # not "another run's results"
        clear_artefacts(tmp_path)  # overwrite=true leaves the claim alone
        assert (tmp_path / LOCK).exists()


@pytest.mark.slow
def test_two_concurrent_train_runs_in_one_directory(tmp_path: Path) -> None:
    """Started together: one is refused with one line naming the other, whose files are whole and its own."""
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    overrides = ["+experiment=cmaes_few", "task=servo3dof", "max_fevals=3000", "generations=3", "population=2",
                 "exploitation.max_generations=10", "progress=false", "export=false", f"hydra.run.dir={run_dir}"]
    processes = {seed: subprocess.Popen([sys.executable, str(ROOT / "train.py"), *overrides, f"seed={seed}"],
                                        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
                 for seed in (1, 2)}
    results = {seed: (p.wait(timeout=300), *p.communicate()) for seed, p in processes.items()}
    refused = [seed for seed, (code, _, _) in results.items() if code != 0]
    assert len(refused) == 1, {seed: (code, err[-2000:]) for seed, (code, _, err) in results.items()}
    loser, = refused
    winner = 3 - loser
    code, _, err = results[loser]
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1, err
    match = IN_USE.match(lines[0])
    assert match and match["pid"] == str(processes[winner].pid) and match["dir"] == str(run_dir), lines[0]
    assert json.loads((run_dir / "run.json").read_text())["seed"] == winner
    assert f"seed: {winner}\n" in (run_dir / "config.yaml").read_text()
    checkpoint = json.loads((run_dir / "checkpoint.json").read_text())
    assert checkpoint["fingerprint"]["seed"] == winner
    rows = [json.loads(line) for line in (run_dir / "history.jsonl").read_text().splitlines()]
    assert rows == checkpoint["state"]["history"] and rows[-1]["generation"] == checkpoint["state"]["generation"]
    assert not (run_dir / LOCK).exists() and not list(run_dir.glob("*.tmp"))
