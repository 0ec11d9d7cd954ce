"""What the exploitations of a converged population's offspring achieve, and when it shows.

``python -m bench.offspring_runs CHECKPOINT [--offspring 2] [--seed 0] [--sigma0 0.5]
[--inherited-sigma S] [--out FILE.md]``

Takes the population of a servo3dof run's checkpoint as parents, makes
``--offspring`` offspring of each with eant_plus's structural mutation (two new
neurons per step), and runs each offspring's CMA-ES exploitation (one run, a window of
100 generations on the run's own candidates, at most 10,000 generations; the
start step size and the warm start from the flags) to its stop, pausing at the
generations of :data:`CHECKPOINTS` to read the best fitness of its own candidates
so far. It reports how many offspring beat their parent and what the others
spent, and, for each of those generations, the Spearman rank correlation between
that early value and the final fitness (the premise of successive halving: early
progress predicts the final result).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from eant_torch.exploitation.cmaes import CMAES  # noqa: E402
from eant_torch.search.exploration import ExplorationState  # noqa: E402
from eant_torch.genome.mutation import StructuralMutation  # noqa: E402
from eant_torch.tasks.registry import make_task  # noqa: E402

CHECKPOINTS = (100, 200, 500, 1000, 2000, 4000)


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    ra, rb = np.argsort(np.argsort(a)), np.argsort(np.argsort(b))
    return float(np.corrcoef(ra, rb)[0, 1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint")
    parser.add_argument("--offspring", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--sigma0", type=float, default=0.5)
    parser.add_argument("--inherited-sigma", type=float, default=None)
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    torch.set_num_threads(1)
    state = ExplorationState.from_dict(json.loads(Path(args.checkpoint).read_text())["state"])
    task = make_task("servo3dof")
    mutation = StructuralMutation(p_add_subnetwork=1.0, p_add_forward=1.0, p_remove_forward=0.5, input_fraction=1.0,
                                  feed_all_outputs=True, new_neurons=2)
    cma = CMAES(sigma0=args.sigma0, inherited_sigma=args.inherited_sigma, window=100, window_counts_start=False, tol_improvement=1e-5, tol_std=5e-4,
                max_generations=10_000, runs=1, keep=1, backend="torch_cholesky")
    next_id = state.next_neuron_id
    rows = []
    for p, parent in enumerate(state.population):
        for k in range(args.offspring):
            rng = np.random.default_rng(np.random.SeedSequence(args.seed, spawn_key=(p, k)))
            mutated = mutation.mutate(parent.genome, rng, next_id=next_id)
            next_id = mutated.next_id
            batch = cma.begin(mutated.genome, task, [np.random.SeedSequence(args.seed, spawn_key=(p, k, 1))])
            early = {}
            for g in CHECKPOINTS:
                batch = cma.advance(batch, task, pause_at=g)
                early[g] = batch.own_best
            batch = cma.advance(batch, task)
            (result,) = cma.results(batch)
            rows.append({"parent": parent.id, "parent_fitness": parent.fitness, "origin": mutated.description,
                         "start": batch.start, "early": early, "final": result.fitness,
                         "generations": result.stats["generations"], "fevals": result.fevals,
                         "beat_parent": result.fitness > parent.fitness})
            print(f"parent {parent.id} ({parent.fitness:.5f}) -> {result.fitness:.5f} after "
                  f"{result.stats['generations']} generations; own best at "
                  + " ".join(f"{g}:{early[g]:.4f}" for g in CHECKPOINTS), flush=True)
    final = np.array([r["final"] for r in rows])
    best = int(np.argmax(final))
    warm = "" if args.inherited_sigma is None else f" --inherited-sigma {args.inherited_sigma}"
    lines = [f"# Offspring exploitations of a converged population ({len(rows)} offspring)", "",
             f"Command: `python -m bench.offspring_runs {args.checkpoint} --offspring {args.offspring} "
             f"--seed {args.seed} --sigma0 {args.sigma0}{warm}`", "", "| generation | Spearman (own best then, final) | best offspring in the top half then |",
             "|---|---|---|"]
    for g in CHECKPOINTS:
        values = np.array([r["early"][g] for r in rows])
        top_half = set(np.argsort(-values)[: (len(rows) + 1) // 2].tolist())
        lines.append(f"| {g} | {spearman(values, final):.2f} | {'yes' if best in top_half else 'no'} |")
    wasted = sum(r["fevals"] for r in rows if not r["beat_parent"]) / sum(r["fevals"] for r in rows)
    gains = [r["final"] - r["parent_fitness"] for r in rows if r["beat_parent"]]
    lines += ["", f"Offspring that beat their parent: {len(gains)} of {len(rows)}"
              + (f" (by {min(gains):.5f} to {max(gains):.5f})" if gains else "")
              + f"; the others spent {wasted:.0%} of the {sum(r['fevals'] for r in rows):,} evaluations. "
              f"Best final fitness {final.max():.5f} (the best parent: "
              f"{max(p.fitness for p in state.population):.5f}).", "",
              "| parent (fitness) | mutation | final | generations | " + " | ".join(f"own best @ {g}" for g in CHECKPOINTS) + " |",
              "|---|---|---|---|" + "---|" * len(CHECKPOINTS)]
    for r in rows:
        lines.append(f"| {r['parent']} ({r['parent_fitness']:.5f}) | {r['origin'][:40]} | {r['final']:.5f} | "
                     f"{r['generations']} | " + " | ".join(f"{r['early'][g]:.4f}" for g in CHECKPOINTS) + " |")
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        Path(args.out).write_text(text)


if __name__ == "__main__":
    main()
