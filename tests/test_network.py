"""The compiled network against the reference stack machine, its errors, and export."""

from __future__ import annotations

import math
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st
from reference import rollout, step
from strategies import FIGURE4, genomes, random_genome
from torch.overrides import TorchFunctionMode

from eant_torch.genome.linear import Genome, minimal
from eant_torch.genome.compiler import CompiledNetwork, compile_genome, export_network

F64 = torch.float64


def as_tensor(a: np.ndarray, dtype: torch.dtype = F64) -> torch.Tensor:
    return torch.tensor(np.asarray(a), dtype=dtype)


def assert_close32(actual: torch.Tensor, expected: np.ndarray) -> None:
    """float32 against float64: 1e-5 relative to the size of the values involved."""
    scale = max(1.0, float(np.abs(expected).max(initial=0.0)))
    np.testing.assert_allclose(actual.double().numpy(), expected, rtol=1e-5, atol=1e-5 * scale)


def rounded32(a: np.ndarray) -> np.ndarray:
    """The float64 values a float32 network actually sees."""
    return np.asarray(a, dtype=np.float32).astype(np.float64)


@pytest.fixture
def figure4() -> Genome:
    return Genome.from_dict(FIGURE4)


# ------------------------------------------------------------------ Figure 4
def figure4_by_hand(xs: np.ndarray) -> np.ndarray:
    """Figure 4 written out as equations; xs [T, B, 2] -> [T, B, 1]."""
    sig = lambda s: 1 / (1 + np.exp(-s))  # noqa: E731
    a0 = np.zeros(xs.shape[1])
    ys = []
    for x, y in xs.transpose(0, 2, 1):
        a3 = sig(0.1 * x + 0.4 * y)
        a1 = np.tanh(0.9 * a3 + 0.5 * y)
        a2 = np.tanh(0.3 * a3 + 0.7 * x + 0.8 * y + 0.2 * a0)
        a0 = 0.8 * a1 + 0.2 * a2
        ys.append(0.6 * a0[:, None])
    return np.stack(ys)


def test_reference_matches_figure4_equations(figure4: Genome) -> None:
    xs = np.random.default_rng(0).normal(size=(8, 5, 2))
    np.testing.assert_allclose(rollout(figure4, xs), figure4_by_hand(xs), rtol=0, atol=1e-14)


def test_figure4_single_step_and_rollout(figure4: Genome) -> None:
    xs = np.random.default_rng(1).normal(size=(8, 6, 2))
    expected = rollout(figure4, xs)
    for dtype in (torch.float32, F64):
        net = compile_genome(figure4, dtype=dtype)
        assert (net.n_inputs, net.n_outputs, net.n_weights, net.n_levels) == (2, 1, 11, 3)
        assert net.has_recurrence and net.n_state == 1 and net.state_ids == (0,)
        y = net(as_tensor(xs[0], dtype))
        assert y.shape == (6, 1) and y.dtype == dtype
        state, ys = None, []
        for x in xs:
            out, state = net.step(as_tensor(x, dtype), state)
            assert state.shape == (1, 6)
            ys.append(out)
        got = torch.stack(ys)
        if dtype == F64:
            np.testing.assert_allclose(y.numpy(), expected[0], rtol=0, atol=1e-12)
            np.testing.assert_allclose(got.numpy(), expected, rtol=0, atol=1e-12)
        else:
            assert_close32(y, expected[0])
            assert_close32(got, expected)


# ------------------------------------------------------------------ properties
def _inputs(genome: Genome, seed: int, shape: tuple[int, ...]) -> np.ndarray:
    return np.random.default_rng(seed).normal(size=(*shape, genome.n_inputs))


@given(genomes(), st.integers(0, 2**32 - 1))
def test_own_weights_match_reference(genome: Genome, seed: int) -> None:
    x = _inputs(genome, seed, (5,))
    y64 = compile_genome(genome, dtype=F64)(as_tensor(x))
    np.testing.assert_allclose(y64.numpy(), step(genome, x)[0], rtol=1e-12, atol=1e-12)
    y32 = compile_genome(genome)(as_tensor(x, torch.float32))
    assert_close32(y32, step(genome.with_weights(rounded32(genome.weights)), rounded32(x))[0])


