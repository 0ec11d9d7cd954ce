"""Every command-line tool: a bad argument or input is one line, ``error: ...``, exit code 2, before any work.

Each case calls the tool's ``main`` in-process and reads its stderr; the
inputs are a missing file, a damaged one, a genome with another task's inputs
and outputs (a 3 DOF network, 10 inputs and 3 outputs, on ``--task servo6dof``, 16 and 6) and out-of-range flags.
Nothing is written by a refused call.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from eant_torch.genome.linear import minimal
from runs import run_cli

ROOT = Path(__file__).resolve().parent.parent
BEST_3DOF = str(ROOT / "docs" / "results" / "paper_3dof" / "cmaes_few_seed0" / "best.json")  # 10 inputs, 3 outputs


@pytest.fixture
def inputs(tmp_path: Path) -> dict[str, str]:
    minimal(4, 2).save(tmp_path / "wrong_io.json")
    (tmp_path / "damaged.json").write_text('{"format": "eant-genome/1", "genes": [')
    (tmp_path / "huge.json").write_text('{"format": "eant-genome/1", "n_inputs": ' + "9" * 5000
                                        + ', "n_outputs": 1, "genes": []}')
    return {"T": str(tmp_path), "MISSING": str(tmp_path / "missing.json"), "WRONG_IO": str(tmp_path / "wrong_io.json"),
            "DAMAGED": str(tmp_path / "damaged.json"), "HUGE": str(tmp_path / "huge.json"), "BEST": BEST_3DOF,
            "OUT": str(tmp_path / "out")}


CASES = [  # tool, arguments (placeholders from `inputs`), words the one line must hold
    ("evaluate", "MISSING --task servo3dof", "missing.json: cannot read it (No such file or directory)"),
    ("evaluate", "DAMAGED --task servo3dof", "damaged.json: not valid JSON"),
    ("evaluate", "HUGE --task servo3dof", "n_inputs must be an integer, got <an integer of 5,000 digits>"),
    ("evaluate", "WRONG_IO --task servo3dof", "the genome has 4 inputs and 2 outputs; task 'servo3dof' needs 10 and 3"),
    ("evaluate", "BEST --task servo6dof", "the genome has 10 inputs and 3 outputs; task 'servo6dof' needs 16 and 6"),
    ("evaluate", "BEST --task servo3dof --closed-loop -1", "argument --closed-loop: must be an integer >= 0, got -1"),
    ("evaluate", "BEST --task nope", "argument --task: invalid choice: 'nope'"),
    ("evaluate", "WRONG_IO", "--task is needed"),  # a genome file outside a run directory: no run.json to name a task
    ("prune", "MISSING --task servo3dof", "missing.json: cannot read it"),
    ("prune", "WRONG_IO --task servo3dof --output OUT.json", "the genome has 4 inputs and 2 outputs"),
    ("prune", "BEST --task servo6dof --output OUT.json", "task 'servo6dof' needs 16 and 6"),
    ("prune", "BEST --task servo3dof --tolerance -1 --output OUT.json", "argument --tolerance: must be a finite number >= 0"),
    ("prune", "BEST --task servo3dof --tolerance nan --output OUT.json", "argument --tolerance: must be a finite number"),
    ("prune", "BEST --task servo3dof --generations 0 --output OUT.json", "generations must be an integer >= 1, got 0"),
    ("prune", "BEST --task servo3dof --seed -1 --output OUT.json", "argument --seed: must be an integer >= 0"),
    ("prune", "BEST --task servo3dof --output BEST", "exists; pass --overwrite to replace it"),
    ("reoptimise", "MISSING --task servo3dof --out OUT", "missing.json: cannot read it"),
    ("reoptimise", "WRONG_IO --task servo3dof --out OUT", "the genome has 4 inputs and 2 outputs"),
    ("reoptimise", "BEST --task servo6dof --out OUT", "task 'servo6dof' needs 16 and 6"),
    ("reoptimise", "BEST --task servo3dof --sigma0 0 --out OUT", "argument --sigma0: must be a finite number > 0, got 0"),
    ("reoptimise", "BEST --task servo3dof --sigma0 inf --out OUT", "argument --sigma0: must be a finite number > 0"),
    ("reoptimise", "BEST --task servo3dof --seeds 0 --out OUT", "argument --seeds: must be an integer >= 1, got 0"),
    ("reoptimise", "BEST --task servo3dof --max-fevals -5 --out OUT", "argument --max-fevals: must be an integer >= 1"),
    ("reoptimise", "BEST --task servo3dof --subsample 0 --out OUT", "argument --subsample: must be an integer >= 1"),
    ("reoptimise", "BEST --task servo3dof --subsample 100000000 --out OUT", "--subsample must be at most the task's"),
    ("reoptimise", "BEST --task servo3dof --train-cases 100000000 --out OUT", "--train-cases needs"),
    ("reoptimise", "BEST --task servo3dof --grow-to 100000000 --out OUT", "argument --grow-to: must be an integer in"),
    ("reoptimise", "BEST --task servo3dof --task-option colour --out OUT", "a task option is KEY=VALUE"),
    ("reoptimise", "BEST --task servo3dof --out BEST", "is a file; choose a new directory"),
    ("reoptimise", "BEST --task servo3dof --out T", "already holds files"),
    ("report", "OUT", "no runs (directories with history.jsonl) under"),
    ("report", "T", "no runs (directories with history.jsonl) under"),
    ("baselines", "--task servo3dof --seed -1", "argument --seed: must be an integer >= 0, got -1"),
    ("baselines", "--task servo3dof --closed-loop -2", "argument --closed-loop: must be an integer >= 0, got -2"),
    ("baselines", "--task servo3dof --split hard", "--split hard exists for servo6dof only"),
    ("baselines", "--task nope", "argument --task: invalid choice: 'nope'"),
    ("baselines", "--task servo3dof --colour red", "unrecognized arguments: --colour red"),
]


def _snapshot(path: Path) -> dict[str, bytes]:
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()}


@pytest.mark.parametrize(("tool", "arguments", "words"), CASES, ids=[f"{c[0]}: {c[1]}" for c in CASES])
def test_a_bad_input_is_one_line_and_exit_code_2(tool: str, arguments: str, words: str, inputs) -> None:
    argv = [inputs.get(word, word) for word in arguments.split()]
    argv = [inputs["OUT"] + ".json" if word == "OUT.json" else word for word in argv]
    before = _snapshot(Path(inputs["T"]))
    captured = run_cli(tool, *argv)
    lines = captured.stderr.strip().splitlines()
    assert captured.returncode == 2 and len(lines) == 1 and lines[0].startswith("error: "), captured.stderr
    assert words in lines[0], lines[0]
    assert captured.stdout == ""
    assert _snapshot(Path(inputs["T"])) == before  # nothing written
