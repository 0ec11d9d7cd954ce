"""Every script in examples/ runs as a user runs it, at a tiny budget (``EANT_EXAMPLE_BUDGET``).

The scripts run in this process (``runpy``, as ``__main__``), so the imports are paid once.
"""

from __future__ import annotations

import runpy
import sys
from pathlib import Path

import pytest
import torch

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
# budget (fitness evaluations) and words the script's output must hold
CASES = {
    "sine.py": (500, "RMSE"),
    "xor.py": (500, "solved"),
    "cartpole.py": (10, "a fresh episode: return"),
    "custom_env.py": (60, "mean return"),
    "servo3dof.py": (2_000, "closed loop, 10 steps:"),
}


def run_example(name: str, monkeypatch, capsys, *args: str) -> str:
    monkeypatch.setattr(sys, "argv", [str(EXAMPLES / name), *args])
    threads = torch.get_num_threads()
    try:
        runpy.run_path(str(EXAMPLES / name), run_name="__main__")
    finally:
        torch.set_num_threads(threads)
    return capsys.readouterr().out


SLOW = {"cartpole.py"}  # its candidates balance for hundreds of steps from the first generation: 5-10 s


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n in SLOW else n for n in sorted(CASES)])
def test_example_runs(name: str, monkeypatch, capsys, tmp_path: Path) -> None:
    pytest.importorskip("gymnasium")
    budget, words = CASES[name]
    monkeypatch.setenv("EANT_EXAMPLE_BUDGET", str(budget))
    monkeypatch.chdir(tmp_path)
    out = run_example(name, monkeypatch, capsys)
    assert words in out, out
    assert list(tmp_path.iterdir()) == []  # evolve without run_dir writes nothing


def test_every_example_is_tested_and_short() -> None:
    scripts = sorted(p.name for p in EXAMPLES.glob("*.py"))
    assert scripts == sorted([*CASES, "load_exported.py"])
    for script in scripts:
        assert len((EXAMPLES / script).read_text().splitlines()) < 40, script


@pytest.mark.slow  # torch.export of the champion and its loading: about 5-10 s
def test_the_exported_network_loads_without_this_package(monkeypatch, capsys, tmp_path: Path) -> None:
    import eant_torch

    xs = torch.linspace(-1.0, 1.0, 16)[:, None]
    task = eant_torch.FunctionTask(lambda net, w: -(net(xs, weights=w)[..., 0] - xs[:, 0]).abs().mean(dim=1),
                                   n_inputs=1, n_outputs=1)
    result = eant_torch.evolve(task, run_dir=tmp_path / "run", max_fevals=200, population=2, progress=False)
    path = tmp_path / "run" / "best_network.pt2"
    source = (EXAMPLES / "load_exported.py").read_text()
    assert "import eant_torch" not in source and "from eant_torch" not in source  # torch alone
    out = run_example("load_exported.py", monkeypatch, capsys, str(path))
    assert f"{path}: input [B, 1], output [B, 1]" in out
    with torch.inference_mode():
        expected = result.network()(torch.zeros(5, 1))[:, 0].tolist()
    assert out.strip().endswith(str(expected)), (out, expected)
