"""Is float32 simulation exact enough? ``python -m bench.dtype_check`` (docs/servo.md).

Scores 16 perturbed copies of saved networks (the 6 DOF champion, the
6 DOF Fig. 7 network, a 3 DOF paper-settings champion) with the simulation
in float64 and in float32, and prints the largest fitness difference, the
spread of the 16 candidates (what CMA-ES ranks) and whether the ranking
agrees.
"""

from __future__ import annotations

import torch

from bench.common import ROOT
from eant_torch.genome.linear import Genome
from eant_torch.genome.compiler import compile_genome
from eant_torch.tasks.servo import ServoTask

NETWORKS = ((6, "docs/results/servo6dof/best.json"), (6, "docs/results/servo6dof/fig7/best.json"),
            (3, "docs/results/paper_settings/cmaes_few_seed1/best.json"))


def main() -> None:
    torch.set_num_threads(1)
    for dof, path in NETWORKS:
        genome = Genome.load(ROOT / path)
        net = compile_genome(genome)
        weights = torch.tensor(genome.weights, dtype=torch.float32) + 0.01 * torch.randn(
            16, len(genome), generator=torch.Generator().manual_seed(0))
        with torch.inference_mode():
            f64, f32 = (ServoTask(dof=dof, dtype=dtype).evaluate(net, weights).double()
                        for dtype in ("float64", "float32"))
        difference = (f32 - f64).abs()
        print(f"{dof} DOF, {path}: max |f32 - f64| {float(difference.max()):.2e} "
              f"(relative {float((difference / f64.abs()).max()):.2e}), spread of the candidates "
              f"{float(f64.max() - f64.min()):.2e}, same ranking: {bool((f32.argsort() == f64.argsort()).all())}")


if __name__ == "__main__":
    main()
