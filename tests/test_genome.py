"""The linear genome: the paper's Figure 4, JSON round trips, minimal(), and every refusal."""

from __future__ import annotations

import copy
import json
import math
import re

import numpy as np
import pytest
from hypothesis import given
from strategies import FIGURE4, FIGURE4_RENDER, genomes, random_genome

from eant_torch.genome.linear import (
    INPUT,
    JUMPER_FORWARD,
    JUMPER_RECURRENT,
    NEURON,
    Genome,
    GenomeError,
    minimal,
)


@pytest.fixture
def figure4() -> Genome:
    return Genome.from_dict(FIGURE4)


def figure4_genes() -> list[dict]:
    return copy.deepcopy(FIGURE4["genes"])


# ------------------------------------------------------------------ Figure 4
def test_figure4_loads_with_its_integer_values(figure4: Genome) -> None:
    assert len(figure4) == 11 and figure4.n_inputs == 2 and figure4.n_outputs == 1
    assert figure4.integer_values().tolist() == [-1, -1, -1, 1, 1, 1, -3, 1, 1, 1, 1]
    assert figure4.integer_values().sum() == figure4.n_outputs
    np.testing.assert_array_equal(figure4.weights, [0.6, 0.8, 0.9, 0.1, 0.4, 0.5, 0.2, 0.3, 0.7, 0.8, 0.2])
    assert figure4.kind.tolist() == [NEURON] * 3 + [INPUT] * 3 + [NEURON, JUMPER_FORWARD, INPUT, INPUT, JUMPER_RECURRENT]
    assert figure4.n_hidden == 3 and figure4.n_jumpers == 2 and figure4.has_recurrence


def test_figure4_render(figure4: Genome) -> None:
    assert figure4.render(["x", "y"]) == FIGURE4_RENDER
    assert figure4.render() == "N0 N1 N3 I0 I1 I1 N2 JF3 I0 I1 JR0"
    assert figure4.render(["x", "y"], weights=True).split()[0] == "N0:0.6"


def test_figure4_subnetworks(figure4: Genome) -> None:
    # The shaded sub-network of Figure 4 is N1's: N1 N3 Ix Iy Iy.
    assert figure4.subnetwork(1) == slice(1, 6)
    assert figure4.subnetwork(6) == slice(6, 11)
    assert figure4.subnetwork(2) == slice(2, 5)
    assert figure4.subnetwork(0) == slice(0, 11)
    values = figure4.integer_values()
    for i in np.flatnonzero(figure4.kind == NEURON):
        sub = figure4.subnetwork(int(i))
        assert values[sub].sum() == 1
        assert all(values[sub.start : j].sum() != 1 for j in range(sub.start + 1, sub.stop))
    with pytest.raises(GenomeError, match="gene 3"):
        figure4.subnetwork(3)
    with pytest.raises(IndexError):
        figure4.subnetwork(11)


def test_figure4_structure_queries(figure4: Genome) -> None:
    assert figure4.output_genes().tolist() == [0]
    assert figure4.parents().tolist() == [-1, 0, 1, 2, 2, 1, 0, 6, 6, 6, 6]
    assert figure4.neuron_index() == {0: 0, 1: 1, 3: 2, 2: 6}


@given(genomes())
def test_every_subnetwork_sums_to_one(genome: Genome) -> None:
    values = genome.integer_values()
    assert values.sum() == genome.n_outputs
    for i in np.flatnonzero(genome.kind == NEURON):
        assert values[genome.subnetwork(int(i))].sum() == 1
    starts = genome.output_genes()
    assert len(starts) == genome.n_outputs and all(genome.kind[starts] == NEURON)


# ------------------------------------------------------------------ JSON
@given(genomes())
def test_json_round_trip_is_exact(genome: Genome) -> None:
    data = genome.to_dict()
    assert Genome.from_dict(json.loads(json.dumps(data))) == genome
    assert Genome.from_dict(data).to_dict() == data


