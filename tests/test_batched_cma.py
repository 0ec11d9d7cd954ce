"""The batched CMA-ES against pycma: parameters, the update given the same candidates, sampling, stops."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from eant_torch.exploitation import CMAES
from eant_torch.exploitation.batched_cma import BatchedCMA, CMAParameters
from eant_torch.exploitation.pycma_reference import pycma_strategy
from eant_torch.genome.linear import minimal
from eant_torch.tasks.regression import RegressionTask


def ellipsoid(x: np.ndarray) -> np.ndarray:
    n = x.shape[-1]
    return (1e6 ** (np.arange(n) / (n - 1)) * x**2).sum(-1)


def rosenbrock(x: np.ndarray) -> np.ndarray:
    return (100 * (x[..., 1:] - x[..., :-1] ** 2) ** 2 + (1 - x[..., :-1]) ** 2).sum(-1)


@pytest.mark.parametrize("n", [1, 2, 3, 10, 33, 54, 200])
@pytest.mark.parametrize("popsize", [None, 7, 20, 101])
def test_parameters_are_pycmas(n, popsize):
    if popsize is None and n == 1:
        pytest.skip("population 4: pycma samples mirrored pairs, which the batched strategies do not")
    es = pycma_strategy(np.zeros(n), 0.5, np.random.default_rng(0), popsize)
    p = CMAParameters.default(n, popsize)
    sp = es.sp
    assert p.popsize == es.popsize and p.mu == sp.weights.mu
    np.testing.assert_allclose(p.weights, np.asarray(sp.weights), rtol=0, atol=1e-14)
    expected = {"mueff": sp.weights.mueff, "cs": es.adapt_sigma.cs, "damps": es.adapt_sigma.damps,
                "cc": sp.cc, "c1": sp.c1, "cmu": sp.cmu, "lazy_gap": es.sm.lazy_update_gap}
    for key, value in expected.items():
        assert getattr(p, key) == pytest.approx(value, rel=1e-12), key


@pytest.mark.parametrize("f, n, generations", [(ellipsoid, 10, 300), (rosenbrock, 30, 300), (ellipsoid, 200, 40)])
def test_update_equals_pycmas_given_the_same_candidates(f, n, generations):
    """Fed pycma's candidates and values, the state tracks pycma's to rounding (n = 200: lazy eigen updates)."""
    x0 = np.linspace(-1, 2, n)
    es = pycma_strategy(x0, 0.7, np.random.default_rng(3))
    ours = BatchedCMA(x0=x0, sigma0=0.7, rngs=[np.random.default_rng(3)], factorisation="eigen")
    for _ in range(generations):
        x = np.asarray(es.ask())
        ours.ask()  # the eigendecomposition schedule runs at ask, as in pycma
        values = f(x)
        es.tell(list(x), values.tolist())
        ours.tell(values[None], x=x[None])
        scale = np.abs(es.sm.C).max()
        np.testing.assert_allclose(ours.mean[0], es.mean, rtol=0, atol=1e-12 * max(1, np.abs(es.mean).max()))
        assert float(ours.sigma[0]) == pytest.approx(es.sigma, rel=1e-9)
        np.testing.assert_allclose(ours.C[0], es.sm.C, rtol=0, atol=1e-9 * scale)
        np.testing.assert_allclose(ours.pc[0], es.pc, rtol=0, atol=1e-9)
        np.testing.assert_allclose(ours.ps[0], es.adapt_sigma.ps, rtol=0, atol=1e-9)
    assert np.max(ours.stds()[0]) == pytest.approx(np.max(es.stds), rel=1e-9)


def test_first_candidates_equal_pycmas_for_the_same_generator():
    es = pycma_strategy(np.ones(12), 0.3, np.random.default_rng(11))
    ours = BatchedCMA(x0=np.ones(12), sigma0=0.3, rngs=[np.random.default_rng(11)], factorisation="eigen")
    np.testing.assert_allclose(ours.ask()[0], np.asarray(es.ask()), rtol=0, atol=1e-15)


@pytest.mark.float_bits
@pytest.mark.parametrize("n", [8, 30, 54])
def test_runs_are_independent_of_their_company(n):
    """A run's trajectory depends only on its own generator, bit for bit, not on the other runs or their starts."""
    def trajectory(rngs, x0, generations=60):
        cma = BatchedCMA(x0=x0, sigma0=0.5, rngs=rngs)
        for _ in range(generations):
            x = cma.ask()
            cma.tell(rosenbrock(x))
        return cma.mean[0].copy(), cma.C[0].copy()

    alone = trajectory([np.random.default_rng(1)], np.zeros(n))
    company = trajectory([np.random.default_rng(1), np.random.default_rng(2), np.random.default_rng(3)],
                         np.stack([np.zeros(n), np.ones(n), -np.ones(n)]))
    assert np.array_equal(alone[0], company[0]) and np.array_equal(alone[1], company[1])


