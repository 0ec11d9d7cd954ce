"""The fused servo kernel: compiled and eager agree, and a failing compiler falls back with a warning."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import torch

from eant_torch.tasks import servo_kernel
from eant_torch.tasks.servo import ServoTask

ROOT = Path(__file__).resolve().parent.parent


def test_compiled_and_eager_kernels_agree_on_the_6dof_training_set() -> None:
    compiled, eager = ServoTask(dof=6), ServoTask(dof=6, compiled=False)  # 58,677 tasks: several eager chunks
    generator = torch.Generator().manual_seed(0)
    u = 0.3 * torch.randn(3, compiled.n_tasks, 6, generator=generator)
    torch.testing.assert_close(compiled.errors_of_motion(u), eager.errors_of_motion(u), rtol=1e-12, atol=1e-12)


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