def test_save_load_round_trip(tmp_path, figure4: Genome) -> None:
    rng = np.random.default_rng(7)
    for i, genome in enumerate([figure4, minimal(10, 3)] + [random_genome(rng) for _ in range(20)]):
        path = tmp_path / f"g{i}.json"
        genome.save(path, fitness=1.5)
        loaded = Genome.load(path)
        assert loaded == genome
        np.testing.assert_array_equal(loaded.weights, genome.weights)
        assert json.loads(path.read_text())["fitness"] == 1.5
    assert not list(tmp_path.glob("*.tmp"))


def test_step_sizes_and_unknown_keys_round_trip() -> None:
    data = copy.deepcopy(FIGURE4)
    data["provenance"] = {"parent": 3}
    data["genes"][4]["step_size"] = 0.25
    data["genes"][4]["note"] = "ignored"
    genome = Genome.from_dict(data)
    assert genome.step_sizes is not None and genome.step_sizes[4] == 0.25
    assert math.isnan(genome.step_sizes[0])
    again = Genome.from_dict(json.loads(json.dumps(genome.to_dict())))
    assert again == genome and "step_size" not in again.to_dict()["genes"][0]


def test_minimal_10_3() -> None:
    genome = minimal(10, 3)
    assert len(genome) == 33 and genome.n_inputs == 10 and genome.n_outputs == 3
    assert genome.output_genes().tolist() == [0, 11, 22]
    assert genome.integer_values().tolist() == ([-9] + [1] * 10) * 3
    assert genome.render().split()[:3] == ["N0", "I0", "I1"]
    assert genome.ref[genome.output_genes()].tolist() == [0, 1, 2]
    assert genome.n_hidden == 0 and genome.n_jumpers == 0 and not genome.has_recurrence
    np.testing.assert_array_equal(genome.weights[genome.output_genes()], 1.0)
    np.testing.assert_array_equal(genome.weights[genome.kind == INPUT], 0.0)
    assert minimal(4, 2, activation="tanh", weight=0.5).weights[1] == 0.5
    with pytest.raises(GenomeError, match="activation"):
        minimal(2, 1, activation="relu")


def test_genome_is_immutable_and_with_weights_validates(figure4: Genome) -> None:
    with pytest.raises(ValueError):
        figure4.weights[0] = 1.0
    changed = figure4.with_weights(np.arange(11.0))
    assert changed.weights[3] == 3.0 and figure4.weights[3] == 0.1
    with pytest.raises(GenomeError, match=r"shape \(11,\)"):
        figure4.with_weights(np.zeros(10))


# ------------------------------------------------------------------ refusals
def _with(change) -> dict:
    data = copy.deepcopy(FIGURE4)
    change(data)
    return data


def _set(index: int, **fields):
    return lambda data: data["genes"][index].update(fields)


