"""Baseline controllers for the visual-servoing tasks, and closed-loop look-and-move.

- no move (the paper's -0.85 level for 3 DOF);
- the paper's Image Jacobian controller (section 5.5): ``u = J^+ (y* - y)``
  with the exact-depth Jacobian, undamped, and damped by the constant
  ``alpha`` in (0, 1.5] that is best on the training set;
- the interaction-matrix choices practitioners use (Chaumette & Hutchinson
  2006; ViSP's ``vpServo``), built from the measured features and the nominal
  focal length (:data:`DEPTH_MODES`): the exact current depth (an oracle),
  the desired depth Z* of the teach pose (a constant matrix per task,
  ``u = L*^+ (y* - y)``), the mean of the current matrix (at Z*) and the
  desired one (Malis), and one constant coarse depth; each undamped and damped;
- :func:`closed_loop`: up to K look-and-move steps of any controller from the
  start poses (success rate, steps to success, final RMS error).

CLI: ``python -m eant_torch.cli.baselines --task servo3dof --split test [--json] [--closed-loop K]
[--conditions real]``.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import torch
from torch import Tensor, nn

from eant_torch.tasks import camera
from eant_torch.tasks.registry import make_task
from eant_torch.tasks.servo import ALL_SPLITS, DEFAULT_PARAMS, TASK_NAMES, ServoTask, make_servo_task, rms_error

SUCCESS_RMS = 0.02  # mm: a task is solved when the RMS marker error is below this (about 5 px of a VGA sensor)
ALPHA_RANGE = (1e-3, 1.5)
DEPTH_MODES = {
    "exact_depth": "current matrix, true current depth of every marker (an oracle)",
    "desired_depth": "constant matrix L* at the teach pose: taught features, taught depth Z*",
    "mean_matrix": "(L(y, Z*) + L*) / 2: current features at the taught depth, averaged with L* (Malis)",
    "coarse_depth": "current matrix with one constant depth for every marker and task",
}
COARSE_DEPTH = math.sqrt(DEFAULT_PARAMS.teach_depth[0] * DEFAULT_PARAMS.teach_depth[1])  # mm: 707, mid-range
CONDITIONS = ("ideal", "real")  # real: the task config <task>_real (conf/task/servo*_real.yaml)


# ---------------------------------------------------------------- controllers
def image_jacobian_motion(task: ServoTask, points: Tensor | None = None) -> Tensor:
    """``u = J^+ (y* - y)`` ``[s, dof]`` (controller units) with the exact-depth Jacobian at ``points``.

    The least-squares solution (QR with column pivoting), i.e. the pseudoinverse
    applied to the image error.
    """
    points = task.marker_points if points is None else points
    error = task.desired_features - camera.project(points, task.focal_length)
    return torch.linalg.lstsq(task.image_jacobian(points), error[..., None]).solution[..., 0]


def interaction_motion(task: ServoTask, mode: str, *, points: Tensor | None = None,
                       features: Tensor | None = None, coarse_depth: float = COARSE_DEPTH) -> Tensor:
    """``u = L^+ (y* - y)`` ``[s, dof]`` (controller units) for one of :data:`DEPTH_MODES`.

    ``features``: what the camera reports (default: look 0 at the start,
    noise included); ``points``: the true marker points, read only by the
    ``exact_depth`` oracle (default: the start poses). ``L`` uses the
    nominal focal length, as a controller without the true one must.
    """
    if mode not in DEPTH_MODES:
        raise ValueError(f"mode must be one of {sorted(DEPTH_MODES)}, got {mode!r}")
    points = task.marker_points if points is None else points
    features = task.sense(task.start_features) if features is None else features
    f, dof, desired = task.focal_length, task.dof, task.desired_features
    taught = task.teach_points[..., 2]
    if mode == "exact_depth":
        matrix = camera.interaction_matrix(features, points[..., 2], dof, f)
    elif mode == "desired_depth":
        matrix = camera.interaction_matrix(desired, taught, dof, f)
    elif mode == "mean_matrix":
        matrix = 0.5 * (camera.interaction_matrix(features, taught, dof, f)
                        + camera.interaction_matrix(desired, taught, dof, f))
    else:
        matrix = camera.interaction_matrix(features, torch.full_like(taught, coarse_depth), dof, f)
    matrix = matrix * task.output_scale
    return torch.linalg.lstsq(matrix, (desired - features)[..., None]).solution[..., 0]


class InteractionController:
    """``alpha L^+ (y* - y)`` from the measured features (:func:`interaction_motion`) as a closed-loop controller."""

    uses_pose = True
    uses_features = True

    def __init__(self, *, task: ServoTask, mode: str, alpha: float = 1.0):
        if mode not in DEPTH_MODES:
            raise ValueError(f"mode must be one of {sorted(DEPTH_MODES)}, got {mode!r}")
        if not alpha > 0:
            raise ValueError(f"alpha must be > 0, got {alpha!r}")
        self.task, self.mode, self.alpha = task, mode, float(alpha)

    def __call__(self, inputs: Tensor, *, points: Tensor, features: Tensor) -> Tensor:
        return self.alpha * interaction_motion(self.task, self.mode, points=points, features=features)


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
    step; ``fitness``: eq. (1) after each step (``fitness[0]`` = no move);
    ``median_final_rms``, ``p95_final_rms``: the median and 95th percentile
    over tasks of the final RMS marker error (mm).
    """

    steps: int
    threshold: float
    success_rate: float
    mean_steps: float | None  # None when nothing succeeded
    final_rms: float
    bad_rate: float
    fitness: list[float]
    median_final_rms: float
    p95_final_rms: float


