"""The exploration loop on a small regression task: selection, records, RNG rules, checkpoints."""

from __future__ import annotations

import json

import pytest

from eant_torch.run.checkpoint import CheckpointError, check_fingerprint, load_checkpoint, save_checkpoint
from eant_torch.genome.crossover import crossover
from eant_torch.executors import SerialExecutor
from eant_torch.exploitation.cmaes import CMAES
from eant_torch.exploitation.es import EvolutionStrategy
from eant_torch.search.exploration import Exploration, ExplorationError, ExplorationState, evaluate_genome
from eant_torch.genome.mutation import StructuralMutation
from eant_torch.tasks.regression import RegressionTask

TASK = RegressionTask.tanh_target(n_samples=64, n_inputs=3, n_outputs=2, seed=1)
TEST = RegressionTask.tanh_target(n_samples=64, n_inputs=3, n_outputs=2, seed=2)  # other cases and targets: a train/test mix-up fails


def exploration(**overrides) -> Exploration:
    options = dict(
        task=TASK, test_task=TEST, exploiter=CMAES(max_generations=15), executor=SerialExecutor(), seed=7,
        population=4, mutation=StructuralMutation(p_add_subnetwork=1.0, p_add_forward=1.0, p_remove_forward=0.5,
                                                  input_fraction=0.5),
    )
    options.update(overrides)
    return Exploration(**options)


def stable(history):
    return [{k: v for k, v in row.items() if k not in ("wall_seconds", "fevals_per_second")} for row in history]


def test_best_never_gets_worse_and_population_is_capped() -> None:
    state = exploration().run(3)
    best = [row["best_train"] for row in state.history]
    assert [row["generation"] for row in state.history] == [0, 1, 2, 3]
    assert all(b >= a for a, b in zip(best, best[1:]))
    assert len(state.population) == 4
    fitness = [m.fitness for m in state.population]
    assert fitness == sorted(fitness, reverse=True)
    # fevals count every optimisation run, also the third CMA-ES run whose result is not kept
    assert state.history[-1]["fevals"] > sum(r["fevals"] for r in state.lineage)


def test_every_member_is_recorded_with_lineage_and_test_fitness() -> None:
    state = exploration().run(2)
    ids = [r["id"] for r in state.lineage]
    assert ids == list(range(len(ids)))
    assert state.lineage[0]["parent"] is None and state.lineage[0]["origin"] == "minimal"
    for record in state.lineage[1:]:
        if record["born"] > 0:
            assert record["parent"] in ids[: record["id"]]
    assert all(r["test_fitness"] is not None for r in state.lineage)
    for member in state.population:  # scored on the test task, not the training task
        assert member.test_fitness == evaluate_genome(TEST, member.genome) != evaluate_genome(TASK, member.genome)
    grown = [r for r in state.lineage if r["origin"].startswith("add")]
    assert grown, "no structural mutation happened"
    assert all(r["weights"] >= 6 for r in state.lineage)


def test_same_seed_same_run_other_seed_other_run() -> None:
    a, b, c = exploration().run(2), exploration().run(2), exploration(seed=8).run(2)
    assert stable(a.history) == stable(b.history)
    assert a.best.genome == b.best.genome
    assert stable(a.history) != stable(c.history)


def test_resuming_from_a_saved_state_gives_the_same_run(tmp_path) -> None:
    whole = exploration().run(3)
    partial = exploration().run(1)
    save_checkpoint(tmp_path, partial, fingerprint={"seed": 7})
    state, fingerprint = load_checkpoint(tmp_path)
    assert fingerprint == {"seed": 7}
    resumed = exploration().run(3, state)
    assert stable(resumed.history) == stable(whole.history)
    assert resumed.best.genome == whole.best.genome
    assert json.dumps(ExplorationState.from_dict(whole.to_dict()).to_dict()) == json.dumps(whole.to_dict())


def test_checkpoint_problems_are_named(tmp_path) -> None:
    assert load_checkpoint(tmp_path) is None
    (tmp_path / "checkpoint.json").write_text("{broken")
    with pytest.raises(CheckpointError, match="corrupt checkpoint"):
        load_checkpoint(tmp_path)
    (tmp_path / "checkpoint.json").write_text('{"format": "eant-checkpoint/1", "state": {"generation": 1}}')
    with pytest.raises(CheckpointError, match="corrupt checkpoint"):
        load_checkpoint(tmp_path)
    with pytest.raises(CheckpointError, match="seed: was 1, now 2"):
        check_fingerprint(tmp_path, {"seed": 1}, {"seed": 2})


