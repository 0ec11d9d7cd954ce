"""Baseline controllers for the visual-servoing tasks, and closed-loop look-and-move.

- no move (the paper's -0.85 level for 3 DOF);
- the paper's Image Jacobian controller (section 5.5): ``u = J^+ (y* - y)``
  with the exact-depth Jacobian, undamped, and damped by the constant
  ``alpha`` in (0, 1.5] that is best on the training set;
- :func:`closed_loop`: up to K look-and-move steps of any controller from the
  start poses (success rate, steps to success, final RMS error).

CLI: ``python -m eant_torch.baselines --task servo3dof --split train [--json] [--closed-loop K]``.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import sys
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import torch
from torch import Tensor, nn

from eant_torch.tasks import camera
from eant_torch.tasks.servo import TASK_NAMES, ServoTask, make_servo_task, rms_error

SUCCESS_RMS = 0.02  # mm: a task is solved when the RMS marker error is below this (about 5 px of a VGA sensor)
ALPHA_RANGE = (1e-3, 1.5)


# ---------------------------------------------------------------- controllers
def image_jacobian_motion(task: ServoTask, points: Tensor | None = None) -> Tensor:
    """``u = J^+ (y* - y)`` ``[s, dof]`` (controller units) with the exact-depth Jacobian at ``points``.

    The least-squares solution (QR with column pivoting), i.e. the pseudoinverse
    applied to the image error.
    """
    points = task.marker_points if points is None else points
    error = task.desired_features - camera.project(points, task.focal_length)
    return torch.linalg.lstsq(task.image_jacobian(points), error[..., None]).solution[..., 0]


class ImageJacobianController:
    """The (damped) Image Jacobian controller; it reads the true pose, so ``uses_pose`` is True."""

    uses_pose = True

    def __init__(self, *, task: ServoTask, alpha: float = 1.0):
        if not alpha > 0:
            raise ValueError(f"alpha must be > 0, got {alpha!r}")
        self.task, self.alpha = task, float(alpha)

    def __call__(self, inputs: Tensor, *, points: Tensor) -> Tensor:
        return self.alpha * image_jacobian_motion(self.task, points)


class NetworkController:
    """A compiled network with one weight vector as a controller; carries recurrent state."""

    uses_pose = False

    def __init__(self, *, net: nn.Module, weights: Tensor | None = None):
        self.net = net
        dtype = getattr(net, "dtype", torch.float32)
        self.weights = None if weights is None else torch.as_tensor(weights).to(dtype).reshape(1, -1)
        self.dtype, self.state = dtype, None

    def reset(self) -> None:
        self.state = None

    def __call__(self, inputs: Tensor) -> Tensor:
        x = inputs.to(self.dtype)
        with torch.no_grad():
            if not hasattr(self.net, "step"):
                return self.net(x) if self.weights is None else self.net(x, weights=self.weights)[0]
            y, self.state = self.net.step(x, self.state, self.weights)
        return y if self.weights is None else y[0]


# ------------------------------------------------------------------ one step
def damped_alpha(task: ServoTask, motion: Tensor | None = None) -> float:
    """The constant ``alpha`` in (0, 1.5] maximising ``fitness(alpha * u_IJ)`` (grid, then golden section)."""
    motion = image_jacobian_motion(task) if motion is None else motion
    low, high = ALPHA_RANGE
    grid = torch.linspace(low, high, 31, dtype=task.dtype)
    fitness = task.fitness_of_motion(grid[:, None, None] * motion)
    best = int(fitness.argmax())
    a, b = float(grid[max(best - 1, 0)]), float(grid[min(best + 1, len(grid) - 1)])
    golden = (math.sqrt(5.0) - 1.0) / 2.0

    def f(alpha: float) -> float:
        return float(task.fitness_of_motion(alpha * motion))

    c, d = b - golden * (b - a), a + golden * (b - a)
    fc, fd = f(c), f(d)
    for _ in range(25):
        if fc > fd:
            b, d, fd = d, c, fc
            c = b - golden * (b - a)
            fc = f(c)
        else:
            a, c, fc = c, d, fd
            d = a + golden * (b - a)
            fd = f(d)
    candidates = [(fc, c), (fd, d), (float(fitness[best]), float(grid[best]))]
    return max(candidates)[1]


@functools.lru_cache(maxsize=16)
def baselines(name: str, *, split: str = "train", seed: int = 0) -> dict[str, Any]:
    """No-move, undamped and damped Image Jacobian fitness; alpha is always fitted on the training split.

    Cached per process (treat the returned dict as read-only). The fitness runs
    eagerly: a few dozen evaluations do not repay compiling the kernel.
    """
    task = make_servo_task(name, split=split, seed=seed, compiled=False)
    train = task if split == "train" else make_servo_task(name, split="train", seed=seed, compiled=False)
    alpha = damped_alpha(train)
    motion = image_jacobian_motion(task)
    return {
        "task": name, "split": split, "no_move": task.no_move_fitness(),
        "image_jacobian": float(task.fitness_of_motion(motion)),
        "image_jacobian_damped": float(task.fitness_of_motion(alpha * motion)), "alpha": alpha,
    }


def baseline_levels(name: str, *, split: str = "train", seed: int = 0) -> dict[str, float]:
    """Reference fitness levels for plots: no move, Image Jacobian, damped Image Jacobian."""
    result = baselines(name, split=split, seed=seed)
    return {key: float(result[key]) for key in ("no_move", "image_jacobian", "image_jacobian_damped")}


# ---------------------------------------------------------------- closed loop
@dataclass(frozen=True)
class ClosedLoopResult:
    """Outcome of K look-and-move steps over all tasks of a split.

    ``success_rate``: final RMS error below ``threshold`` (mm) and no badness
    on the way; ``mean_steps``: over the successes, the first step at which
    the error was below ``threshold``; ``final_rms``: RMS over tasks of the
    final RMS marker error (mm); ``bad_rate``: tasks that had badness at some
    step; ``fitness``: eq. (1) after each step (``fitness[0]`` = no move).
    """

    steps: int
    threshold: float
    success_rate: float
    mean_steps: float | None  # None when nothing succeeded
    final_rms: float
    bad_rate: float
    fitness: list[float]


def closed_loop(
    task: ServoTask, controller: Callable[..., Tensor], *, steps: int = 10, threshold: float = SUCCESS_RMS
) -> ClosedLoopResult:
    """Run ``controller`` for ``steps`` look-and-move steps from every start pose.

    ``controller(inputs [s, n_inputs]) -> u [s, dof]`` sees the network inputs
    of the current image (float32); a controller with ``uses_pose = True``
    (the Image Jacobian) is called ``controller(inputs, points=points)`` with
    the current marker points ``[s, 4, 3]``. The state between steps is the
    marker points in the current camera frame.
    """
    if not (isinstance(steps, int) and steps >= 1):
        raise ValueError(f"steps must be an integer >= 1, got {steps!r}")
    if not threshold > 0:
        raise ValueError(f"threshold must be > 0, got {threshold!r}")
    if hasattr(controller, "reset"):
        controller.reset()
    points, features = task.marker_points, task.start_features
    error = rms_error(features, task.desired_features)
    ever_bad = torch.zeros(task.n_tasks, dtype=torch.bool)
    first = torch.where(error < threshold, 0, -1)
    fitness = [task.no_move_fitness()]
    for step in range(1, steps + 1):
        inputs = task.observe(features).float()
        if getattr(controller, "uses_pose", False):
            u = controller(inputs, points=points)
        else:
            u = controller(inputs)
        points, features, bad = task.step(torch.as_tensor(u).to(task.dtype), points)
        ever_bad |= bad > 0
        error = rms_error(features, task.desired_features)
        fitness.append(float(-task.task_errors(features, bad).mean().sqrt()))
        first = torch.where((first < 0) & (error < threshold) & ~ever_bad, step, first)
    success = (error < threshold) & ~ever_bad
    n_success = int(success.sum())
    return ClosedLoopResult(
        steps=steps, threshold=threshold, success_rate=n_success / task.n_tasks,
        mean_steps=float(first[success].double().mean()) if n_success else None,
        final_rms=float(error.square().mean().sqrt()), bad_rate=float(ever_bad.double().mean()), fitness=fitness,
    )


def closed_loop_report(task: ServoTask, net: nn.Module, weights: Tensor, *, steps: int) -> dict[str, Any]:
    """:func:`closed_loop` of a compiled network with one weight vector, as a JSON-ready dict."""
    return asdict(closed_loop(task, NetworkController(net=net, weights=weights), steps=steps))


# ------------------------------------------------------------------------ CLI
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m eant_torch.baselines", description=__doc__.splitlines()[0])
    parser.add_argument("--task", required=True, choices=sorted(TASK_NAMES))
    parser.add_argument("--split", default="train", choices=("train", "test"))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="one JSON object per line")
    parser.add_argument("--closed-loop", type=int, default=0, metavar="K", help="also run K look-and-move steps")
    args = parser.parse_args(argv)
    result = baselines(args.task, split=args.split, seed=args.seed)
    loops: dict[str, ClosedLoopResult] = {}
    if args.closed_loop:
        task = make_servo_task(args.task, split=args.split, seed=args.seed)
        loops = {
            "image_jacobian": closed_loop(task, ImageJacobianController(task=task), steps=args.closed_loop),
            "image_jacobian_damped": closed_loop(
                task, ImageJacobianController(task=task, alpha=result["alpha"]), steps=args.closed_loop
            ),
        }
    if args.json:
        print(json.dumps(result))
        for controller, loop in loops.items():
            print(json.dumps({"task": args.task, "split": args.split, "controller": controller, **asdict(loop)}))
        return 0
    print(f"{args.task} ({args.split}, seed {args.seed}): one-step fitness, eq. (1)")
    print(f"  no move                      {result['no_move']:.4f}")
    print(f"  Image Jacobian (undamped)    {result['image_jacobian']:.4f}")
    print(f"  Image Jacobian, alpha={result['alpha']:.3f}   {result['image_jacobian_damped']:.4f}  (alpha from train)")
    for controller, loop in loops.items():
        steps = "-" if loop.mean_steps is None else f"{loop.mean_steps:.2f}"
        print(f"closed loop, {controller}, {loop.steps} steps: success {100 * loop.success_rate:.1f}% "
              f"(RMS < {loop.threshold} mm, no badness), mean steps {steps}, "
              f"final RMS {loop.final_rms:.4f} mm, badness on the way {100 * loop.bad_rate:.1f}%")
    return 0


if __name__ == "__main__":
    sys.exit(main())
