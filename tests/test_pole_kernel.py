"""The compiled pole loop (eant_torch.tasks.pole_kernel) against the Python loop, bit for bit, and the fallback."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from eant_torch.genome.compiler import CompiledNetwork, compile_genome
from eant_torch.genome.linear import Genome, minimal
from eant_torch.genome.mixed import NetworkBatch
from eant_torch.tasks import cartpole_physics as cp
from eant_torch.tasks import pole, pole_kernel
from eant_torch.tasks.pole import PoleTask, generalisation_starts

from reference import step as reference_step
from strategies import build_genome
from test_pole import lqr_controller

pytestmark = pytest.mark.skipif(not pole_kernel.AVAILABLE, reason="numba is not importable")

VARIANTS = ("single_pole", "double_pole", "double_pole_nv")
N_INPUTS = {"single_pole": 4, "double_pole": 6, "double_pole_nv": 3}

# The DPNV champion of `train.py +experiment=eant_plus_pole task=double_pole_nv seed=0` (float32): a tanh hidden
# neuron read by the output one step later (a recurrent jumper); it solves the task.
TRAINED_DPNV = Genome.from_genes(
    [{"kind": "neuron", "id": 0, "inputs": 5, "weight": 1.0, "activation": "linear"},
     {"kind": "jumper_recurrent", "source": 1, "weight": 5.692606832902795},
     {"kind": "neuron", "id": 1, "inputs": 3, "weight": -6.736128762315182, "activation": "tanh"},
     {"kind": "input", "input": 0, "weight": 1.0369797273242405},
     {"kind": "input", "input": 1, "weight": 11.105935645777988},
     {"kind": "input", "input": 2, "weight": -4.903864762101331},
     {"kind": "input", "input": 0, "weight": 0.13753899683486837},
     {"kind": "input", "input": 1, "weight": -1.353641842041179},
     {"kind": "input", "input": 2, "weight": 3.5567343471386472}],
    n_inputs=3, n_outputs=1)


@st.composite
def pole_genomes(draw: st.DrawFn, n_inputs: int) -> Genome:
    """Random genomes of tests/strategies.py (every gene kind and activation) with ``n_inputs`` inputs, 1 output.

    build_genome draws the input and output counts first; those two draws are fixed here.
    """
    fixed = iter([n_inputs, 1])
    weights = st.floats(-3.0, 3.0, allow_nan=False, allow_infinity=False)

    def choose(lo: int, hi: int) -> int:
        value = next(fixed, None)
        return draw(st.integers(lo, hi)) if value is None else value

    return build_genome(choose, lambda: draw(weights), max_inputs=n_inputs, max_outputs=1, max_genes=24,
                        max_depth=3, max_arity=4)


def tasks(variant: str, **kwargs) -> tuple[PoleTask, PoleTask]:
    return (PoleTask(variant=variant, kernel="compiled", **kwargs), PoleTask(variant=variant, kernel="python", **kwargs))


def assert_same_episodes(net: CompiledNetwork, weights: torch.Tensor, variant: str, *, max_steps: int = 300,
                         force_map: str = "logistic") -> None:
    """Trajectories, steps, fitness of both loops equal to the bit (P <= 7: torch's scalar exp path)."""
    compiled, python = tasks(variant, max_steps=max(max_steps, 100), force_map=force_map)
    for row in weights:
        a = compiled.trajectory(net, row, max_steps=max_steps)
        b = python.trajectory(net, row, max_steps=max_steps)
        np.testing.assert_array_equal(a, b)
    torch.testing.assert_close(compiled.evaluate(net, weights), python.evaluate(net, weights), rtol=0, atol=0)


@pytest.mark.parametrize("variant", VARIANTS)
@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_random_controllers_match_the_python_loop(variant: str, data: st.DataObject) -> None:
    genome = data.draw(pole_genomes(N_INPUTS[variant]))
    dtype = data.draw(st.sampled_from([torch.float64, torch.float32]))
    net = compile_genome(genome, dtype=dtype)
    base = torch.tensor(genome.weights, dtype=dtype)
    weights = torch.stack([base, base * data.draw(st.sampled_from([0.3, 3.0])), -base]).to(dtype)
    assert_same_episodes(net, weights, variant, max_steps=150,
                         force_map=data.draw(st.sampled_from(["logistic", "clip"])))


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_balancing_recurrent_controllers_match_step_for_step(dtype: torch.dtype) -> None:
    """The finite-difference LQR networks (recurrent jumpers for DPNV) and perturbed ones, 1000 steps."""
    for variant in ("double_pole", "double_pole_nv"):
        net, good = lqr_controller(PoleTask(variant=variant), dtype=dtype)
        rng = np.random.default_rng(7)
        noisy = good * torch.tensor(1 + 0.2 * rng.normal(size=(2, good.shape[1])), dtype=dtype)
        weights = torch.cat([good, noisy])
        assert_same_episodes(net, weights, variant, max_steps=1000)
        assert PoleTask(variant=variant, kernel="compiled").balanced_steps(net, good, max_steps=1000)[0] == 1000


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_trained_controller_matches_step_for_step(dtype: torch.dtype) -> None:
    net = compile_genome(TRAINED_DPNV, dtype=dtype)
    base = torch.tensor(TRAINED_DPNV.weights, dtype=dtype)
    rng = np.random.default_rng(11)
    weights = torch.cat([base[None], base * torch.tensor(1 + 0.05 * rng.normal(size=(2, len(base))), dtype=dtype)])
    assert_same_episodes(net, weights, "double_pole_nv", max_steps=1000)


SOME_STARTS = slice(None, None, 25)  # 25 of the 625 generalisation starts: the Python loop is slow on all of them
# 7 starts: fewer than 8 values per torch sigmoid call, so the Python loop takes libm's exp, as the kernel does
SEVEN_STARTS = slice(None, None, 90)


@pytest.mark.parametrize("which", ["lqr", "trained"])
def test_generalisation_starts_and_stop_below_agree(which: str) -> None:
    """The same steps and jiggle from each of 7 starts; with stop_below, the verdict on the count is kept."""
    compiled, python = tasks("double_pole_nv")
    if which == "lqr":
        net, weights = lqr_controller(compiled)
    else:
        net = compile_genome(TRAINED_DPNV)
        weights = torch.tensor(TRAINED_DPNV.weights, dtype=torch.float32)[None]
    starts = generalisation_starts()[SEVEN_STARTS]
    a, ja = compiled._run(net, weights, starts, 1000, track_jiggle=True)
    b, jb = python._run(net, weights, starts, 1000, track_jiggle=True)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(ja, jb)
    passed = int((a >= 1000).sum())
    assert 0 < passed < len(starts)
    for need in (passed, passed + 1):  # both may undercount once the verdict is settled
        got, _ = compiled._run(net, weights, starts, 1000, stop_below=need)
        assert (int((got >= 1000).sum()) >= need) == (passed >= need)


@pytest.mark.slow
def test_solve_check_agrees(monkeypatch: pytest.MonkeyPatch) -> None:
    """is_solved and report in both loops, on 25 generalisation starts of which 8 must pass."""
    monkeypatch.setattr(pole, "SOLVE_STEPS", 3000)
    monkeypatch.setattr(pole, "GENERALISATION_SOLVED", 8)
    monkeypatch.setattr(pole, "generalisation_starts", lambda: generalisation_starts()[SOME_STARTS])
    compiled, python = tasks("double_pole_nv")
    net, good = lqr_controller(compiled)
    static = good.clone()
    static[0, 7:] = 0  # no recurrent jumpers: no velocity estimate
    verdicts = [compiled.is_solved(net, w) for w in (good[0], static[0], torch.zeros_like(good[0]))]
    assert verdicts == [python.is_solved(net, w) for w in (good[0], static[0], torch.zeros_like(good[0]))]
    assert verdicts == [True, False, False]
    assert compiled.report(net, good[0]) == python.report(net, good[0])


@pytest.mark.slow
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_generalisation_scores_agree_on_all_625_starts(dtype: torch.dtype) -> None:
    """The Python loop's one batch of 625 (torch's vectorised exp and BLAS) and the compiled loop: same counts."""
    compiled, python = tasks("double_pole_nv")
    lqr, lqr_weights = lqr_controller(compiled, dtype=dtype)
    trained = compile_genome(TRAINED_DPNV, dtype=dtype)
    for net, w in ((lqr, lqr_weights[0]), (trained, torch.tensor(TRAINED_DPNV.weights, dtype=dtype))):
        a, _ = compiled._run(net, w[None], generalisation_starts(), 1000)
        b, _ = python._run(net, w[None], generalisation_starts(), 1000)
        np.testing.assert_array_equal(a, b)
        assert compiled.generalisation_score(net, w) == int((a >= 1000).sum()) >= 200


def test_the_independent_stack_machine_agrees() -> None:
    """tests/reference.py (the paper's stack machine, np.tanh) with cartpole_physics.simulate, by hand."""
    task = PoleTask(variant="double_pole_nv", kernel="compiled")
    net = compile_genome(TRAINED_DPNV, dtype=torch.float64)
    trajectory = task.trajectory(net, torch.tensor(TRAINED_DPNV.weights), max_steps=300)
    assert len(trajectory) == 301  # it balances
    state, previous = task.start(), None
    scales = np.array(task.variant.scales)
    for t in range(len(trajectory) - 1):
        y, previous = reference_step(TRAINED_DPNV, (state[list(task.variant.columns)] / scales)[None], previous)
        state = cp.simulate(state[None], np.array([10.0 * math.tanh(0.5 * y[0, 0])]))[0]
        np.testing.assert_allclose(trajectory[t + 1], state, rtol=1e-9, atol=1e-12)


def test_wide_batches_agree_to_rounding() -> None:
    """One tanh neuron, 16 candidates: torch's sigmoid runs on 16 contiguous values (its SLEEF exp), the kernel
    calls libm's exp. Same steps; the jiggle sums within rounding."""
    genome = Genome.from_genes(
        [{"kind": "neuron", "id": 0, "inputs": 4, "weight": 3.0, "activation": "tanh"},
         {"kind": "input", "input": 0, "weight": 0.5}, {"kind": "input", "input": 1, "weight": 20.0},
         {"kind": "input", "input": 2, "weight": 5.0}, {"kind": "input", "input": 3, "weight": 1.0}],
        n_inputs=4, n_outputs=1)
    net = compile_genome(genome, dtype=torch.float64)
    rng = np.random.default_rng(3)
    weights = torch.tensor(genome.weights) * torch.tensor(1 + 0.1 * rng.normal(size=(16, len(genome))))
    compiled, python = tasks("single_pole", max_steps=500)
    a, ja = compiled._run(net, weights, compiled.start()[None], 500, track_jiggle=True)
    b, jb = python._run(net, weights, python.start()[None], 500, track_jiggle=True)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(ja, jb, rtol=1e-13, atol=0)


def test_episodes_side_by_side_equal_episodes_one_at_a_time() -> None:
    """More episodes than lanes, ending at different steps: each lane's numbers as if run alone."""
    net, good = lqr_controller(PoleTask(variant="double_pole_nv"), dtype=torch.float64)
    rng = np.random.default_rng(5)
    n = pole_kernel.LANES + 9
    noise = np.linspace(0.0, 0.3, n)[:, None] * rng.normal(size=(n, good.shape[1]))
    weights = (good * torch.tensor(1 + noise)).numpy()
    task = PoleTask(variant="double_pole_nv", kernel="compiled")
    starts = generalisation_starts()[::200]
    steps, jiggle, _ = pole_kernel.run_episodes(net.layout(), weights, starts, task._spec, max_steps=400,
                                                track_jiggle=True)
    assert len(np.unique(steps)) > 5 and steps.max() == 400  # refills and early ends both happen
    for p in range(0, len(weights), 7):
        for b in range(len(starts)):
            alone, alone_jiggle, _ = pole_kernel.run_episodes(net.layout(), weights[p:p + 1], starts[b:b + 1],
                                                              task._spec, max_steps=400, track_jiggle=True)
            assert (alone[0, 0], alone_jiggle[0, 0]) == (steps[p, b], jiggle[p, b])


def test_layout_arrays_are_read_only_and_describe_the_network() -> None:
    net = compile_genome(TRAINED_DPNV)
    layout = net.layout()
    assert (layout.n_inputs, layout.n_outputs, layout.n_neurons) == (net.n_inputs, net.n_outputs, net.n_neurons)
    assert layout.levels.shape == (net.n_levels, 9) and len(layout.state_columns) == net.n_state == 1
    assert len(layout.slots) == len(layout.weight_scale) == net.n_weights
    assert sorted(set(layout.weight_scale.tolist())) == [1.0, 2.0]  # the tanh neuron's inputs are doubled
    for array in (layout.slots, layout.weight_scale, layout.levels, layout.state_columns, layout.output_columns):
        with pytest.raises(ValueError):
            array[0] = 0


def test_fallback_and_choice() -> None:
    auto = PoleTask(variant="double_pole")
    net, weights = lqr_controller(auto)
    assert auto.kernel == "auto" and auto.runs_compiled(net, weights)
    assert not PoleTask(variant="double_pole", kernel="python").runs_compiled(net, weights)
    half = compile_genome(TRAINED_DPNV, dtype=torch.bfloat16)
    dpnv = PoleTask(variant="double_pole_nv")
    assert not dpnv.runs_compiled(half, torch.zeros(1, 9, dtype=torch.bfloat16))
    pd = minimal(4, 1).with_weights([1.0, 0.5, 1.0, 20.0, 5.0])  # push towards the side the pole leans to
    batch = NetworkBatch.of([pd, pd.with_weights(np.zeros(5))])
    single = PoleTask(variant="single_pole")
    assert not single.runs_compiled(batch, batch.weights)  # not a CompiledNetwork: the Python loop
    assert single.balanced_steps(batch, batch.weights, max_steps=300).tolist()[0] == 300
    with pytest.raises(ValueError, match="kernel"):
        PoleTask(variant="double_pole", kernel="numba")
    with pytest.raises(ValueError, match="kernel='compiled'"):
        PoleTask(variant="double_pole_nv", kernel="compiled").runs_compiled(half, torch.zeros(1, 9, dtype=torch.bfloat16))


def test_without_numba_auto_runs_python(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(pole_kernel, "AVAILABLE", False)
    task = PoleTask(variant="double_pole")
    net, weights = lqr_controller(task)
    assert not task.runs_compiled(net, weights)
    assert int(task.balanced_steps(net, weights, max_steps=200)[0]) == 200
    with pytest.raises(ValueError, match="numba"):
        PoleTask(variant="double_pole", kernel="compiled")
