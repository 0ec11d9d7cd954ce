"""Fuzzing the file readers: a damaged genome file is a GenomeError, a damaged checkpoint a CheckpointError.

Each example takes a valid file, changes one place in its JSON tree (a value
replaced by a hostile one, a key or list item removed or duplicated) or its
bytes, and loads it. The only acceptable outcomes are a valid object (a
genome that also compiles and runs) or the reader's own ``ValueError``
subclass; anything else (OverflowError, TypeError, IndexError,
RecursionError, ...) fails the test.

The quick suite runs each test for the ``ci`` profile's examples; ``make
fuzz`` runs ``HYPOTHESIS_PROFILE=fuzz`` with ``EANT_FUZZ_GENOMES`` and
``EANT_FUZZ_CHECKPOINTS`` examples (10,000 and 2,000). Each escape such a
run found is an ``@example`` below.
"""

from __future__ import annotations

import copy
import json
import math
import os
from pathlib import Path
from typing import Any

import pytest
import torch
from hypothesis import example, given, settings
from hypothesis import strategies as st
from strategies import FIGURE4, genomes

from eant_torch.run.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from eant_torch.search.exploration import ExplorationState, Member
from eant_torch.genome.linear import Genome, GenomeError, minimal
from eant_torch.genome.compiler import compile_genome

HUGE = "__an integer literal of 5,000 digits__"  # json.dumps cannot write one: _dump puts it in
HUGE_LITERAL = "9" * 5000  # beyond Python's 4,300-digit limit of int(str)


def _examples(variable: str) -> settings:
    """The profile's number of examples, or the count in the environment variable (``make fuzz``)."""
    count = os.environ.get(variable)
    return settings(max_examples=int(count)) if count else settings()