def closed_loop(
    task: ServoTask, controller: Callable[..., Tensor], *, steps: int = 10, threshold: float = SUCCESS_RMS
) -> ClosedLoopResult:
    """Run ``controller`` for ``steps`` look-and-move steps from every start pose.

    ``controller(inputs [s, n_inputs]) -> u [s, dof]`` sees the network inputs
    of the current image as the camera reports it (``task.sense``: noise
    drawn afresh at every look; float32); a controller with ``uses_pose =
    True`` (the Image Jacobian) is called ``controller(inputs, points=points)``
    with the current marker points ``[s, 4, 3]``, and with ``uses_features =
    True`` also gets ``features=`` (the reported image). Each command is
    executed with that move's actuation error (``task.step``). The state
    between steps is the marker points in the current camera frame; the
    error is measured on the true image.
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
    start = torch.zeros(task.n_tasks, dtype=task.dtype)
    fitness = [task.no_move_fitness() if task.conditions.ideal
               else float(-task.task_errors(features, start).mean().sqrt())]
    for step in range(1, steps + 1):
        seen = task.sense(features, step - 1)
        inputs = task.observe(seen).float()
        if getattr(controller, "uses_features", False):
            u = controller(inputs, points=points, features=seen)
        elif getattr(controller, "uses_pose", False):
            u = controller(inputs, points=points)
        else:
            u = controller(inputs)
        points, features, bad = task.step(torch.as_tensor(u).to(task.dtype), points, step - 1)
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
        median_final_rms=float(error.double().quantile(0.5)), p95_final_rms=float(error.double().quantile(0.95)),
    )


def closed_loop_report(task: ServoTask, net: nn.Module, weights: Tensor, *, steps: int) -> dict[str, Any]:
    """:func:`closed_loop` of a compiled network with one weight vector, as a JSON-ready dict."""
    return asdict(closed_loop(task, NetworkController(net=net, weights=weights), steps=steps))


# ------------------------------------------------------- practitioners' table
def conditions_task(name: str, *, split: str, seed: int = 0, conditions: str = "ideal") -> ServoTask:
    """The task ``name`` under ``conditions``: ``ideal`` (the paper's) or ``real`` (``conf/task/<name>_real.yaml``)."""
    if conditions not in CONDITIONS:
        raise ValueError(f"conditions must be one of {CONDITIONS}, got {conditions!r}")
    if conditions == "ideal":
        return make_servo_task(name, split=split, seed=seed, compiled=False)
    return make_task(f"{name}_real", split=split, seed=seed, compiled=False)


def controller_table(name: str, *, split: str = "test", seed: int = 0, conditions: str = "ideal",
                     steps: int = 0) -> list[dict[str, Any]]:
    """One row per controller: no move and every :data:`DEPTH_MODES` choice, undamped and ``_damped``.

    ``one_step``: eq. (1) after one move on ``split``; ``alpha`` of the damped
    variants is fitted on the training split (same conditions); with ``steps``
    the row also holds :func:`closed_loop`'s fields for that many steps.
    """
    task = conditions_task(name, split=split, seed=seed, conditions=conditions)
    train = task if split == "train" else conditions_task(name, split="train", seed=seed, conditions=conditions)
    head = {"task": name, "split": split, "seed": seed, "conditions": conditions}
    zero = torch.zeros(task.n_tasks, task.dof, dtype=task.dtype)
    rows = [{**head, "controller": "no_move", "alpha": 0.0, "one_step": float(task.fitness_of_motion(zero))}]
    if steps:
        rows[0].update(asdict(closed_loop(task, lambda inputs: zero, steps=steps)))
    for mode in DEPTH_MODES:
        alpha = damped_alpha(train, interaction_motion(train, mode))
        motion = interaction_motion(task, mode)
        for label, gain in ((mode, 1.0), (f"{mode}_damped", alpha)):
            row = {**head, "controller": label, "alpha": gain, "one_step": float(task.fitness_of_motion(gain * motion))}
            if steps:
                row.update(asdict(closed_loop(task, InteractionController(task=task, mode=mode, alpha=gain),
                                              steps=steps)))
            rows.append(row)
    return rows