@given(genomes(), st.integers(0, 2**32 - 1), st.integers(2, 5), st.booleans())
def test_population_weights_match_reference_row_by_row(genome: Genome, seed: int, population: int, shared: bool) -> None:
    rng = np.random.default_rng(seed)
    W = rng.uniform(-2, 2, size=(population, len(genome)))
    x = _inputs(genome, seed + 1, (4,) if shared else (population, 4))
    for dtype in (F64, torch.float32):
        y = compile_genome(genome, dtype=dtype)(as_tensor(x, dtype), weights=as_tensor(W, dtype))
        assert y.shape == (population, 4, genome.n_outputs)
        for p in range(population):
            xp = x if shared else x[p]
            if dtype == F64:
                expected = step(genome, xp, weights=W[p])[0]
                np.testing.assert_allclose(y[p].numpy(), expected, rtol=1e-12, atol=1e-12)
            else:
                assert_close32(y[p], step(genome, rounded32(xp), weights=rounded32(W[p]))[0])


@given(genomes(), st.integers(0, 2**32 - 1))
def test_rollouts_match_reference(genome: Genome, seed: int) -> None:
    rng = np.random.default_rng(seed)
    steps, population, batch = 5, 3, 3
    W = rng.uniform(-1.5, 1.5, size=(population, len(genome)))
    xs = rng.normal(size=(steps, batch, genome.n_inputs))
    expected = np.stack([rollout(genome, xs, weights=W[p]) for p in range(population)], axis=1)
    for dtype in (F64, torch.float32):
        net = compile_genome(genome, dtype=dtype)
        state, ys = None, []
        for x in xs:
            y, state = net.step(as_tensor(x, dtype), state, as_tensor(W, dtype))
            assert (state is None) == (not genome.has_recurrence)
            if state is not None:
                assert state.shape == (population, net.n_state, batch)
            ys.append(y)
        got = torch.stack(ys)
        if dtype == F64:
            np.testing.assert_allclose(got.numpy(), expected, rtol=1e-12, atol=1e-12)
        else:
            ref32 = np.stack([rollout(genome, rounded32(xs), weights=rounded32(W[p])) for p in range(population)], axis=1)
            assert_close32(got, ref32)


# ------------------------------------------------------------------ corner cases
def test_repeated_inputs_zero_input_neurons_and_no_inputs() -> None:
    genes = [
        {"kind": "neuron", "id": 5, "inputs": 4, "weight": 2.0, "activation": "tanh"},
        {"kind": "input", "input": 0, "weight": 0.5},
        {"kind": "input", "input": 0, "weight": 0.25},  # same slot as the gene before: weights add
        {"kind": "neuron", "id": 1, "inputs": 0, "weight": 0.3, "activation": "sigmoid"},
        {"kind": "jumper_recurrent", "source": 5, "weight": -1.0},  # self-loop
        {"kind": "neuron", "id": 2, "inputs": 0, "weight": 1.5, "activation": "sigmoid"},
    ]
    genome = Genome.from_genes(genes, n_inputs=1, n_outputs=2)
    xs = np.random.default_rng(3).normal(size=(4, 3, 1))
    net = compile_genome(genome, dtype=F64)
    state, ys = None, []
    for x in xs:
        y, state = net.step(as_tensor(x), state)
        ys.append(y)
    np.testing.assert_allclose(torch.stack(ys).numpy(), rollout(genome, xs), rtol=0, atol=1e-12)
    np.testing.assert_allclose(ys[0][:, 1].numpy(), 1.5 * 0.5)
    blind = Genome.from_genes([{"kind": "neuron", "id": 0, "inputs": 0, "weight": 3.0, "activation": "sigmoid"}],
                              n_inputs=0, n_outputs=1)
    np.testing.assert_allclose(compile_genome(blind)(torch.zeros(2, 0)).numpy(), [[1.5], [1.5]])