HOSTILE = st.one_of(
    st.just(HUGE),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.sampled_from([0, 1, -1, 2**31, 2**53 + 1, 2**62, 2**63 - 1, 2**63, 2**64, 10**30, 10**400]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([1e39, -1e39, 3.5e38, 0.5, -0.0]),
    st.booleans(),
    st.none(),
    st.text(max_size=8),
    st.sampled_from(["neuron", "input", "jumper_forward", "jumper_recurrent", "tanh", "sigmoid", "linear",
                     "eant-genome/1", "eant-checkpoint/1"]),
    st.lists(st.integers(-3, 3), max_size=3),
    st.dictionaries(st.sampled_from(["kind", "id", "weight"]), st.integers(-3, 3), max_size=2),
)


def _places(tree: Any, path: tuple = ()) -> list[tuple]:
    """Every path into a JSON tree (the root excluded)."""
    found = []
    items = tree.items() if isinstance(tree, dict) else enumerate(tree) if isinstance(tree, list) else ()
    for key, child in items:
        found.append((*path, key))
        found.extend(_places(child, (*path, key)))
    return found


@st.composite
def damaged(draw: st.DrawFn, tree: Any) -> Any:
    """``tree`` (a JSON object) with one place replaced, removed, duplicated or given a new key."""
    tree = copy.deepcopy(tree)
    path = draw(st.sampled_from(_places(tree)))
    *head, last = path
    container = tree
    for key in head:
        container = container[key]
    action = draw(st.sampled_from(["replace", "replace", "remove", "duplicate", "add"]))
    if action == "replace":
        container[last] = draw(HOSTILE)
    elif action == "remove":
        del container[last]
    elif action == "duplicate" and isinstance(container, list):
        container.insert(last, copy.deepcopy(container[last]))
    elif isinstance(container, dict):
        container[draw(st.sampled_from(["activaton", "inputs", "kind", "step_size", "extra"]))] = draw(HOSTILE)
    return tree


def _dump(tree: Any) -> str:
    # NaN and inf are written as JSON's NaN / Infinity tokens, as Python reads them
    return json.dumps(tree).replace(json.dumps(HUGE), HUGE_LITERAL)


@st.composite
def damaged_genome_text(draw: st.DrawFn) -> str:
    source = draw(st.one_of(st.just(FIGURE4), genomes().map(lambda g: g.to_dict())))
    if draw(st.booleans()):
        return _dump(draw(damaged(source)))
    text = _dump(source)
    cut = draw(st.integers(0, len(text)))
    return text[:cut] + draw(st.text(max_size=4)) + text[cut + draw(st.integers(0, 3)):]


@_examples("EANT_FUZZ_GENOMES")
@given(text=damaged_genome_text())
@example(text=_dump({**FIGURE4, "n_inputs": HUGE}))  # ValueError "Exceeds the limit (4300 digits)" in the parser
@example(text=_dump({**FIGURE4, "n_outputs": 10**400}))
@example(text=_dump({**FIGURE4, "genes": [{**FIGURE4["genes"][0], "weight": HUGE}, *FIGURE4["genes"][1:]]}))
@example(text=_dump({**FIGURE4, "genes": [{**FIGURE4["genes"][0], "id": 10**400}, *FIGURE4["genes"][1:]]}))
def test_damaged_genome_file_loads_or_is_a_genome_error(tmp_path_factory, text: str) -> None:
    path = tmp_path_factory.mktemp("genome") / "best.json"
    path.write_text(text, encoding="utf-8", errors="surrogatepass")
    try:
        genome = Genome.load(path)
    except GenomeError as error:
        assert str(error).startswith(str(path)), error
        return
    net = compile_genome(genome)
    assert bool(torch.isfinite(net.genome_weights).all())  # float32 holds every weight a genome may have
    assert net(torch.zeros(2, genome.n_inputs)).shape == (2, genome.n_outputs)


def _valid_payload(tmp: Path) -> dict[str, Any]:
    members = [Member(id=i, genome=minimal(2, 1), fitness=-0.5 - i, test_fitness=None if i else -0.6,
                      parent=None if i == 0 else 0, born=i, origin="minimal", fevals=10,
                      stats={"stop": "max_generations"}) for i in range(2)]
    state = ExplorationState(generation=1, population=members, next_member_id=2, next_neuron_id=1, fevals=20,
                             wall_seconds=1.5, history=[{"generation": 0}, {"generation": 1}],
                             lineage=[m.record() for m in members], solved_by=1, fevals_at_solve=15)
    save_checkpoint(tmp, state, fingerprint={"seed": 0})
    return json.loads((tmp / "checkpoint.json").read_text())


def test_the_fuzzed_checkpoint_is_valid(tmp_path: Path) -> None:
    _valid_payload(tmp_path)
    state, fingerprint = load_checkpoint(tmp_path)
    assert state.generation == 1 and state.champion.id == 1 and fingerprint == {"seed": 0}


def _set(path: tuple, value: Any):
    def damage(payload: dict[str, Any]) -> dict[str, Any]:
        payload = copy.deepcopy(payload)
        container = payload
        for key in path[:-1]:
            container = container[key]
        container[path[-1]] = value
        return payload
    return damage


# the escapes fuzzing found, each a field that once raised something else than a CheckpointError
CHECKPOINT_ESCAPES = {
    "huge int as a number": _set(("state", "population", 0, "fitness"), 10**400),  # math.isnan: OverflowError
    "huge int as seconds": _set(("state", "wall_seconds"), 10**400),
    "huge literal": _set(("state", "generation"), HUGE),  # the parser's ValueError
    "huge literal in a free-form field": _set(("state", "population", 0, "stats", "stop"), HUGE),
    "count beyond int64": _set(("state", "fevals"), 2**64),
}


@pytest.mark.parametrize("name", sorted(CHECKPOINT_ESCAPES))
def test_checkpoint_escapes_are_checkpoint_errors(tmp_path: Path, name: str) -> None:
    (tmp_path / "checkpoint.json").write_text(_dump(CHECKPOINT_ESCAPES[name](_valid_payload(tmp_path))))
    with pytest.raises(CheckpointError, match=r"checkpoint.json: corrupt checkpoint: state\.\S+ must be"):
        load_checkpoint(tmp_path)


@_examples("EANT_FUZZ_CHECKPOINTS")
@given(data=st.data())
def test_damaged_checkpoint_loads_or_is_a_checkpoint_error(tmp_path_factory, data: st.DataObject) -> None:
    tmp = tmp_path_factory.mktemp("run")
    payload = data.draw(damaged(_valid_payload(tmp)))
    (tmp / "checkpoint.json").write_text(_dump(payload))
    try:
        loaded = load_checkpoint(tmp)
    except CheckpointError as error:
        assert isinstance(error, ValueError) and str(error).startswith(str(tmp / "checkpoint.json")), error
        return
    assert loaded is not None
    state, _ = loaded
    assert state.population and state.generation >= 0 and math.isfinite(state.wall_seconds)