def test_keep_drops_runs_and_the_rest_go_on():
    cma = BatchedCMA(x0=np.zeros(5), sigma0=1.0, rngs=[np.random.default_rng(s) for s in range(3)])
    x = cma.ask()
    cma.tell((x**2).sum(-1))
    means = cma.mean.copy()
    cma.keep([True, False, True])
    assert cma.runs == 2 and np.array_equal(cma.mean, means[[0, 2]])
    assert cma.ask().shape == (2, cma.params.popsize, 5)


@pytest.mark.parametrize("factorisation", ["eigen", "cholesky"])
def test_non_finite_values_rank_last(factorisation):
    cma = BatchedCMA(x0=np.zeros(4), sigma0=1.0, rngs=[np.random.default_rng(0)], factorisation=factorisation)
    x = cma.ask()
    values = (x**2).sum(-1)
    values[0, : cma.params.mu] = np.nan  # the first mu candidates are "broken"
    values[0, 0] = -np.inf
    cma.tell(values)
    finite = np.isfinite(values[0])
    order = np.argsort(values[0, finite], kind="stable")
    expected = np.einsum("k,kn->n", cma.positive, x[0, finite][order][: cma.params.mu])
    np.testing.assert_allclose(cma.mean[0], expected)


def test_numerical_stops_name_the_criterion():
    cma = BatchedCMA(x0=np.ones(3), sigma0=1.0, rngs=[np.random.default_rng(s) for s in range(3)])
    assert cma.numerical_stops() == ["", "", ""]
    cma.D[1] = [1e-8, 1.0, 1.0]  # condition of C 1e16 > 1e14
    cma.sigma[2] = 1e-300  # a step that cannot move the mean
    stops = cma.numerical_stops()
    assert stops[0] == "" and stops[1] == "tolconditioncov" and "noeffectcoord" in stops[2]


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="x0"):
        BatchedCMA(x0=np.zeros((2, 3)), sigma0=1.0, rngs=[np.random.default_rng(0)])
    with pytest.raises(ValueError, match="sigma0"):
        BatchedCMA(x0=np.zeros(3), sigma0=0.0, rngs=[np.random.default_rng(0)])
    with pytest.raises(ValueError, match="popsize"):
        CMAParameters.default(3, 1)
    with pytest.raises(ValueError, match="factorisation"):
        BatchedCMA(x0=np.zeros(3), sigma0=1.0, rngs=[np.random.default_rng(0)], factorisation="qr")
    with pytest.raises(ValueError, match="x0 must be finite"):
        BatchedCMA(x0=np.array([0.0, np.nan]), sigma0=1.0, rngs=[np.random.default_rng(0)])
    with pytest.raises(ValueError, match="backend"):
        CMAES(backend="numpy")


@pytest.mark.parametrize("backend", ["cholesky", "eigen", "pycma"])
def test_every_backend_solves_a_regression(backend):
    task = RegressionTask.tanh_target(n_samples=48, n_inputs=3, n_outputs=2, scale=2.0, seed=1)
    genome = minimal(3, 2, activation="tanh")
    (result,) = CMAES(runs=1, max_generations=400, backend=backend).run_batch(
        genome, task, np.random.SeedSequence(7).spawn(1))
    assert result.stats["backend"] == backend
    assert result.fitness > 0.05 * result.stats["start_fitness"]


@pytest.mark.slow  # 12 seeds on every backend; the validation study is the full check
def test_backends_agree_in_distribution_on_a_regression():
    """Over 12 seeds, the batched strategies' and pycma's final fitness after 150 generations have the same median (within 25 %)."""
    task = RegressionTask.tanh_target(n_samples=48, n_inputs=3, n_outputs=2, scale=2.0, seed=1)
    genome = minimal(3, 2, activation="tanh")
    seeds = np.random.SeedSequence(5).spawn(12)
    medians = {}
    for backend in ("cholesky", "eigen", "pycma"):
        results = CMAES(runs=12, max_generations=150, tol_std=0.0, backend=backend).run_batch(genome, task, seeds)
        medians[backend] = np.median([r.fitness for r in results])
    for backend in ("cholesky", "eigen"):
        assert medians[backend] == pytest.approx(medians["pycma"], rel=0.25), backend


# ------------------------------------------------------------------ the Cholesky factor
def rotated_ellipsoid(x: np.ndarray) -> np.ndarray:
    """The ellipsoid in a fixed random orthogonal basis: the axes of C are not the coordinates."""
    n = x.shape[-1]
    q, _ = np.linalg.qr(np.random.default_rng(0).standard_normal((n, n)))
    return ellipsoid(x @ q)