def test_one_network_serves_any_population_and_batch(figure4: Genome) -> None:
    net = compile_genome(figure4, dtype=F64)
    rng = np.random.default_rng(4)
    for population, batch in ((1, 1), (7, 2), (2, 9), (3, 0)):
        W = rng.normal(size=(population, 11))
        x = rng.normal(size=(batch, 2))
        y = net(as_tensor(x), weights=as_tensor(W))
        assert y.shape == (population, batch, 1)
        for p in range(population):
            np.testing.assert_allclose(y[p].numpy(), step(figure4, x, weights=W[p])[0], atol=1e-12)


def test_minimal_network_is_a_linear_map() -> None:
    genome = minimal(10, 3, weight=0.0)
    weights = np.random.default_rng(5).normal(size=33)
    genome = genome.with_weights(np.where(genome.kind == 0, 1.0, weights))
    net = compile_genome(genome, dtype=F64)
    assert net.n_levels == 1 and not net.has_recurrence and net.n_state == 0
    x = np.random.default_rng(6).normal(size=(8, 10))
    matrix = np.stack([weights[1 + 11 * j : 11 * (j + 1)] for j in range(3)], axis=1)
    np.testing.assert_allclose(net(as_tensor(x)).numpy(), x @ matrix, atol=1e-12)
    assert net.step(as_tensor(x))[1] is None


class _CountCalls(TorchFunctionMode):
    """Counts torch calls made from Python (functions, methods, attribute reads)."""

    def __init__(self) -> None:
        super().__init__()
        self.count = 0

    def __torch_function__(self, func, types, args=(), kwargs=None):
        self.count += 1
        return func(*args, **(kwargs or {}))


def _ops_per_pass(net: CompiledNetwork, population: int, batch: int) -> int:
    W = net.genome_weights.expand(population, -1).contiguous()
    x = torch.zeros(batch, net.n_inputs)
    with torch.inference_mode(), _CountCalls() as counter:
        net(x, weights=W)
    return counter.count


def test_work_per_pass_depends_on_depth_not_on_size_population_or_batch() -> None:
    small = compile_genome(minimal(2, 1, activation="tanh"))
    large = compile_genome(minimal(40, 12, activation="tanh"))
    assert small.n_levels == large.n_levels == 1 and large.n_weights > 15 * small.n_weights
    counts = {_ops_per_pass(net, p, b) for net in (small, large) for p, b in ((1, 1), (45, 1023))}
    assert len(counts) == 1
    deep = compile_genome(random_genome(np.random.default_rng(0), max_genes=60, max_depth=6))
    assert _ops_per_pass(deep, 1, 3) == _ops_per_pass(deep, 30, 50) <= next(iter(counts)) + 6 * deep.n_levels


def test_inference_mode_and_float64(figure4: Genome) -> None:
    net = compile_genome(figure4, dtype=F64)
    x = as_tensor(np.random.default_rng(8).normal(size=(4, 2)))
    with torch.inference_mode():
        y, state = net.step(x)
        y2, _ = net.step(x, state.unsqueeze(0), weights=net.genome_weights.unsqueeze(0))
    assert y.dtype == F64 and not y.requires_grad
    np.testing.assert_allclose(y2[0].numpy(), rollout(figure4, np.stack([x.numpy()] * 2))[1], atol=1e-12)
    assert compile_genome(figure4).double().dtype == F64


