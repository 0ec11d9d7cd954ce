"""Structural selection: the doubling bound and the near-clone rule, by hand and over real runs."""

from __future__ import annotations

from collections import Counter

import pytest

from eant_torch.executors import SerialExecutor
from eant_torch.exploitation.cmaes import CMAES
from eant_torch.search.exploration import Reporter, Exploration
from eant_torch.genome.linear import minimal
from eant_torch.genome.mutation import StructuralMutation, add_forward_jumper
from eant_torch.search.selection import near_clones, select, structure_key
from eant_torch.tasks.regression import RegressionTask

TASK = RegressionTask.tanh_target(n_samples=48, n_inputs=3, n_outputs=2, seed=3)
BASE = minimal(3, 2)
OTHER = add_forward_jumper(minimal(3, 2), parent_gene=0, source_id=1)


class M:
    """A stand-in member: id, train fitness, genome."""

    def __init__(self, id: int, fitness: float, genome=BASE):
        self.id, self.fitness, self.genome = id, fitness, genome


def ids(members) -> list[int]:
    return [m.id for m in members]


def test_structure_ignores_weights_and_sees_every_structural_change() -> None:
    assert structure_key(BASE) == structure_key(BASE.with_weights([0.3] * len(BASE)))
    assert structure_key(BASE) != structure_key(OTHER)
    assert structure_key(BASE) != structure_key(minimal(3, 2, activation="tanh"))


def test_near_clones_need_the_same_structure_and_the_same_fitness() -> None:
    assert near_clones(M(0, -0.215478671), M(1, -0.215478672))
    assert not near_clones(M(0, -0.2154), M(1, -0.2155))
    assert not near_clones(M(0, -0.215478671), M(1, -0.215478671, OTHER))
    assert near_clones(M(0, 0.0), M(1, 0.0))


def test_a_lone_structure_at_most_doubles() -> None:
    parent = M(0, -0.5)
    results = [M(1, -0.4), M(2, -0.3)]  # an unchanged copy's two results
    assert ids(select([parent], results, size=10)) == [2, 1]
    assert ids(select([parent], results, size=10, rule="legacy")) == [2, 1, 0]


def test_near_clones_are_kept_once_and_the_place_goes_to_the_next() -> None:
    previous = [M(0, -0.5), M(6, -0.7), M(1, -0.6, OTHER)]
    newborn = [M(2, -0.1), M(3, -0.1 * (1 + 1e-8)), M(4, -0.2, OTHER), M(5, -0.55)]
    assert ids(select(previous, newborn, size=4)) == [2, 4, 0, 5]
    assert ids(select(previous, newborn, size=4, rule="legacy")) == [2, 3, 4, 0]
    assert ids(select(previous, newborn, size=4, clone_tolerance=0.0)) == [2, 3, 4, 0]


def test_a_solver_stays_even_when_its_structure_is_full() -> None:
    solver = M(3, -0.9)
    chosen = select([M(0, -0.5)], [M(1, -0.1), M(2, -0.2), solver], size=5, first=solver)
    assert ids(chosen) == [1, 3]


def test_unknown_rule_is_refused() -> None:
    with pytest.raises(ValueError, match="selection must be one of paper, legacy"):
        select([], [], size=2, rule="best")


class Recorder(Reporter):
    """Each complete generation's population."""

    def __init__(self) -> None:
        self.populations = []

    def on_generation_end(self, state, newborn) -> None:
        self.populations.append(list(state.population))


def run(*, selection: str, p_structural: float, generations: int = 4, population: int = 12):
    recorder = Recorder()
    exploration = Exploration(
        task=TASK, exploiter=CMAES(max_generations=12), executor=SerialExecutor(), seed=11,
        population=population, structural_mutation_probability=p_structural, selection=selection,
        mutation=StructuralMutation(p_add_subnetwork=1.0, p_add_forward=1.0, p_remove_forward=0.5,
                                    input_fraction=0.5),
        reporters=[recorder],
    )
    state = exploration.run(generations)
    return state, recorder.populations


def doubling_violations(populations) -> list[tuple[int, int, int]]:
    """(generation, members before, members after) wherever a structure more than doubled."""
    bad = []
    for g in range(1, len(populations)):
        before = Counter(structure_key(m.genome) for m in populations[g - 1])
        after = Counter(structure_key(m.genome) for m in populations[g])
        bad += [(g, before[k], n) for k, n in after.items() if n > 2 * max(before[k], 1)]
    return bad


def clone_pairs(populations) -> list[tuple[int, int, int]]:
    return [(g, a.id, b.id) for g, population in enumerate(populations)
            for i, a in enumerate(population) for b in population[i + 1:] if near_clones(a, b)]


@pytest.mark.parametrize("p_structural", [0.0, 0.5])
def test_over_a_run_no_structure_more_than_doubles_and_no_two_members_are_near_clones(p_structural) -> None:
    state, populations = run(selection="paper", p_structural=p_structural)
    assert len(populations) == 5
    assert doubling_violations(populations) == []
    assert clone_pairs(populations) == []
    best = [p[0].fitness for p in populations]
    assert all(b >= a for a, b in zip(best, best[1:]))
    if p_structural == 0.0:  # one structure, re-optimised: it may double every generation, and does fill up
        counts = [len(p) for p in populations]
        assert all(n <= 2 ** (g + 1) for g, n in enumerate(counts)), counts
        assert counts[-1] > counts[0]
    else:
        assert len({structure_key(m.genome) for m in state.population}) > 1


def test_the_legacy_rule_lets_one_structure_triple_and_keeps_near_clones() -> None:
    _, populations = run(selection="legacy", p_structural=0.0, generations=2)
    assert doubling_violations(populations), [len(p) for p in populations]
    assert clone_pairs(populations)


def test_exploration_refuses_a_bad_rule_or_tolerance() -> None:
    base = dict(task=TASK, exploiter=CMAES(max_generations=2), executor=SerialExecutor(), seed=0,
                mutation=StructuralMutation(p_add_subnetwork=1.0, p_add_forward=0.0, p_remove_forward=0.0))
    with pytest.raises(ValueError, match="selection must be one of paper, legacy"):
        Exploration(**base, selection="tournament")
    for bad in (-0.1, 1.0, True):
        with pytest.raises(ValueError, match="clone_tolerance"):
            Exploration(**base, clone_tolerance=bad)
