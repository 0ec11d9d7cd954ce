"""The README's examples, run as written."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text()


def python_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", README, flags=re.S)


def test_the_readme_is_short_and_starts_with_the_two_commands() -> None:
    lines = README.splitlines()
    assert len(lines) <= 200
    head = "\n".join(lines[:40])
    assert "make run" in head and "make test" in head


@pytest.mark.slow
def test_the_python_example_prints_what_the_readme_says() -> None:
    (block,) = python_blocks()
    result = subprocess.run([sys.executable, "-c", block], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    fitness, fevals = result.stdout.splitlines()[0].split()
    claimed = re.search(r"# (-?\d\.\d+) (\d+): -RMSE", block)
    assert claimed is not None, "the example's first print states its output"
    assert abs(float(fitness) - float(claimed.group(1))) < 5e-4 and int(fevals) == int(claimed.group(2))


def test_the_commands_name_existing_files_and_modules() -> None:
    for module in re.findall(r"python -m (eant_torch\.[\w.]+)", README):
        assert (ROOT / (module.replace(".", "/") + ".py")).exists(), module
    for link in re.findall(r"\]\(((?:docs|examples)/[^)#]+)", README):
        assert (ROOT / link).exists(), link
