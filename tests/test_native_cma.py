"""The native backend: torch_cholesky's generation in C, against the numpy code it replaces."""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from eant_torch.exploitation.batched_cma import BatchedCMA
from eant_torch.exploitation.native_cma import NativeBuildError, NativeCholeskyCMA, _build

ROOT = Path(__file__).resolve().parent.parent
STATE = ("mean", "sigma", "ps", "pc", "C")


def pair(n: int, popsize: int | None, runs: int = 3) -> tuple[BatchedCMA, NativeCholeskyCMA]:
    rngs = lambda: [np.random.default_rng(s) for s in range(runs)]  # noqa: E731
    return (BatchedCMA(x0=np.linspace(-1, 1, n), sigma0=0.4, rngs=rngs(), popsize=popsize, factor="cholesky"),
            NativeCholeskyCMA(x0=np.linspace(-1, 1, n), sigma0=0.4, rngs=rngs(), popsize=popsize))


@pytest.mark.parametrize("n, popsize", [(1, 3), (7, 9), (33, None), (120, None)])
def test_each_step_equals_the_numpy_one_to_rounding(n, popsize):
    """From the same state, the C factorisation, sampling, update, stds and stop checks give numpy's
    values to rounding (an odd population has a zero weight; two runs are dropped halfway)."""
    numpy_cma, native = pair(n, popsize)
    for generation in range(120):
        x, native_x = numpy_cma.ask(), native.ask()
        np.testing.assert_allclose(native_x.numpy(), x.numpy(), rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(native.A, numpy_cma.A, rtol=1e-13, atol=1e-15)
        values = ((x.numpy() - 0.3) ** 2).sum(-1)
        native.tell(native_x, values)  # its own candidates: the update reads A^-1 y off its normals
        numpy_cma.tell(x, values)
        np.testing.assert_allclose(native.stds(), numpy_cma.stds(), rtol=1e-10)  # computed by the tell's C call
        assert native.numerical_stops() == numpy_cma.numerical_stops()
        for name in STATE:
            expected = getattr(numpy_cma, name)
            np.testing.assert_allclose(getattr(native, name), expected, rtol=1e-10, atol=1e-11 * np.abs(expected).max(),
                                       err_msg=name)
            setattr(native, name, expected)  # copied into the C state: the next step starts from numpy's
        native.A, native.At, native.D = numpy_cma.A, numpy_cma.A.transpose(0, 2, 1), numpy_cma.D
        np.testing.assert_allclose(native.stds(), numpy_cma.stds(), rtol=1e-15)
        assert native.numerical_stops() == numpy_cma.numerical_stops()
        if generation == 60 and numpy_cma.runs == 3:
            numpy_cma.keep([True, False, True])
            native.keep([True, False, True])


def test_the_tell_reports_the_stops_of_the_state_it_made():
    """Steps far below float64's resolution at the mean: noeffectcoord and noeffectaxis, as numpy finds them."""
    rngs = lambda: [np.random.default_rng(s) for s in range(2)]  # noqa: E731
    kwargs = dict(x0=np.full(5, 1e20), sigma0=1.0, popsize=None)
    numpy_cma = BatchedCMA(rngs=rngs(), factor="cholesky", **kwargs)
    native = NativeCholeskyCMA(rngs=rngs(), **kwargs)
    for cma in (numpy_cma, native):
        x = cma.ask()
        cma.tell(x, (x.numpy() ** 2).sum(-1))
    assert native.numerical_stops() == numpy_cma.numerical_stops() == ["noeffectcoord,noeffectaxis"] * 2


def test_a_run_follows_the_numpy_trajectory():
    numpy_cma, native = pair(12, None)
    for _ in range(200):
        for cma in (numpy_cma, native):
            x = cma.ask()
            cma.tell(x, ((x.numpy() - 0.3) ** 2).sum(-1))
    np.testing.assert_allclose(native.mean, numpy_cma.mean, rtol=1e-6)
    assert native.sigma == pytest.approx(numpy_cma.sigma, rel=1e-6)


def test_a_pickled_state_continues_bit_for_bit():
    _, native = pair(20, None)
    for _ in range(30):
        x = native.ask()
        native.tell(x, (x.numpy() ** 2).sum(-1))
    copy = pickle.loads(pickle.dumps(native))
    for cma in (native, copy):
        for _ in range(30):
            x = cma.ask()
            cma.tell(x, (x.numpy() ** 2).sum(-1))
    for name in (*STATE, "A", "D"):
        assert np.array_equal(getattr(copy, name), getattr(native, name)), name


def test_a_state_changed_from_python_is_what_the_c_code_reads():
    _, native = pair(3, None, runs=2)
    native.tell(native.ask(), torch.zeros(2, native.params.popsize))
    native.C = np.repeat(np.diag([4.0, 1.0, 1.0])[None], 2, axis=0)
    native.sigma[1] = 2.0
    np.testing.assert_allclose(native.stds(), [[2 * native.sigma[0], native.sigma[0], native.sigma[0]],
                                               [4.0, 2.0, 2.0]])
    native.ask()
    np.testing.assert_allclose(native.A[0], np.diag([2.0, 1.0, 1.0]))


def test_without_a_compiler_the_error_is_one_line(tmp_path):
    with pytest.raises(NativeBuildError, match="needs a C compiler.*torch_cholesky"):
        _build(str(tmp_path / "no-such-cc"), tmp_path, tmp_path / "native.so")
    assert list(tmp_path.iterdir()) == []  # no half-written library left behind


def test_train_refuses_the_native_backend_without_a_compiler_before_writing(tmp_path):
    run_dir = tmp_path / "run"
    env = dict(os.environ, CC=str(tmp_path / "no-such-cc"), EANT_TORCH_CACHE=str(tmp_path / "cache"))
    result = subprocess.run([sys.executable, str(ROOT / "train.py"), f"hydra.run.dir={run_dir}",
                             "+experiment=cmaes_few", "exploitation.backend=native"], cwd=ROOT, env=env,
                            capture_output=True, text=True, timeout=300)
    assert result.returncode != 0
    assert "error: exploitation: the native CMA-ES backend needs a C compiler" in result.stderr
    assert result.stderr.strip().count("\n") == 0, result.stderr
    assert not run_dir.exists() or not any(run_dir.iterdir())
