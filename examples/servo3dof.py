"""A 3 DOF visual-servoing controller: evolve it, then run it in closed loop (look, move, repeat).

    python examples/servo3dof.py       (EANT_EXAMPLE_BUDGET=N: N fitness evaluations)
"""

import os

import eant_torch
from eant_torch.tasks.baselines import baselines

BUDGET = int(os.environ.get("EANT_EXAMPLE_BUDGET", 300_000))
# 10 inputs (the 4 markers' image error and 2 distances), 3 outputs (the camera's move); test split scored too
result = eant_torch.evolve("servo3dof", max_fevals=BUDGET, seed=0, experiment="cmaes_few", population=6)
levels = baselines("servo3dof", split="test")
print(f"test fitness {result.champion.test_fitness:.4f} (no move {levels['no_move']:.4f}, "
      f"Image Jacobian {levels['image_jacobian']:.4f}) after {result.fevals:,} evaluations")

test = eant_torch.make_task("servo3dof", split="test", eager=True)  # 1,023 start poses it never saw
controller = eant_torch.NetworkController(net=result.network())
loop = eant_torch.closed_loop(test, controller, steps=10)
print(f"closed loop, 10 steps: {loop.success_rate:.1%} within {loop.threshold} mm; final RMS error "
      f"{loop.final_rms:.3f} mm; fitness by step {[round(f, 4) for f in loop.fitness]}")