INVALID = {
    # name: (how to damage Figure 4, gene index named in the message, words in the message)
    "sum_too_large": (_set(6, inputs=3), 10, "sum to 2"),
    "sum_too_small_extra_output_declared": (lambda d: d.update(n_outputs=2), 10, "sum to 1"),
    "subnetwork_incomplete": (_set(6, inputs=5), 6, "only 4 genes follow it (sub-network incomplete)"),
    "subnetwork_incomplete_within": (_set(1, inputs=3), 0, "incomplete"),
    "negative_arity": (_set(2, inputs=-1), 2, "inputs >= 0"),
    "unknown_kind": (_set(4, kind="synapse"), 4, "unknown gene kind"),
    "unknown_activation": (_set(1, activation="relu"), 1, "unknown activation"),
    "forward_jumper_to_missing_neuron": (_set(7, source=9), 7, "missing neuron 9"),
    "recurrent_jumper_to_missing_neuron": (_set(10, source=5), 10, "missing neuron 5"),
    "forward_jumper_cycle": (_set(7, source=0), 7, "cycle"),
    "forward_jumper_to_itself": (_set(7, source=2), 7, "cycle"),
    "input_index_out_of_range": (_set(8, input=2), 8, "out of range"),
    "negative_input_index": (_set(3, input=-1), 3, "out of range"),
    "nan_weight": (_set(5, weight=float("nan")), 5, "not finite"),
    "inf_weight": (_set(9, weight=float("inf")), 9, "not finite"),
    "minus_inf_weight": (_set(0, weight=float("-inf")), 0, "not finite"),
    "duplicate_neuron_id": (_set(6, id=1), 6, "already used by gene 1"),
    "missing_field": (lambda d: d["genes"][3].pop("input"), 3, "lacks 'input'"),
    "non_integer_arity": (_set(1, inputs=2.0), 1, "integer"),
    "id_beyond_int64": (_set(0, id=2**63), 0, "'id' is out of range"),
    "input_beyond_int64": (_set(3, input=2**63), 3, "'input' is out of range"),
    "source_beyond_int64": (_set(7, source=2**64), 7, "'source' is out of range"),
    "arity_beyond_int64": (_set(1, inputs=2**63), 1, "'inputs' is out of range"),
    "arity_beyond_the_genome": (_set(0, inputs=2**62), 0, "only 10 genes follow it"),
    "arity_sum_wraps_int64": (lambda d: [d["genes"][i].update(inputs=2**62) for i in (0, 1, 2, 6)], 0,
                              "genes follow it"),
    "kind_as_list": (_set(4, kind=["input"]), 4, "unknown gene kind ['input']"),
    "activation_as_list": (_set(1, activation=["tanh"]), 1, "unknown activation ['tanh']"),
    "missing_activation": (lambda d: d["genes"][1].pop("activation"), 1, "neuron gene lacks 'activation'"),
    "misspelled_activation": (lambda d: d["genes"][2].update(activaton=d["genes"][2].pop("activation")), 2,
                              "lacks 'activation' (is 'activaton' a misspelling?)"),
    "weight_beyond_float32": (_set(5, weight=1e39), 5, "beyond the float32 range"),
    "weight_beyond_float64": (_set(5, weight=10**400), 5, "'weight' is too large for a float64"),
}


@pytest.mark.parametrize("name", sorted(INVALID))
def test_invalid_genomes_are_refused_naming_the_gene(name: str) -> None:
    change, gene, words = INVALID[name]
    with pytest.raises(GenomeError, match=re.escape(f"gene {gene}:")) as info:
        Genome.from_dict(_with(change))
    assert words in str(info.value)
    assert info.value.gene == gene
    assert isinstance(info.value, ValueError)


def test_top_level_gene_must_be_a_neuron() -> None:
    genes = [{"kind": "input", "input": 0, "weight": 1.0}]
    with pytest.raises(GenomeError, match="gene 0: top-level gene is a input"):
        Genome.from_genes(genes, n_inputs=1, n_outputs=1)
    genes = figure4_genes()[:6] + [{"kind": "jumper_recurrent", "source": 1, "weight": 1.0}]
    genes[0]["inputs"] = 1  # N0 N1 N3 Ix Iy Iy | JR1: the jumper sits at the top level
    with pytest.raises(GenomeError, match="gene 6: top-level gene is a jumper_recurrent"):
        Genome.from_genes(genes, n_inputs=2, n_outputs=2)


def test_forward_jumper_onto_its_own_neuron_is_a_cycle() -> None:
    genes = [{"kind": "neuron", "id": 4, "inputs": 1, "weight": 1.0, "activation": "linear"},
             {"kind": "jumper_forward", "source": 4, "weight": 1.0}]
    with pytest.raises(GenomeError, match="gene 1: forward jumper to neuron 4 makes a cycle"):
        Genome.from_genes(genes, n_inputs=1, n_outputs=1)
    genes[1]["kind"] = "jumper_recurrent"  # a recurrent self-loop is fine
    assert Genome.from_genes(genes, n_inputs=1, n_outputs=1).has_recurrence


def test_invalid_arrays_are_refused_naming_the_gene(figure4: Genome) -> None:
    kind = figure4.kind.copy(); kind[5] = 7
    with pytest.raises(GenomeError, match="gene 5: unknown gene kind code 7"):
        figure4.replace(kind=kind)
    act = figure4.activation.copy(); act[6] = 9
    with pytest.raises(GenomeError, match="gene 6: unknown activation code 9"):
        figure4.replace(activation=act)
    arity = figure4.arity.copy(); arity[3] = 1
    with pytest.raises(GenomeError, match="gene 3: only neuron genes have inputs"):
        figure4.replace(arity=arity)


