"""The re-optimisation command (the paper's Fig. 7 experiment) on a small 3 DOF network."""

from __future__ import annotations

import json
from pathlib import Path

from eant_torch.genome import Genome, minimal
from eant_torch.reoptimise import main


def test_reoptimise_writes_curves_plot_and_a_better_network(tmp_path: Path, capsys) -> None:
    genome = tmp_path / "net.json"
    minimal(10, 3).save(genome)
    out = tmp_path / "reopt"
    assert main([str(genome), "--task", "servo3dof", "--seeds", "2", "--max-fevals", "600", "--out", str(out)]) == 0
    record = json.loads((out / "curves.json").read_text())
    assert record["weights"] == 33 and len(record["curves"]) == 2
    for curve in record["curves"]:
        assert curve["fevals"] == sorted(curve["fevals"]) and curve["fevals"][-1] >= 600
        assert curve["best"] == sorted(curve["best"]) and curve["final"] > record["start_fitness"]
    assert (out / "fitness_vs_fevals.png").stat().st_size > 0
    assert Genome.load(out / "best.json").n_inputs == 10
    assert main([str(genome), "--task", "servo3dof", "--out", str(out)]) == 2  # never into a results directory
    assert "already holds files" in capsys.readouterr().err
