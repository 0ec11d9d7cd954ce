"""Build a task by its config name (``conf/task/<name>.yaml``), outside of Hydra runs."""

from __future__ import annotations

import inspect
from pathlib import Path
from typing import Any

from hydra import compose, initialize_config_dir
from hydra.utils import get_class
from omegaconf import OmegaConf

from eant_torch.schemas import register_schemas

CONF = Path(__file__).resolve().parents[2] / "conf" / "task"


def task_names() -> list[str]:
    """The task configs available in ``conf/task/``."""
    return sorted(p.stem for p in CONF.glob("*.yaml"))


def _config(name: str) -> tuple[type, dict[str, Any]]:
    """The task's class and arguments, composed as a run composes them (defaults lists included)."""
    if not (CONF / f"{name}.yaml").exists():
        raise ValueError(f"unknown task {name!r}; choose one of {task_names()}")
    register_schemas(("task",))  # the task configs extend their class's schema
    with initialize_config_dir(config_dir=str(CONF.parent), version_base="1.3"):
        node = OmegaConf.to_container(compose(overrides=[f"+task={name}"]).task, resolve=True)
    return get_class(node.pop("_target_")), node


def task_options(name: str) -> set[str]:
    """The keyword arguments the task ``name`` accepts."""
    return set(inspect.signature(_config(name)[0]).parameters)


def make_task(name: str, *, eager: bool = False, **overrides: Any) -> Any:
    """Instantiate ``conf/task/<name>.yaml`` with ``overrides`` (e.g. ``split="test"``).

    ``eager``: no compiled fitness kernel, for tasks that have one (a few
    evaluations do not repay compiling it).
    """
    cls, node = _config(name)
    accepted = inspect.signature(cls).parameters
    for key in overrides:
        if key not in accepted:
            raise ValueError(f"task {name!r} has no option {key!r}")
    if eager and "compiled" in accepted:
        node["compiled"] = False
    node.update(overrides)
    return cls(**node)