def test_an_option_added_after_the_run_started_is_no_change_at_its_default(tmp_path) -> None:
    target = "eant_torch.exploitation.cmaes.CMAES"
    saved = {"seed": 0, "exploitation": {"_target_": target, "sigma0": 0.5}}
    check_fingerprint(tmp_path, saved, {"seed": 0, "exploitation": {"_target_": target, "sigma0": 0.5,
                                                                     "count_start": True}})
    with pytest.raises(CheckpointError, match="count_start"):  # the new option set otherwise: a change
        check_fingerprint(tmp_path, saved, {"seed": 0, "exploitation": {"_target_": target, "sigma0": 0.5,
                                                                         "count_start": False}})
    with pytest.raises(CheckpointError, match="sigma0"):  # an old key that changed is still refused
        check_fingerprint(tmp_path, saved, {"seed": 0, "exploitation": {"_target_": target, "sigma0": 0.3}})
    check_fingerprint(tmp_path, saved, {**saved, "halving": None})  # a new top-level key at null: no change
    with pytest.raises(CheckpointError, match="halving"):
        check_fingerprint(tmp_path, saved, {**saved, "halving": {"rung": 50, "eta": 2}})


def test_es_exploitation_and_crossover_run() -> None:
    state = exploration(exploiter=EvolutionStrategy(max_generations=3), crossover=crossover,
                        crossover_probability=1.0).run(2)
    assert any("crossover" in r["origin"] for r in state.lineage)
    assert state.history[-1]["best_train"] >= state.history[0]["best_train"]


class Exploding:
    name, keep = "exploding", 1

    def n_runs(self, *, boost: bool = False) -> int:
        return 1

    def needs_boost(self, stats) -> bool:
        return False

    def planned_generations(self) -> None:
        return None

    def run_batch(self, genome, task, seeds, *, boost=False, progress=None, max_fevals=None):
        raise FloatingPointError("the optimiser diverged")


def test_a_failing_job_names_the_individual() -> None:
    with pytest.raises(ExplorationError, match="generation 0: exploitation of the minimal network .*diverged"):
        exploration(exploiter=Exploding()).run(1)


def test_bad_arguments_are_refused() -> None:
    with pytest.raises(ValueError, match="population"):
        exploration(population=0)
    with pytest.raises(ValueError, match="structural_mutation_probability"):
        exploration(structural_mutation_probability=2.0)
    with pytest.raises(ValueError, match="crossover operator"):
        exploration(crossover_probability=0.5)
    with pytest.raises(ValueError, match="offspring"):
        exploration(offspring=0)


def test_offspring_fills_a_generation_from_the_members_in_rank_order() -> None:
    state = exploration(offspring=3, exploiter=CMAES(max_generations=15, runs=1, keep=1, backend="eigen")).run(2)
    first = [r for r in state.lineage if r["born"] == 1]
    assert [r["parent"] for r in first] == [0, 0, 0]  # the minimal network is the only member
    assert len({r["fitness"] for r in first}) == 3  # each with its own mutation and seeds
    ranked = sorted((r for r in state.lineage if r["born"] <= 1), key=lambda r: (-r["fitness"], r["id"]))
    second = [r["parent"] for r in state.lineage if r["born"] == 2]
    assert second == [r["id"] for r in ranked[:3]]
    # without the option, every member makes one offspring
    plain = exploration(exploiter=CMAES(max_generations=15, runs=1, keep=1)).run(1)
    assert [r["parent"] for r in plain.lineage if r["born"] == 1] == [0]


def test_seeds_depend_only_on_the_place_in_the_run() -> None:
    e = exploration()
    a = e._seeds(3, 2, False)
    b = exploration()._seeds(3, 2, False)
    assert [s.generate_state(2).tolist() for s in a] == [s.generate_state(2).tolist() for s in b]
    assert len({tuple(s.generate_state(2)) for s in a + e._seeds(3, 1, False)}) == 2 * len(a)


def test_a_validation_task_chooses_the_champion_and_its_evaluations_count() -> None:
    validation = RegressionTask.tanh_target(n_samples=64, n_inputs=3, n_outputs=2, seed=3)
    plain = exploration(exploiter=CMAES(max_generations=15, runs=1, keep=1)).run(2)
    state = exploration(exploiter=CMAES(max_generations=15, runs=1, keep=1), validation_task=validation).run(2)
    assert stable(state.history) != stable(plain.history)  # the rows gain the validated champion
    assert [m.fitness for m in state.population] == [m.fitness for m in plain.population]  # the search is the same
    for member in state.population:
        assert member.validation_fitness == evaluate_genome(validation, member.genome)
    assert state.champion.validation_fitness == max(m.validation_fitness for m in state.population)
    assert plain.champion is plain.best and all(m.validation_fitness is None for m in plain.population)
    # one evaluation per member on the validation split, counted in the run's evaluations
    assert state.fevals == plain.fevals + len(state.lineage)
    last = state.history[-1]
    assert last["champion_id"] == state.champion.id and last["champion_test"] == state.champion.test_fitness
    assert last["champion_validation"] == state.champion.validation_fitness
    assert all(r["validation_fitness"] is not None for r in state.lineage)
    again = ExplorationState.from_dict(json.loads(json.dumps(state.to_dict())))
    assert again.champion.id == state.champion.id
