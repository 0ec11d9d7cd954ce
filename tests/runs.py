"""Runs in process, as ``train.py`` makes them: the config composed from ``conf/``, refusals read off stderr."""

from __future__ import annotations

import contextlib
import importlib
import io
import runpy
import subprocess
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from omegaconf import DictConfig

ROOT = Path(__file__).resolve().parent.parent
TINY = ["generations=0", "exploitation.max_generations=2", "progress=false", "export=false"]
"""Put before a test's overrides: should a value it expects refused pass, the run is tiny."""


def composed(*overrides: str) -> DictConfig:
    """``conf/config.yaml`` with ``overrides``, composed as ``train.py`` composes the command line."""
    from hydra import compose, initialize_config_dir

    from eant_torch.run.config import register_resolvers, register_schemas

    register_schemas()
    register_resolvers()
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        return compose("config", overrides=list(overrides))


def refusal(run_dir: Path, overrides: list[str], capsys) -> str:
    """What ``train.py`` prints for ``overrides`` that it refuses (Hydra's composition, then the run's own
    checks); the test fails if the run is not refused with exit code 2."""
    from eant_torch.run.config import ConfigError, precheck
    from eant_torch.run.training import main

    try:
        precheck(str(ROOT / "conf"), list(overrides))
    except ConfigError as error:
        return f"error: {error}\n"
    capsys.readouterr()
    assert main(composed(*overrides), run_dir) == 2
    return capsys.readouterr().err


def _captured(args: Sequence[str], call: Callable[[], int | None]) -> subprocess.CompletedProcess:
    """``call()`` with stdout and stderr captured, its return value or ``sys.exit`` code as the exit code."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = call() or 0
        except SystemExit as exit_:  # argparse's usage errors, train.py's exits
            code = exit_.code or 0
    return subprocess.CompletedProcess(list(args), code, out.getvalue(), err.getvalue())


def run_cli(tool: str, *args: str) -> subprocess.CompletedProcess:
    """``python -m eant_torch.cli.<tool> ARGS`` in this process (its ``main(argv)``): exit code, stdout, stderr."""
    main = importlib.import_module(f"eant_torch.cli.{tool}").main
    return _captured(args, lambda: main(list(args)))


def train_py(*args: str) -> subprocess.CompletedProcess:
    """``python train.py ARGS`` in this process: the script itself (its checks, Hydra's run with its
    callbacks, the run), without the seconds a new interpreter spends importing torch; exit code, stdout,
    stderr. Tests that kill or interrupt a run, or start several at once, need a real process."""
    def script() -> None:
        runpy.run_path(str(ROOT / "train.py"), run_name="__main__")

    argv, sys.argv = sys.argv, [str(ROOT / "train.py"), *args]
    try:
        return _captured(args, script)
    finally:
        sys.argv = argv
