"""The fused servo kernel: compiled and eager agree, and a failing compiler falls back with a warning."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from eant_torch.genome.linear import minimal
from eant_torch.genome.compiler import compile_genome
from eant_torch.tasks import servo_kernel
from eant_torch.tasks.servo import ServoTask

ROOT = Path(__file__).resolve().parent.parent
pytestmark = pytest.mark.compiled  # the other tests run the kernel eagerly (conftest.py)


def test_compiled_and_eager_kernels_agree_on_the_6dof_training_set() -> None:
    compiled, eager = ServoTask(dof=6), ServoTask(dof=6, compiled=False)  # 58,677 tasks: several eager chunks
    generator = torch.Generator().manual_seed(0)
    u = 0.3 * torch.randn(3, compiled.n_tasks, 6, generator=generator)
    torch.testing.assert_close(compiled.errors_of_motion(u), eager.errors_of_motion(u), rtol=1e-12, atol=1e-12)


REALISTIC = {"focal_error": 0.05, "feature_noise": 1.0}


@pytest.mark.parametrize(("dof", "options"), [(3, {}), (3, REALISTIC), (6, REALISTIC)],
                         ids=["3dof-ideal", "3dof-realistic", "6dof-realistic"])
def test_every_compiled_kind_agrees_with_the_eager_kernel(dof: int, options: dict) -> None:
    """One-step fitness (nominal or per-task focal lengths) and a closed loop's first, middle and last
    steps (with feature noise in the realistic setting; 6 DOF only there, its graphs cost a minute to compile)."""
    generator = torch.Generator().manual_seed(dof)
    compiled, eager = (ServoTask(dof=dof, split="test", compiled=c, objective="closed_loop", steps=3, **options)
                       for c in (True, False))
    u = 0.2 * torch.randn(3, compiled.n_tasks, dof, generator=generator, dtype=torch.float64)
    torch.testing.assert_close(compiled.fitness_of_motion(u), eager.fitness_of_motion(u), rtol=1e-12, atol=1e-12)
    genome = minimal(compiled.n_inputs, dof, activation="tanh")
    net = compile_genome(genome)
    weights = 0.3 * torch.randn(4, len(genome), generator=generator)
    with torch.inference_mode():
        torch.testing.assert_close(compiled.evaluate(net, weights), eager.evaluate(net, weights), rtol=1e-5, atol=1e-6)


def test_switched_off_by_the_environment(monkeypatch) -> None:
    monkeypatch.setenv(servo_kernel.COMPILE_ENV, "0")
    assert not servo_kernel.compile_enabled()
    monkeypatch.setenv(servo_kernel.COMPILE_ENV, "1")
    assert servo_kernel.compile_enabled() or servo_kernel._compile_failed


def test_a_broken_compiler_falls_back_to_the_eager_kernel(tmp_path: Path) -> None:
    script = (
        "import warnings, torch\n"
        "from eant_torch.tasks.servo import ServoTask\n"
        "task, eager = ServoTask(dof=3, split='test'), ServoTask(dof=3, split='test', compiled=False)\n"
        "u = 0.1 * torch.randn(4, task.n_tasks, 3, generator=torch.Generator().manual_seed(0))\n"
        "with warnings.catch_warnings(record=True) as caught:\n"
        "    warnings.simplefilter('always')\n"
        "    assert torch.equal(task.fitness_of_motion(u), eager.fitness_of_motion(u))\n"
        "print([str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)])\n"
    )
    env = {**os.environ, "CXX": str(tmp_path / "no-such-compiler"), "TORCHINDUCTOR_CACHE_DIR": str(tmp_path / "cache")}
    result = subprocess.run([sys.executable, "-c", script], cwd=ROOT, env=env, capture_output=True, text=True,
                            timeout=300)
    assert result.returncode == 0, result.stderr
    assert "torch.compile failed" in result.stdout and "runs eagerly" in result.stdout, result.stdout
