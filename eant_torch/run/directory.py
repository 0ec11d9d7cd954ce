"""The run directory: whether a run may write there, checked before anything is written.

A run writes its artefacts (:data:`ARTEFACTS`) into one directory. A
directory that holds a checkpoint is resumed (the configuration must match,
see :mod:`eant_torch.run.checkpoint`); a directory that holds another run's
results (:data:`RESULTS`, not empty) but no checkpoint is refused, because
starting afresh would overwrite them, unless the run says ``overwrite=true``,
which clears every artefact first. ``resume=<dir>`` must name an existing run directory with a
checkpoint, and the run then continues in that same directory.

A directory belongs to one run at a time: :func:`claim_run_dir` holds it
through a lock file (``.lock``, see there) from before the run reads its
checkpoint until the run ends; a second run or resume there stops with one
line naming the holder.

:class:`RunDirCheck` is a Hydra callback that applies the same checks before
Hydra creates the directory, so a bad path is one line, not a traceback.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import socket
import sys
import threading
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

try:
    import fcntl
except ImportError:  # not POSIX: stale locks are taken over without the directory's flock
    fcntl = None

from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf

from eant_torch.checks import is_int
from eant_torch.run.checkpoint import (CHECKPOINT, CheckpointError, RunWriteError, write_all, atomic_write_text,
                                      sync_directory)
from eant_torch.run.config import ConfigError

# The results of a run: written once its first generation is complete, never written over by another run.
RESULTS = ("history.jsonl", "members.jsonl", "best.json", "best_network.pt2", "best_topology.png")
# Everything a run writes into its directory (cleared by overwrite=true, nothing else is touched).
ARTEFACTS = (CHECKPOINT, *RESULTS, "config.yaml", "run.json", "neat.ini", "tensorboard")


class RunDirError(ConfigError):
    """A run directory (or ``resume=`` path) the run may not use; the message names the path."""


def check_run_dir(run_dir: str | os.PathLike, *, resume: str | os.PathLike | None = None,
                  overwrite: bool = False) -> bool:
    """Check that a run may write into ``run_dir``; True if it resumes a checkpoint there.

    Writes nothing. Raises :class:`RunDirError` for a ``resume=`` path that is
    missing, a file, another directory than ``run_dir`` or without checkpoint;
    for a ``run_dir`` that cannot be created or written; and for a ``run_dir``
    holding another run's artefacts but no checkpoint (unless ``overwrite``).
    """
    run_dir = Path(run_dir)
    ancestor = check_run_path(run_dir, resume=resume, overwrite=overwrite)
    if ancestor != run_dir or overwrite:
        return False
    if (run_dir / CHECKPOINT).exists():
        return True
    found = [name for name in RESULTS if (run_dir / name).is_file() and (run_dir / name).stat().st_size]
    if found:  # (a run killed in its first generation leaves only empty files: starting afresh loses nothing)
        raise RunDirError(
            f"run directory {run_dir} holds another run's results ({', '.join(found)}) but no {CHECKPOINT} "
            "to resume; choose another directory, or add overwrite=true to replace them")
    return False


def check_run_path(run_dir: str | os.PathLike, *, resume: str | os.PathLike | None = None,
                   overwrite: bool = False) -> Path:
    """The path checks of :func:`check_run_dir` (not its contents); the nearest existing ancestor of ``run_dir``."""
    run_dir = Path(run_dir)
    if resume not in (None, ""):
        _check_resume(Path(resume), run_dir, overwrite=overwrite)
    ancestor = run_dir
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        where = "is a file" if ancestor == run_dir else f"cannot be created: {ancestor} is a file"
        raise RunDirError(f"run directory {run_dir} {where}, not a directory")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        what = "is not writable" if ancestor == run_dir else f"cannot be created: {ancestor} is not writable"
        raise RunDirError(f"run directory {run_dir} {what}")
    return ancestor


def _check_resume(resume: Path, run_dir: Path, *, overwrite: bool) -> None:
    if overwrite:
        raise RunDirError(f"resume={resume} and overwrite=true contradict each other; drop one")
    if not resume.exists():
        raise RunDirError(f"resume={resume}: no such directory")
    if not resume.is_dir():
        raise RunDirError(f"resume={resume}: a file, not a run directory")
    if resume.resolve() != run_dir.resolve():
        raise RunDirError(f"resume={resume} but the run directory is {run_dir}: a run resumes in its own "
                          "directory (drop hydra.run.dir)")
    if not (resume / CHECKPOINT).is_file():
        raise RunDirError(f"resume={resume}: no {CHECKPOINT} there, nothing to resume")


def check_generation_resumable(run_dir: str | os.PathLike, generation: int, generations: int) -> None:
    """Refuse a checkpoint at ``generation`` that a run of ``generations`` generations cannot continue."""
    if generation > generations:
        raise CheckpointError(
            f"{Path(run_dir) / CHECKPOINT}: state.generation is {generation}, beyond generations="
            f"{generations}; pass generations={generation} or more to resume it")


def start_run_dir(run_dir: Path, cfg: DictConfig, *, task_name: str | None, overwrite: bool) -> str:
    """After every check: clear the directory if asked, write ``config.yaml`` and ``run.json``; the config's YAML."""
    if overwrite:
        clear_artefacts(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    remove_temporary_files(run_dir)
    config_text = OmegaConf.to_yaml(cfg, resolve=True)
    atomic_write_text(run_dir / "config.yaml", config_text)
    run_info = {"experiment": cfg.experiment, "task": task_name, "seed": cfg.seed}
    atomic_write_text(run_dir / "run.json", json.dumps(run_info) + "\n")
    return config_text


def remove_temporary_files(run_dir: str | os.PathLike) -> None:
    """Remove the ``<artefact>.tmp`` files a run killed in the middle of a write left (the artefacts are whole)."""
    for name in ARTEFACTS:
        tmp = Path(run_dir) / f"{name}.tmp"
        if tmp.is_file() and not tmp.is_symlink():
            tmp.unlink()


def clear_artefacts(run_dir: str | os.PathLike) -> None:
    """Remove a previous run's artefacts from ``run_dir`` (for ``overwrite=true``); other files stay."""
    for name in ARTEFACTS:
        path = Path(run_dir) / name
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        elif path.exists() or path.is_symlink():
            path.unlink()


# ------------------------------------------------------------------ one run per directory
LOCK = ".lock"  # the claim of the run that holds the directory (not an artefact: never cleared, never a result)
PID_REUSE_SLACK = 3.0  # seconds: a process that started this much after the lock is not its holder

_HELD: dict[Path, list] = {}  # resolved run directory -> [nested claims, lock token], this process's claims
_HELD_GUARD = threading.Lock()


class RunDirInUse(RunDirError):
    """The run directory is held by another run; the message names it (PID, host, since when)."""


@contextmanager
def claim_run_dir(run_dir: str | os.PathLike, *, resume: str | os.PathLike | None = None,
                  overwrite: bool = False) -> Iterator[Path]:
    """Hold ``run_dir`` for one run: ``with claim_run_dir(path): ...`` (yields the path).

    Checks the path (:func:`check_run_path`), creates the directory and the
    lock file ``run_dir/.lock`` atomically (``O_CREAT | O_EXCL``), holding this
    process's PID, host name and start time as JSON, and removes the lock on
    leaving the block, also on an exception or ``KeyboardInterrupt``. A lock of
    another live run raises :class:`RunDirInUse` naming the holder, before
    anything is written. A lock that names this host and a process that no
    longer runs (gone, a zombie, or its PID reused by a later process) is
    stale and taken over; two processes that both find it stale cannot both
    take it. Claims of a directory this process already holds nest (the
    outermost releases it). A directory the claim created is removed again if
    it is left empty.
    """
    run_dir = Path(run_dir)
    check_run_path(run_dir, resume=resume, overwrite=overwrite)
    created = not run_dir.exists()
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise RunWriteError(run_dir, error) from None
    key = run_dir.resolve()
    with _HELD_GUARD:  # held while acquiring, so two threads of this process never race for one lock
        entry = _HELD.get(key)
        if entry is not None:
            entry[0] += 1
        else:
            try:
                entry = _HELD[key] = [1, _acquire(run_dir)]
            except BaseException:
                if created:
                    _remove_if_empty(run_dir)
                raise
    try:
        yield run_dir
    finally:
        with _HELD_GUARD:
            entry[0] -= 1
            last = entry[0] == 0
            if last:
                del _HELD[key]
                _release(run_dir / LOCK, entry[1])
        if last and created:
            _remove_if_empty(run_dir)


def lock_holder(run_dir: str | os.PathLike) -> dict[str, Any] | None:
    """The record of the lock on ``run_dir`` (``pid``, ``host``, ``started``, ``token``), None if it is free."""
    return _read_lock(Path(run_dir) / LOCK)


def _acquire(run_dir: Path) -> str:
    """Create the lock file (taking over a stale one); its token."""
    path = run_dir / LOCK
    token = uuid.uuid4().hex
    record = {"pid": os.getpid(), "host": socket.gethostname(),
              "started": datetime.now(timezone.utc).isoformat(timespec="seconds"), "token": token}
    data = (json.dumps(record) + "\n").encode()
    for _ in range(5):  # another round only after the lock vanished or a stale one was removed
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            holder = _read_lock(path)
            if holder is None:
                continue
            if not _is_stale(holder):
                raise RunDirInUse(_in_use(run_dir, holder)) from None
            try:
                _remove_stale(path, holder)
            except OSError as error:
                raise RunDirInUse(f"{run_dir}: cannot remove the stale lock {path} of pid {holder['pid']} "
                                  f"({error.strerror or error}); remove it by hand") from None
            continue
        except OSError as error:
            raise RunWriteError(path, error) from None
        try:
            write_all(fd, data)
            os.fsync(fd)
        except BaseException as error:
            os.close(fd)
            path.unlink(missing_ok=True)
            if isinstance(error, OSError):
                raise RunWriteError(path, error) from None
            raise
        os.close(fd)
        sync_directory(run_dir)
        return token
    raise RunDirInUse(f"{run_dir} is claimed and released by other runs over and over; try again")


def _read_lock(path: Path, *, wait: float = 1.0) -> dict[str, Any] | None:
    """The lock's record; None if there is no lock. A record being written is waited for up to ``wait`` s."""
    deadline = time.monotonic() + wait
    while True:
        try:
            text = path.read_text()
        except FileNotFoundError:
            return None
        except (OSError, UnicodeDecodeError) as error:
            return {"unreadable": str(error)}
        try:
            record = json.loads(text)
        except ValueError:
            record = None
        if isinstance(record, dict) and is_int(record.get("pid")) and isinstance(record.get("host"), str):
            return record
        if time.monotonic() >= deadline:
            return {"unreadable": f"not a lock record: {text[:60]!r}"}
        time.sleep(0.05)


def _in_use(run_dir: Path, holder: dict[str, Any]) -> str:
    path = run_dir / LOCK
    if "unreadable" in holder:
        return f"{run_dir} is in use: its lock {path} is unreadable ({holder['unreadable']}); remove it if no run uses {run_dir}"
    started = _started(holder)
    since = f" since {started:%Y-%m-%d %H:%M:%S} UTC" if started is not None else ""
    return (f"{run_dir} is in use by run pid {holder['pid']} on host {holder['host']}{since}; wait for it or "
            f"remove {path} if that process is gone")


def _started(holder: dict[str, Any]) -> datetime | None:
    try:
        return datetime.fromisoformat(holder["started"]).astimezone(timezone.utc)
    except (KeyError, TypeError, ValueError, OverflowError):
        return None


def _is_stale(holder: dict[str, Any]) -> bool:
    """A lock of this host whose process no longer runs (a lock of another host is never judged stale)."""
    if "unreadable" in holder or holder["host"] != socket.gethostname():
        return False
    pid = holder["pid"]
    if pid == os.getpid():  # not among this process's claims (those nest): a leftover of an earlier claim
        return True
    return not _process_runs(pid, _started(holder))


def _process_runs(pid: int, started: datetime | None) -> bool:
    """Whether process ``pid`` runs and can be the one that took a lock at ``started``."""
    if pid <= 0:
        return False
    if os.name == "nt":  # os.kill would end the process there: a lock of this host is taken as held
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        pass
    except (OverflowError, OSError):
        return False
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        boot = next(float(line.split()[1]) for line in Path("/proc/stat").read_text().splitlines()
                    if line.startswith("btime "))
    except (OSError, StopIteration, ValueError, IndexError):
        return True  # no /proc (not Linux): the PID runs, so it may be the holder
    fields = stat[stat.rindex(")") + 2:].split()
    if fields[0] in ("Z", "X"):  # a zombie or a dead process, not yet reaped by its parent
        return False
    process_started = boot + int(fields[19]) / os.sysconf("SC_CLK_TCK")
    return started is None or process_started <= started.timestamp() + PID_REUSE_SLACK


def _remove_stale(path: Path, holder: dict[str, Any]) -> None:
    """Remove the stale lock ``holder``, unless another process replaced it meanwhile.

    The removers take turns (``flock`` on the directory, released by the
    kernel even if one dies), and each reads the lock again in its turn: a
    process that found the same stale lock as another that already took over
    sees the new holder and leaves its lock alone.
    """
    fd = os.open(path.parent, os.O_RDONLY)
    try:
        if fcntl is not None:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX)
            except OSError:  # no flock on this file system: the second read still narrows the window
                pass
        if _read_lock(path, wait=0.0) == holder:
            path.unlink(missing_ok=True)
    finally:
        os.close(fd)  # releases the flock


def _release(path: Path, token: str) -> None:
    """Remove this claim's lock file (only if it is still this claim's)."""
    holder = _read_lock(path, wait=0.0)
    if holder is not None and holder.get("token") == token:
        with contextlib.suppress(OSError):
            path.unlink()
            sync_directory(path.parent)


def _remove_if_empty(run_dir: Path) -> None:
    with contextlib.suppress(OSError):
        run_dir.rmdir()


class RunDirCheck(Callback):
    """Hydra callback: :func:`check_run_dir` before Hydra creates the run directory (single runs)."""

    def on_run_start(self, config: DictConfig, **kwargs: Any) -> None:
        try:
            check_run_dir(config.hydra.run.dir, resume=config.get("resume"),
                          overwrite=bool(config.get("overwrite", False)))
        except RunDirError as error:
            print(f"error: {error}", file=sys.stderr)
            sys.exit(2)