# ------------------------------------------------------------------ errors
def test_shape_and_dtype_errors_name_the_expected_shape(figure4: Genome) -> None:
    net = compile_genome(figure4)
    x, W = torch.zeros(4, 2), torch.zeros(3, 11)
    cases = [
        (lambda: net(torch.zeros(4, 3)), r"x must have shape \[B, 2\], got \[4, 3\]"),
        (lambda: net(torch.zeros(4)), r"x must have shape \[B, 2\]"),
        (lambda: net(torch.zeros(3, 4, 2)), r"x must have shape \[B, 2\], got \[3, 4, 2\]"),
        (lambda: net(x.double()), "x must have dtype torch.float32"),
        (lambda: net(x.numpy()), "x must be a torch.Tensor"),
        (lambda: net(x, weights=torch.zeros(3, 10)), r"weights must have shape \[P, 11\] \(one weight per gene\), got \[3, 10\]"),
        (lambda: net(x, weights=torch.zeros(11)), r"weights must have shape \[P, 11\]"),
        (lambda: net(x, weights=W.double()), "weights must have dtype torch.float32"),
        (lambda: net(torch.zeros(2, 4, 2), weights=W), r"x must have shape \[B, 2\] or \[3, B, 2\], got \[2, 4, 2\]"),
        (lambda: net.step(x, torch.zeros(1, 5)), r"state must have shape \[n_state, B\] = \[1, 4\], got \[1, 5\]"),
        (lambda: net.step(x, torch.zeros(1, 4), W), r"state must have shape \[P, n_state, B\] = \[3, 1, 4\]"),
        (lambda: net.step(x, torch.zeros(1, 4, dtype=F64)), "state must have dtype torch.float32"),
        (lambda: compile_genome(figure4, dtype=torch.int32), "dtype must be a floating torch dtype"),
        (lambda: compile_genome(FIGURE4), "genome must be an eant_torch.genome.linear.Genome"),
    ]
    for call, message in cases:
        with pytest.raises(ValueError, match=message):
            call()


def test_nan_input_poisons_only_its_own_sample(figure4: Genome) -> None:
    net = compile_genome(figure4, dtype=F64)
    rng = np.random.default_rng(9)
    x = rng.normal(size=(5, 2))
    W = rng.normal(size=(3, 11))
    clean = net(as_tensor(x), weights=as_tensor(W))
    x[2, 1] = math.nan  # every output of Figure 4 reads input y
    dirty = net(as_tensor(x), weights=as_tensor(W))
    assert torch.isnan(dirty[:, 2]).all()
    keep = [0, 1, 3, 4]
    assert torch.equal(dirty[:, keep], clean[:, keep])
    W[1, 4] = math.nan  # a NaN weight poisons its own candidate only
    poisoned = net(as_tensor(x), weights=as_tensor(W))
    assert torch.isnan(poisoned[1]).all()
    assert torch.equal(poisoned[[0, 2]][:, keep], clean[[0, 2]][:, keep])


@pytest.mark.float_bits
def test_nan_reaches_exactly_the_reference_nan_outputs() -> None:
    rng = np.random.default_rng(10)
    for _ in range(20):
        genome = random_genome(rng)
        x = rng.normal(size=(4, genome.n_inputs))
        x[1, rng.integers(genome.n_inputs)] = math.nan
        got = compile_genome(genome, dtype=F64)(as_tensor(x)).numpy()
        expected = step(genome, x)[0]
        assert np.isnan(got[np.isnan(expected)]).all()  # what depends on the NaN is NaN
        np.testing.assert_array_equal(got[[0, 2, 3]], compile_genome(genome, dtype=F64)(as_tensor(x[[0, 2, 3]])).numpy())


