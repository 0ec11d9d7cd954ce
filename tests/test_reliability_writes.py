"""A failed write (a full disk) at any point: one line, no partial file, and the run resumes exactly.

The failure is injected where the bytes go to the file system: ``os.write``
fails with ``ENOSPC`` for the k-th write into the run directory (after
writing half of its bytes, as a disk that fills up does). After each k the
run stops with one line naming the file and the free space, leaves no
``*.tmp`` and no lock, and running it again gives the history, members and
best network of a run that was never interrupted.
"""

from __future__ import annotations

import errno
import json
import os
import sys
from pathlib import Path

import pytest

from test_training import FAST, composed

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc/self/fd to see the file")

# generation 0 and 1 of a 3 DOF run: 11 writes (lock, config.yaml, run.json, then each generation's
# checkpoint, history, members and best.json); TensorBoard writes through its own thread, not counted
OVERRIDES = (*FAST, "generations=1", "max_fevals=600")
_FULL: dict = {}


class DiskFull:
    """``os.write`` that fails the ``fail_at``-th write into ``run_dir`` (1-based) with ENOSPC; counts them."""

    def __init__(self, run_dir: Path, fail_at: int | None):
        self.run_dir, self.fail_at = str(run_dir), fail_at
        self.calls: list[str] = []
        self.real = os.write

    def __call__(self, fd: int, data) -> int:
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            target = ""
        if not target.startswith(self.run_dir + os.sep):
            return self.real(fd, data)
        self.calls.append(os.path.basename(target))
        if len(self.calls) == self.fail_at:
            self.real(fd, bytes(data)[: len(data) // 2])  # the disk fills up in the middle of the file
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return self.real(fd, data)


@pytest.fixture(autouse=True)
def _no_pictures(monkeypatch) -> None:
    """No topology pictures (0.5 s of matplotlib each), as where matplotlib is missing; one test below draws."""
    from eant_torch.run import reporters

    monkeypatch.setattr(reporters, "_topology_figure", lambda member, title: None)


def _run(run_dir: Path, capsys, monkeypatch, *, fail_at: int | None = None, overrides=OVERRIDES):
    from eant_torch.run.training import main

    disk = DiskFull(run_dir, fail_at)
    with monkeypatch.context() as patch:
        patch.setattr(os, "write", disk)
        code = main(composed(*overrides), run_dir)
    return code, capsys.readouterr().err, disk.calls


def _timeless(tree):
    """``tree`` without the clock's readings (``wall_seconds``, ``cma_seconds``, ``fevals_per_second``, ...)."""
    if isinstance(tree, dict):
        return {k: _timeless(v) for k, v in tree.items() if not k.endswith(("seconds", "per_second"))}
    if isinstance(tree, list):
        return [_timeless(v) for v in tree]
    return tree


def _results(run_dir: Path) -> dict:
    lines = lambda name: [json.loads(line) for line in (run_dir / name).read_text().splitlines()]  # noqa: E731
    return _timeless({"history": lines("history.jsonl"), "members": lines("members.jsonl"),
                      "best": json.loads((run_dir / "best.json").read_text()),
                      "checkpoint": json.loads((run_dir / "checkpoint.json").read_text()),
                      "run": json.loads((run_dir / "run.json").read_text()),
                      "config": (run_dir / "config.yaml").read_text()})


@pytest.fixture
def uninterrupted(tmp_path_factory, capsys, monkeypatch) -> tuple[dict, list[str]]:
    """The results of the run without failures and the files of its writes, in order (made once)."""
    if not _FULL:
        run_dir = tmp_path_factory.mktemp("uninterrupted")
        code, err, calls = _run(run_dir, capsys, monkeypatch)
        assert code == 0, err
        _FULL.update(results=_results(run_dir), calls=calls)
    return _FULL["results"], _FULL["calls"]


def _check_failure_then_resume(run_dir: Path, k: int, expected: dict, calls: list[str], capsys, monkeypatch) -> None:
    code, err, _ = _run(run_dir, capsys, monkeypatch, fail_at=k)
    name = calls[k - 1].removesuffix(".tmp")
    lines = err.strip().splitlines()
    assert code == 1 and len(lines) == 1, err
    assert lines[0].startswith(f"error: cannot write {run_dir / name}: No space left on device ("), lines[0]
    assert " free) " in lines[0] and str(run_dir) in lines[0].rsplit(" free) ", 1)[1], lines[0]
    left = sorted(p.name for p in run_dir.rglob("*") if p.name.endswith(".tmp") or p.name == ".lock")
    assert left == [], left
    code, err, _ = _run(run_dir, capsys, monkeypatch)
    assert code == 0, err
    assert _results(run_dir) == expected


def test_the_writes_of_a_run(uninterrupted) -> None:
    _, calls = uninterrupted
    generation = ["checkpoint.json.tmp", "history.jsonl.tmp", "members.jsonl.tmp", "best.json.tmp"]
    # the lock first, then the checkpoint of each generation before the files made from it
    assert calls == [".lock", "config.yaml.tmp", "run.json.tmp", *generation, *generation], calls


@pytest.mark.parametrize("k", [1, 2, 4, 5, 9])  # the lock, config.yaml, each file of generation 0, generation 1's history
def test_a_full_disk_stops_with_one_line_and_resumes_exactly(tmp_path: Path, uninterrupted, capsys, monkeypatch,
                                                             k: int) -> None:
    expected, calls = uninterrupted
    _check_failure_then_resume(tmp_path / "run", k, expected, calls, capsys, monkeypatch)


@pytest.mark.slow
def test_a_full_disk_at_every_write_resumes_exactly(tmp_path: Path, uninterrupted, capsys, monkeypatch) -> None:
    expected, calls = uninterrupted
    for k in range(1, len(calls) + 1):
        _check_failure_then_resume(tmp_path / f"run{k}", k, expected, calls, capsys, monkeypatch)


def test_a_resume_rewrites_the_files_behind_the_checkpoint(tmp_path: Path, uninterrupted, capsys,
                                                           monkeypatch) -> None:
    """Killed after a checkpoint, before the files made from it: they are rewritten, not left behind."""
    expected, calls = uninterrupted
    run_dir = tmp_path / "run"
    code, err, _ = _run(run_dir, capsys, monkeypatch, fail_at=calls.index("history.jsonl.tmp", 5) + 1)
    assert code == 1, err
    assert len((run_dir / "history.jsonl").read_text().splitlines()) == 1  # generation 0: behind checkpoint 1
    assert json.loads((run_dir / "checkpoint.json").read_text())["state"]["generation"] == 1
    (run_dir / "best.json").unlink()
    code, err, _ = _run(run_dir, capsys, monkeypatch)
    assert code == 0, err
    assert _results(run_dir) == expected


def test_a_failed_picture_leaves_no_partial_file(tmp_path: Path, capsys, monkeypatch) -> None:
    """best_topology.png (drawn here) is written whole or not at all, like the rest."""
    from eant_torch.run import reporters
    from eant_torch.genome.drawing import draw_network

    monkeypatch.setattr(reporters, "_topology_figure", lambda member, title: draw_network(member.genome))
    overrides = (*OVERRIDES[:-2], "generations=0", "max_fevals=300")
    run_dir = tmp_path / "run"
    code, err, calls = _run(run_dir, capsys, monkeypatch, overrides=overrides)
    assert code == 0, err
    assert "best_topology.png.tmp" in calls and (run_dir / "best_topology.png").stat().st_size > 0
    failed = tmp_path / "failed"
    code, err, _ = _run(failed, capsys, monkeypatch, fail_at=calls.index("best_topology.png.tmp") + 1,
                        overrides=overrides)
    assert code == 1 and err.strip().startswith(f"error: cannot write {failed / 'best_topology.png'}: "), err
    assert sorted(p.name for p in failed.iterdir() if p.name.endswith(".tmp") or p.name == ".lock") == []
    assert not (failed / "best.json").exists()  # best.json comes last: it never names a picture not written

