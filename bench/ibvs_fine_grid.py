"""The depth-free interaction matrices tuned on a fine gain grid on the judged split itself.

``python -m bench.ibvs_fine_grid [--task servo6dof] [--split test]`` runs every constant gain
0.3 to 1, every two-level gain (far 0.6 to 1.2, near 0.15 to 0.6 below it, steps of 0.05;
switch 0.01 to 0.1 mm) and every adaptive gain (ViSP's ``vpAdaptiveGain``: ``l0`` and ``linf``
0.15 to 0.7 in steps of 0.05 and 0.8 to 1.2 in steps of 0.1, slope 0.3 to 20 per mm) of the
mean and the desired-depth matrix for 10 look-and-move steps under
realistic conditions, on the very tasks they are judged on (the upper bound for IBVS, finer than
``bench.tuned_ibvs``'s grid), and writes the best ten of each, by success and then mean steps, to
``docs/results/closed_loop/ibvs_fine_grid_<task>_<split>.json``.
"""

from __future__ import annotations

import argparse
import itertools
import json
import time

import numpy as np
import torch

from bench.common import ROOT, machine_info
from eant_torch.tasks.baselines import (
    ConstantGain, InteractionController, TwoLevelGain, adaptive_grid, closed_loop, conditions_task,
)

CONSTANT = np.round(np.arange(0.3, 1.001, 0.05), 2)
FAR = np.round(np.arange(0.6, 1.201, 0.05), 2)
NEAR = np.round(np.arange(0.15, 0.601, 0.05), 2)
SWITCH = (0.01, 0.02, 0.03, 0.05, 0.07, 0.1)
LEVELS = (*np.round(np.arange(0.15, 0.701, 0.05), 2), 0.8, 0.9, 1.0, 1.1, 1.2)  # adaptive: l0 and linf
SLOPES = (0.3, 1.0, 3.0, 5.0, 10.0, 20.0)  # adaptive: |lambda'_0| per mm of ||e||
MODES = ("mean_matrix", "desired_depth")
KEPT = 10


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="servo6dof", choices=("servo3dof", "servo6dof"))
    parser.add_argument("--split", default="test")
    args = parser.parse_args()
    torch.set_num_threads(1)
    started = time.perf_counter()
    task = conditions_task(args.task, split=args.split, conditions="real")
    gains = [ConstantGain(float(g)) for g in CONSTANT]
    gains += [TwoLevelGain(float(far), float(near), switch)
              for far, near, switch in itertools.product(FAR, NEAR, SWITCH) if near < far]
    gains += adaptive_grid(tuple(float(level) for level in LEVELS), SLOPES)
    best = {}
    for mode in MODES:
        rows = []
        for gain in gains:
            result = closed_loop(task, InteractionController(task=task, mode=mode, gain=gain), steps=10)
            rows.append({"gain": gain.label(), "success": result.success_rate, "mean_steps": result.mean_steps,
                         "median_final_rms": result.median_final_rms, "bad_rate": result.bad_rate})
        rows.sort(key=lambda r: (-r["success"], r["mean_steps"] if r["mean_steps"] is not None else np.inf))
        best[mode] = rows[:KEPT]
        top = rows[0]
        print(f"{mode}: {top['gain']} {100 * top['success']:.2f} % in {top['mean_steps']:.2f} steps, "
              f"median {top['median_final_rms']:.4f} mm", flush=True)
    out = ROOT / "docs" / "results" / "closed_loop" / f"ibvs_fine_grid_{args.task}_{args.split}.json"
    record = {"command": f"python -m bench.ibvs_fine_grid --task {args.task} --split {args.split}",
              "gains_per_matrix": len(gains), "seconds": round(time.perf_counter() - started, 1),
              "date": time.strftime("%Y-%m-%d"), "machine": machine_info(), "best": best}
    out.write_text(json.dumps(record, indent=1) + "\n")
    print(out.relative_to(ROOT))


if __name__ == "__main__":
    main()