def test_wrong_format_tag_is_refused() -> None:
    for tag in ("eant-genome/2", None):
        data = copy.deepcopy(FIGURE4)
        data["format"] = tag
        with pytest.raises(GenomeError, match="format must be 'eant-genome/1'"):
            Genome.from_dict(data)
    with pytest.raises(GenomeError, match="JSON object"):
        Genome.from_dict([FIGURE4])


def test_damaged_json_file_is_refused(tmp_path) -> None:
    good = json.dumps(FIGURE4)
    truncated = tmp_path / "truncated.json"
    truncated.write_text(good[: len(good) // 2])
    with pytest.raises(GenomeError, match="truncated.json: not valid JSON"):
        Genome.load(truncated)
    garbage = tmp_path / "garbage.json"
    garbage.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe")
    with pytest.raises(GenomeError, match="garbage.json"):
        Genome.load(garbage)
    bad_gene = tmp_path / "bad_gene.json"
    bad_gene.write_text(json.dumps(_with(_set(8, input=5))))
    with pytest.raises(GenomeError, match="bad_gene.json: gene 8: input index 5 out of range"):
        Genome.load(bad_gene)


@pytest.mark.parametrize(("key", "value"), [("n_inputs", 10**30), ("n_inputs", -1), ("n_outputs", 2**63),
                                            ("n_inputs", True)])
def test_sizes_out_of_range_are_refused_naming_the_key(key: str, value: int) -> None:
    data = copy.deepcopy(FIGURE4)
    data[key] = value
    with pytest.raises(GenomeError, match=f"^{key} must be"):
        Genome.from_dict(data)


def test_deeply_nested_json_is_a_genome_error(tmp_path) -> None:
    path = tmp_path / "deep.json"
    path.write_text('{"format": "eant-genome/1", "genes": ' + "[" * 100_000 + "]" * 100_000 + "}")
    with pytest.raises(GenomeError, match="deep.json: not valid JSON \\(nested too deeply\\)"):
        Genome.load(path)


def test_arrays_that_do_not_fit_their_dtype_are_refused(figure4: Genome) -> None:
    ref = figure4.ref.tolist()
    ref[0] = 2**64
    with pytest.raises(GenomeError, match="array 'ref' does not fit int64"):
        figure4.replace(ref=ref)


# ------------------------------------------------------------------ the dependency graph
def test_figure4_dependencies_levels_and_closure(figure4: Genome) -> None:
    reader, read, via = figure4.dependencies()
    assert list(zip(reader.tolist(), read.tolist(), via.tolist())) == [(0, 1, 1), (1, 2, 2), (0, 6, 6), (6, 2, 7)]
    assert figure4.levels.tolist() == [2, 1, 0, -1, -1, -1, 1, -1, -1, -1, -1]  # N0 N1 N3 . . . N2 (reads JF3)
    # neurons in gene order: N0 N1 N3 N2; N0 depends on all, N1 and N2 on N3
    assert figure4.dependency_closure().astype(int).tolist() == [[0, 1, 1, 1], [0, 0, 1, 0], [0, 0, 0, 0],
                                                                  [0, 0, 1, 0]]


@given(genomes())
def test_levels_and_closure_follow_the_dependencies(genome: Genome) -> None:
    reader, read, _ = genome.dependencies()
    neurons = np.flatnonzero(genome.kind == NEURON)
    for g in neurons:
        reads = read[reader == g]
        assert genome.levels[g] == 1 + max((genome.levels[d] for d in reads), default=-1)
    position = {int(g): k for k, g in enumerate(neurons)}
    direct = np.zeros((len(neurons), len(neurons)), dtype=bool)
    for r, d in zip(reader, read):
        direct[position[int(r)], position[int(d)]] = True
    closure = direct.copy()
    for _ in range(len(neurons)):  # transitive closure by repeated squaring of reachability
        closure |= (closure.astype(int) @ closure.astype(int)) > 0
    assert np.array_equal(genome.dependency_closure(), closure)