def evaluations_to_target(f, n: int, factor: str, seeds: int = 15, target: float = 1e-8) -> float:
    """Median evaluations of ``seeds`` runs (one batch) until each reaches ``f < target``."""
    cma = BatchedCMA(x0=np.full(n, 2.0), sigma0=1.0, rngs=[np.random.default_rng(s) for s in range(seeds)],
                     factorisation=factor)
    reached = []
    for generation in range(1, 3000):
        x = cma.ask()
        values = f(x)
        cma.tell(values)
        done = values.min(axis=1) < target
        reached += [generation] * int(done.sum())
        if done.all():
            break
        if done.any():
            cma.keep(~done)
    assert len(reached) == seeds
    return float(np.median(reached)) * cma.params.popsize


@pytest.mark.parametrize("f", [ellipsoid, rotated_ellipsoid])
def test_cholesky_factor_needs_as_many_evaluations_as_the_eigendecomposition(f):
    eigen, cholesky = (evaluations_to_target(f, 8, factor) for factor in ("eigen", "cholesky"))
    assert cholesky == pytest.approx(eigen, rel=0.15)


def test_cholesky_factor_samples_from_C_and_whitens_exactly():
    """After some generations C = A A^T, and a step's whitened length is the same under both factors."""
    cma = BatchedCMA(x0=np.ones(6), sigma0=0.5, rngs=[np.random.default_rng(s) for s in range(2)])
    first = BatchedCMA(x0=np.ones(6), sigma0=0.5, rngs=[np.random.default_rng(s) for s in range(2)],
                       factorisation="eigen").ask()
    np.testing.assert_allclose(cma.ask(), first, rtol=0, atol=1e-15)  # generation 0: A = B D (diagonal)
    for _ in range(30):
        x = cma.ask()
        cma.tell(ellipsoid(x))
    cma.ask()
    A, C = torch.from_numpy(cma.factor.A), torch.from_numpy(cma.C)
    assert torch.allclose(A @ A.transpose(1, 2), C, rtol=0, atol=1e-12 * float(C.abs().max()))
    assert torch.equal(A, A.tril())
    v = torch.randn(2, 6, 1, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    values, vectors = torch.linalg.eigh(C)
    symmetric = vectors @ torch.diag_embed(values.rsqrt()) @ vectors.transpose(1, 2)  # C^(-1/2)
    triangular = torch.linalg.solve_triangular(A, v, upper=False)
    assert torch.allclose(triangular.norm(dim=1), (symmetric @ v).norm(dim=1), rtol=1e-10)


def test_cholesky_factor_repairs_a_covariance_that_is_not_positive_definite():
    cma = BatchedCMA(x0=np.zeros(3), sigma0=1.0, rngs=[np.random.default_rng(s) for s in range(2)])
    x = cma.ask()
    cma.tell((x**2).sum(-1))
    cma.C[1] = np.diag([1.0, 1.0, -0.5])
    assert np.isfinite(cma.ask()).all()
    A = cma.factor.A
    assert np.linalg.eigvalsh(cma.C[1]).min() > 0 and np.allclose(cma.C[1], A[1] @ A[1].T)


def test_cholesky_factor_keeps_and_stops_like_the_eigendecomposition():
    cma = BatchedCMA(x0=np.ones(3), sigma0=1.0, rngs=[np.random.default_rng(s) for s in range(3)])
    x = cma.ask()
    cma.tell((x**2).sum(-1))
    cma.ask()
    factors = cma.factor.A.copy()
    cma.keep([True, False, True])
    assert np.array_equal(cma.factor.A, factors[[0, 2]]) and cma.ask().shape == (2, cma.params.popsize, 3)
    cma.D[1] = [1e-8, 1.0, 1.0]
    cma.sigma[0] = 1e-300
    stops = cma.numerical_stops()
    assert stops[1] == "tolconditioncov" and "noeffectaxis" in stops[0] and "noeffectcoord" in stops[0]


def test_cholesky_update_from_the_asked_normals_equals_the_triangular_solve():
    """Told its own candidates, the Cholesky factor reads A^-1 y off their normals; told a copy
    of them, it solves for it: the same state either way, up to rounding."""
    make = lambda: BatchedCMA(x0=np.ones(7), sigma0=0.3,  # noqa: E731
                              rngs=[np.random.default_rng(s) for s in range(3)])
    own, solved = make(), make()
    for _ in range(25):
        x, copy = own.ask(), solved.ask().copy()
        own.tell(ellipsoid(x))
        solved.tell(ellipsoid(copy), x=copy)
    for name in ("mean", "sigma", "C", "ps", "pc"):
        a, b = getattr(own, name), getattr(solved, name)
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12, err_msg=name)