@pytest.mark.slow  # torch.export traces the network
# ------------------------------------------------------------------ export
def test_export_runs_in_plain_torch(tmp_path, figure4: Genome) -> None:
    rng = np.random.default_rng(11)
    candidates = (random_genome(rng, max_genes=30) for _ in range(200))
    plain = next(g for g in candidates if not g.has_recurrence and g.n_jumpers and g.n_hidden > 2)
    xs = torch.tensor(rng.normal(size=(3, 5, 2)), dtype=torch.float32)
    xp = torch.tensor(rng.normal(size=(6, plain.n_inputs)), dtype=torch.float32)
    recurrent, feedforward = compile_genome(figure4), compile_genome(plain)
    export_network(recurrent, tmp_path / "recurrent.pt2")
    export_network(feedforward, tmp_path / "feedforward.pt2")
    torch.save({"xs": xs, "xp": xp}, tmp_path / "inputs.pt")
    script = textwrap.dedent(f"""
        import sys, torch
        d = torch.load({str(tmp_path / 'inputs.pt')!r})
        rec = torch.export.load({str(tmp_path / 'recurrent.pt2')!r}).module()
        ff = torch.export.load({str(tmp_path / 'feedforward.pt2')!r}).module()
        state, ys = torch.zeros(1, d["xs"].shape[1]), []
        for x in d["xs"]:
            y, state = rec(x, state)
            ys.append(y)
        torch.save({{"ys": torch.stack(ys), "yp": ff(d["xp"]), "yp1": ff(d["xp"][:1])}}, {str(tmp_path / 'out.pt')!r})
        assert not any(name.startswith("eant_torch") for name in sys.modules), "imported eant_torch"
    """)
    subprocess.run([sys.executable, "-c", script], check=True, cwd=tmp_path, timeout=120)
    out = torch.load(tmp_path / "out.pt")
    state, expected = None, []
    for x in xs:
        y, state = recurrent.step(x, state)
        expected.append(y)
    torch.testing.assert_close(out["ys"], torch.stack(expected), rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(out["yp"], feedforward(xp), rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(out["yp1"], feedforward(xp[:1]), rtol=1e-6, atol=1e-6)


def test_seeded_random_genomes_match_reference() -> None:
    """A wider sweep than hypothesis explores: 150 seeded genomes, P=3, 3-step rollouts, float64."""
    rng = np.random.default_rng(2024)
    for _ in range(150):
        genome = random_genome(rng, max_genes=60, max_depth=6)
        W = rng.uniform(-1.5, 1.5, size=(3, len(genome)))
        xs = rng.normal(size=(3, 2, genome.n_inputs))
        net = compile_genome(genome, dtype=F64)
        state = None
        expected = [rollout(genome, xs, weights=w) for w in W]
        for t, x in enumerate(xs):
            y, state = net.step(as_tensor(x), state, as_tensor(W))
            for p in range(3):
                np.testing.assert_allclose(y[p].numpy(), expected[p][t], rtol=1e-12, atol=1e-12)


# ------------------------------------------------------------ dtype conversion and deep networks
@given(genomes(), st.integers(0, 2**32 - 1))
def test_double_of_a_float32_network_is_float64_exact(genome: Genome, seed: int) -> None:
    x = _inputs(genome, seed, (5,))
    for converted in (compile_genome(genome).double(), compile_genome(genome).to(F64),
                      compile_genome(genome).double().float().double()):
        assert converted.dtype == F64
        assert torch.equal(converted.genome_weights, torch.tensor(genome.weights, dtype=F64))
        np.testing.assert_allclose(converted(as_tensor(x)).numpy(), step(genome, x)[0], rtol=1e-12, atol=1e-12)


def test_float_of_a_float64_network_rounds_once(figure4: Genome) -> None:
    net = compile_genome(figure4, dtype=F64).float()
    assert torch.equal(net.genome_weights, torch.tensor(figure4.weights, dtype=torch.float32))


def _chain(n: int) -> Genome:
    """N0 N1 ... N(n-1) I0: n tanh neurons in a row, each reading the next; depth n, every weight 1.5."""
    return Genome.from_arrays(n_inputs=1, n_outputs=1, kind=[0] * n + [1], ref=[*range(n), 0],
                              arity=[1] * n + [0], activation=[1] * n + [0], weights=[1.5] * (n + 1))


def test_a_deep_chain_compiles_in_linear_time() -> None:
    import time

    def seconds(n: int) -> float:
        genome = _chain(n)
        started = time.perf_counter()
        net = compile_genome(genome)
        elapsed = time.perf_counter() - started
        assert net.n_levels == n
        return elapsed

    seconds(1000)  # warm-up
    large = seconds(20_000)
    # quadratic planning took 8.5 s here for 20,000 (53 s for 50,000); linear planning about 0.07 s,
    # so a generous bound fails only for the quadratic kind, even on a busy machine
    assert large < 5.0, large
    pushed = 1.5 * 0.5  # the input gene's value; then each neuron pushes 1.5 * tanh(what it reads)
    for _ in range(20_000):
        pushed = 1.5 * math.tanh(pushed)
    assert pushed > 1.0  # the chain settles on the fixed point of 1.5 tanh, far from zero
    y = compile_genome(_chain(20_000))(torch.full((1, 1), 0.5)).item()
    assert y == pytest.approx(pushed, rel=1e-5)
