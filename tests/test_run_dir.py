"""Run directories and resume through the real entry point: no results overwritten, bad paths one line.

Every refusal must happen before the run writes anything: the directories'
contents are compared byte for byte before and after.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest
from runs import train_py

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "docs" / "results" / "paper_3dof" / "cmaes_few_seed0"  # a finished run without checkpoint
FAST = ["+experiment=cmaes_few", "generations=0", "population=2", "exploitation.max_generations=5",
        "progress=false", "export=false", "task.compiled=false"]


def in_process(run_dir: Path, *overrides: str, capsys) -> subprocess.CompletedProcess:
    """The run ``train.py`` would make in ``run_dir`` (its ``hydra.run.dir`` or ``resume=``), in this process."""
    from runs import composed

    from eant_torch.run.training import main

    capsys.readouterr()
    code = main(composed(*overrides), run_dir)
    captured = capsys.readouterr()
    return subprocess.CompletedProcess(args=list(overrides), returncode=code, stdout=captured.out,
                                       stderr=captured.err)


def snapshot(path: Path) -> dict[str, bytes]:
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()}


def assert_one_line_error(result: subprocess.CompletedProcess, *words: str) -> None:
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    for word in words:
        assert word in lines[0], lines[0]


@pytest.fixture
def finished_run(tmp_path: Path) -> Path:
    """A copy of a finished run's results (history, members, best.json) that has no checkpoint."""
    copy = tmp_path / "finished"
    shutil.copytree(RESULTS, copy)
    assert not (copy / "checkpoint.json").exists() and (copy / "history.jsonl").exists()
    return copy


@pytest.mark.parametrize("how", ["resume", "run_dir"])
def test_results_without_checkpoint_are_never_overwritten(finished_run: Path, how: str, capsys) -> None:
    before = snapshot(finished_run)
    where = [f"resume={finished_run}"] if how == "resume" else []
    result = in_process(finished_run, *where, *FAST, capsys=capsys)
    words = ("no checkpoint.json",) if how == "resume" else ("holds another run's results", "overwrite=true")
    assert_one_line_error(result, str(finished_run), *words)
    assert snapshot(finished_run) == before


def test_overwrite_true_replaces_the_old_results(finished_run: Path, capsys) -> None:
    (finished_run / "notes.txt").write_text("mine")
    result = in_process(finished_run, "overwrite=true", *FAST, capsys=capsys)
    assert result.returncode == 0, result.stderr
    assert len((finished_run / "history.jsonl").read_text().splitlines()) == 1  # this run's generation 0 only
    members = [json.loads(line) for line in (finished_run / "members.jsonl").read_text().splitlines()]
    assert {m["born"] for m in members} == {0} and len(members) < 10  # the old file had 138, born 0 to 8
    best = json.loads((finished_run / "best.json").read_text())
    assert best["generation"] == 0 and best["record"]["hidden"] == 0  # the old best had grown hidden neurons
    assert (finished_run / "notes.txt").read_text() == "mine"  # files that are not a run's are left alone


def test_resume_of_a_missing_directory_is_refused(tmp_path: Path) -> None:
    missing = tmp_path / "missing"
    assert_one_line_error(train_py(f"resume={missing}", *FAST), f"resume={missing}", "no such directory")
    assert not missing.exists()


def test_resume_of_a_file_is_refused(tmp_path: Path, capsys) -> None:
    path = tmp_path / "best.json"
    path.write_text("{}")
    assert_one_line_error(in_process(path, f"resume={path}", *FAST, capsys=capsys), "a file, not a run directory")
    assert path.read_text() == "{}"


def test_resume_into_another_directory_is_refused(finished_run: Path, tmp_path: Path) -> None:
    (finished_run / "checkpoint.json").write_text("{}")
    other = tmp_path / "other"
    result = train_py(f"resume={finished_run}", f"hydra.run.dir={other}", *FAST)
    assert_one_line_error(result, "resumes in its own directory")
    assert not other.exists()


def test_run_directory_under_a_file_is_refused(tmp_path: Path) -> None:
    blocker = tmp_path / "blocker"
    blocker.write_text("")
    result = train_py(f"hydra.run.dir={blocker / 'run'}", *FAST)
    assert_one_line_error(result, f"{blocker} is a file")
    assert_one_line_error(train_py(f"hydra.run.dir={blocker}", *FAST), f"run directory {blocker} is a file")


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write anywhere: no directory is unwritable")
def test_unwritable_run_directory_is_refused(tmp_path: Path) -> None:
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    result = train_py(f"hydra.run.dir={locked / 'run'}", *FAST)
    assert_one_line_error(result, "not writable")


@pytest.mark.parametrize(("overrides", "message"), [
    (["output_activation=relu"], "output_activation must be one of linear, tanh, sigmoid, got 'relu'"),
    (["executor=process", "executor.workers=0"], "workers must be an integer >= 1 or None"),
])
def test_bad_values_stop_before_any_file_is_written(tmp_path: Path, overrides: list[str], message: str,
                                                    capsys) -> None:
    from runs import refusal

    run_dir = tmp_path / "run"
    err = refusal(run_dir, [*FAST, *overrides], capsys)
    assert message in err and err.strip().count("\n") == 0, err
    assert not run_dir.exists() or not any(run_dir.iterdir()), sorted(run_dir.iterdir())


def test_unwritable_parent_is_refused_without_root_privileges(tmp_path: Path, monkeypatch) -> None:
    """The same check as above where the tests run as root (for whom every directory is writable)."""
    from eant_torch.run import directory as run_dir
    from eant_torch.run.directory import RunDirError, check_run_dir

    locked = tmp_path / "locked"
    locked.mkdir()
    real_access = os.access
    monkeypatch.setattr(run_dir.os, "access", lambda path, mode: Path(path) != locked and real_access(path, mode))
    with pytest.raises(RunDirError, match=f"run directory {locked / 'run'} cannot be created: {locked} is not writable"):
        check_run_dir(locked / "run")
    with pytest.raises(RunDirError, match=f"run directory {locked} is not writable"):
        check_run_dir(locked)


def test_resume_with_overwrite_is_refused(finished_run: Path, capsys) -> None:
    (finished_run / "checkpoint.json").write_text("{}")
    before = snapshot(finished_run)
    result = in_process(finished_run, f"resume={finished_run}", "overwrite=true", *FAST, capsys=capsys)
    assert_one_line_error(result, "contradict each other")
    assert snapshot(finished_run) == before


def test_overwrite_true_replaces_a_corrupt_checkpoint(tmp_path: Path, capsys) -> None:
    run = tmp_path / "run"
    run.mkdir()
    (run / "checkpoint.json").write_text('{"format": "eant-checkpoint/1", "state": {')
    assert_one_line_error(in_process(run, *FAST, capsys=capsys), "corrupt checkpoint", "overwrite=true")
    result = in_process(run, "overwrite=true", *FAST, capsys=capsys)
    assert result.returncode == 0, result.stderr
    assert json.loads((run / "checkpoint.json").read_text())["state"]["generation"] == 0


def test_a_run_killed_before_its_first_generation_can_start_again(tmp_path: Path, capsys) -> None:
    run = tmp_path / "run"
    run.mkdir()
    for name in ("history.jsonl", "members.jsonl"):  # what a run writes at its start, before any result
        (run / name).write_text("")
    (run / "config.yaml").write_text("seed: 0\n")
    result = in_process(run, *FAST, capsys=capsys)
    assert result.returncode == 0, result.stderr
    assert [json.loads(line)["generation"] for line in (run / "history.jsonl").read_text().splitlines()] == [0]
