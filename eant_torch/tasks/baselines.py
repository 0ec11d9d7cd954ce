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
- the gains practitioners run them with (ViSP's ``vpServo``): a constant
  ``lambda`` (:class:`ConstantGain`), the adaptive ``lambda(||e||)`` of
  ``vpAdaptiveGain`` (:class:`AdaptiveGain`) or a high gain far from the goal
  and a low one near it (:class:`TwoLevelGain`), each tuned for the closed loop
  on the training moves of the judged split's distribution (:func:`tune_gain`:
  success first, mean steps second);
- :func:`closed_loop`: up to K look-and-move steps of any controller from the
  start poses (success@k, steps to success, final RMS error and its spread,
  badness by kind, the worst task).

CLI: ``python -m eant_torch.cli.baselines --task servo3dof --split test [--json] [--closed-loop K]
[--conditions real] [--gain G] [--adaptive L0,LINF,SLOPE] [--two-level FAR,NEAR,SWITCH] [--tune]``.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any, Protocol

import torch
from torch import Tensor, nn

from eant_torch.tasks import camera
from eant_torch.tasks.registry import make_task
from eant_torch.tasks.servo import (
    DEFAULT_PARAMS, MARKERS, N_TASKS, ServoTask, make_servo_task, rms_error,
)
from eant_torch.tasks.servo_scene import TEST_SPLITS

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
CONSTANT_GAINS = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.1, 1.2)  # the tuning grid of lambda
# the tuning grid of (lambda_0, lambda_inf, lambda'_0): lambda_0 at zero error, lambda_inf far from it, the slope
# at zero in gain per mm of ||e||, signed so that the gain moves from lambda_0 towards lambda_inf
ADAPTIVE_LEVELS = (0.2, 0.3, 0.5, 0.7, 1.0)
ADAPTIVE_SLOPES = (0.3, 1.0, 5.0, 20.0)
# the tuning grid of (far, near, switch): far while the seen RMS marker error is above switch (mm), then near
TWO_LEVEL_FAR = (0.7, 0.8, 0.9, 1.0)
TWO_LEVEL_NEAR = (0.3, 0.4, 0.5)
TWO_LEVEL_SWITCH = (0.02, 0.05, 0.1)
# the training moves of each split's distribution, to tune on (hard_train for hard)
TUNING_SPLITS = {"validation": "train",
                 **{split: train for train, test in TEST_SPLITS.items() for split in (train, test)}}
TUNE_TASKS = 2000  # training moves the gains are tuned on (a fixed random subset where the split is larger)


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
    desired, taught = task.desired_features, task.teach_points[..., 2]
    if mode == "mean_matrix":
        matrix = task.mean_matrix(features)
    else:  # one matrix, at the seen or the taught features, with the mode's depths
        if mode == "exact_depth":
            at, depth = features, points[..., 2]
        elif mode == "desired_depth":
            at, depth = desired, taught
        else:
            at, depth = features, torch.full_like(taught, coarse_depth)
        matrix = camera.interaction_matrix(at, depth, task.dof, task.focal_length) * task.output_scale
    return torch.linalg.lstsq(matrix, (desired - features)[..., None]).solution[..., 0]


class Gain(Protocol):
    """A servo gain ``lambda(||e||)``: per task, from the norm (mm) of the seen feature error ``y* - y``."""

    def __call__(self, error_norm: Tensor) -> Tensor: ...

    def label(self) -> str: ...


@dataclass(frozen=True)
class ConstantGain:
    """``lambda``: the same gain at every error (ViSP's ``vpServo::setLambda(double)``)."""

    value: float

    def __post_init__(self) -> None:
        if not (isinstance(self.value, (int, float)) and math.isfinite(self.value) and self.value > 0):
            raise ValueError(f"gain must be a finite number > 0, got {self.value!r}")

    def __call__(self, error_norm: Tensor) -> Tensor:
        return torch.full_like(error_norm, self.value)

    def label(self) -> str:
        return f"{self.value:g}"


@dataclass(frozen=True)
class AdaptiveGain:
    """ViSP's ``vpAdaptiveGain``: ``lambda(x) = (l0 - linf) exp(-slope x / (l0 - linf)) + linf``, ``x = ||e||``.

    ``at_zero`` (``l0``) is the gain at zero error, ``at_infinity``
    (``linf``) far from the goal, ``slope`` (``lambda'_0``, per mm of
    ``||e||``) minus the derivative at zero; ``slope`` has the sign of
    ``l0 - linf`` (the gain moves monotonically from ``l0`` to ``linf``;
    a negative slope with ``l0 < linf`` lowers the gain near the goal).
    """

    at_zero: float
    at_infinity: float
    slope: float

    def __post_init__(self) -> None:
        for key in ("at_zero", "at_infinity"):
            value = getattr(self, key)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"adaptive gain {key} must be a finite number > 0, got {value!r}")
        if not (isinstance(self.slope, (int, float)) and math.isfinite(self.slope)):
            raise ValueError(f"adaptive gain slope must be a finite number, got {self.slope!r}")
        if self.at_zero != self.at_infinity and not self.slope * (self.at_zero - self.at_infinity) > 0:
            raise ValueError(f"adaptive gain slope must have the sign of at_zero - at_infinity "
                             f"({self.at_zero} - {self.at_infinity}), got {self.slope!r}")

    def __call__(self, error_norm: Tensor) -> Tensor:
        span = self.at_zero - self.at_infinity
        if span == 0:
            return torch.full_like(error_norm, self.at_zero)
        return span * torch.exp(-self.slope * error_norm / span) + self.at_infinity

    def label(self) -> str:
        return f"{self.at_zero:g},{self.at_infinity:g},{self.slope:g}"


@dataclass(frozen=True)
class TwoLevelGain:
    """``far`` while the seen RMS marker error is above ``switch`` (mm), ``near`` from there on.

    The schedule a practitioner writes by hand: converge fast far from the
    goal, then average the image noise down with a low gain near it.
    """

    far: float
    near: float
    switch: float

    def __post_init__(self) -> None:
        for key in ("far", "near", "switch"):
            value = getattr(self, key)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"two-level gain {key} must be a finite number > 0, got {value!r}")

    def __call__(self, error_norm: Tensor) -> Tensor:
        rms = error_norm / math.sqrt(len(MARKERS))  # ||y* - y|| over the 2M coordinates -> RMS per marker
        far, near = torch.full_like(error_norm, self.far), torch.full_like(error_norm, self.near)
        return torch.where(rms > self.switch, far, near)

    def label(self) -> str:
        return f"{self.far:g}/{self.near:g}@{self.switch:g}"


class InteractionController:
    """``lambda(||e||) L^+ e``, ``e = y* - y``, from the measured features (:func:`interaction_motion`).

    ``gain``: a :class:`Gain` or a number (a :class:`ConstantGain`); the
    norm is that of the error the camera reports at this look.
    """

    uses_pose = True
    uses_features = True

    def __init__(self, *, task: ServoTask, mode: str, gain: float | Gain = 1.0):
        if mode not in DEPTH_MODES:
            raise ValueError(f"mode must be one of {sorted(DEPTH_MODES)}, got {mode!r}")
        self.task, self.mode = task, mode
        self.gain: Gain = ConstantGain(gain) if isinstance(gain, (int, float)) else gain

    def __call__(self, inputs: Tensor, *, points: Tensor, features: Tensor) -> Tensor:
        norm = torch.linalg.vector_norm(self.task.desired_features - features, dim=-1)
        lam = self.gain(norm)
        return lam[..., None] * interaction_motion(self.task, self.mode, points=points, features=features)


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
    """Outcome of K look-and-move steps over all tasks of a split (the measures a servoing paper reports).

    ``success_rate``: final RMS error below ``threshold`` (mm) and no badness
    on the way; ``success_at[k - 1]`` (k = 1..K): the share of tasks that
    succeed and are below ``threshold`` at every step from k on (converged
    within k steps, and stayed), monotone in k, ``success_at[-1] ==
    success_rate``; ``mean_steps``: over the successes, the first step at
    which the error was below ``threshold``; ``final_rms``: RMS over tasks of
    the final RMS marker error (mm); ``median_final_rms``, ``p95_final_rms``,
    ``worst_final_rms``: its median, 95th percentile and maximum over tasks,
    ``worst_task`` the task with that maximum; ``bad_rate``: tasks that had
    badness at some step, ``lost_rate`` those among them that lost a marker
    (off the sensor or behind the camera), ``close_rate`` those that came
    closer than ``camera.SAFETY_DISTANCE``, ``invalid_rate`` those given a
    command with a NaN; ``fitness``: eq. (1) after each step (``fitness[0]``
    = no move).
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
    success_at: list[float]
    worst_final_rms: float
    worst_task: int
    lost_rate: float
    close_rate: float
    invalid_rate: float


def _lost_and_close(points: Tensor, features: Tensor) -> tuple[Tensor, Tensor]:
    """Per task: a marker off the sensor or behind the camera; the camera nearer than the safety distance."""
    image = features.unflatten(-1, (-1, 2)).abs()
    off = (image[..., 0] > camera.HALF_WIDTH) | (image[..., 1] > camera.HALF_HEIGHT)
    lost = (off | (points[..., 2] < camera.MIN_DEPTH)).any(dim=-1)
    close = torch.linalg.vector_norm(points, dim=-1).amin(dim=-1) < camera.SAFETY_DISTANCE
    return lost, close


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
    ever_lost, ever_close, ever_invalid = ever_bad.clone(), ever_bad.clone(), ever_bad.clone()
    first = torch.where(error < threshold, 0, -1)
    settled = torch.where(error < threshold, 0, steps + 1)  # the first step from which the error stays below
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
        u = torch.as_tensor(u).to(task.dtype)
        ever_invalid |= torch.isnan(u).any(dim=-1)
        points, features, bad = task.step(u, points, step - 1)
        ever_bad |= bad > 0
        lost, close = _lost_and_close(points, features)
        ever_lost |= lost
        ever_close |= close
        error = rms_error(features, task.desired_features)
        fitness.append(float(-task.task_errors(features, bad).mean().sqrt()))
        first = torch.where((first < 0) & (error < threshold) & ~ever_bad, step, first)
        settled = torch.where(error < threshold, torch.minimum(settled, torch.full_like(settled, step)), steps + 1)
    success = (error < threshold) & ~ever_bad
    n_success = int(success.sum())
    settled = torch.where(success, settled.clamp_min(1), steps + 1)
    worst = error.double()
    return ClosedLoopResult(
        steps=steps, threshold=threshold, success_rate=n_success / task.n_tasks,
        mean_steps=float(first[success].double().mean()) if n_success else None,
        final_rms=float(error.square().mean().sqrt()), bad_rate=float(ever_bad.double().mean()), fitness=fitness,
        median_final_rms=float(worst.quantile(0.5)), p95_final_rms=float(worst.quantile(0.95)),
        success_at=[int((settled <= k).sum()) / task.n_tasks for k in range(1, steps + 1)],
        worst_final_rms=float(worst.max()), worst_task=int(worst.argmax()),
        lost_rate=float(ever_lost.double().mean()), close_rate=float(ever_close.double().mean()),
        invalid_rate=float(ever_invalid.double().mean()),
    )


def closed_loop_report(task: ServoTask, net: nn.Module, weights: Tensor, *, steps: int) -> dict[str, Any]:
    """:func:`closed_loop` of a compiled network with one weight vector, as a JSON-ready dict."""
    return asdict(closed_loop(task, NetworkController(net=net, weights=weights), steps=steps))


# ------------------------------------------------------- practitioners' table
def conditions_task(name: str, *, split: str, seed: int = 0, conditions: str = "ideal",
                    observation: str = "paper") -> ServoTask:
    """The task ``name`` under ``conditions``: ``ideal`` (the paper's) or ``real`` (``conf/task/<name>_real.yaml``);
    ``observation``: what a network sees (``servo.OBSERVATIONS``)."""
    if conditions not in CONDITIONS:
        raise ValueError(f"conditions must be one of {CONDITIONS}, got {conditions!r}")
    if conditions == "ideal":
        return make_servo_task(name, split=split, seed=seed, compiled=False, observation=observation)
    return make_task(f"{name}_real", split=split, seed=seed, compiled=False, observation=observation)


def adaptive_grid(levels: tuple[float, ...] = ADAPTIVE_LEVELS, slopes: tuple[float, ...] = ADAPTIVE_SLOPES
                  ) -> list[AdaptiveGain]:
    """Every ``(l0, linf)`` pair of distinct ``levels`` with every slope magnitude, signed as ``l0 - linf``."""
    return [AdaptiveGain(at_zero=a, at_infinity=b, slope=math.copysign(slope, a - b))
            for a in levels for b in levels if a != b for slope in slopes]


def two_level_grid(far: tuple[float, ...] = TWO_LEVEL_FAR, near: tuple[float, ...] = TWO_LEVEL_NEAR,
                   switch: tuple[float, ...] = TWO_LEVEL_SWITCH) -> list[TwoLevelGain]:
    """Every ``(far, near, switch)`` with ``near < far``."""
    return [TwoLevelGain(far=f, near=n, switch=w) for f in far for n in near if n < f for w in switch]


def tuning_subset(task: ServoTask, n_tasks: int = TUNE_TASKS, *, seed: int = 0) -> ServoTask:
    """``task`` itself if it has at most ``n_tasks`` tasks, else a fixed random subset of that many."""
    if task.n_tasks <= n_tasks:
        return task
    rows = torch.randperm(task.n_tasks, generator=torch.Generator().manual_seed(seed))[:n_tasks]
    return task.subset(rows.sort().values)


def _rank(result: ClosedLoopResult) -> tuple[float, float]:
    """Closed-loop success first, fewer mean steps second (larger is better)."""
    return result.success_rate, -(math.inf if result.mean_steps is None else result.mean_steps)


def tune_gain(task: ServoTask, mode: str, gains: list[Gain] | tuple[Gain, ...], *, steps: int = 10
              ) -> tuple[Gain, ClosedLoopResult]:
    """The gain of ``gains`` whose :func:`closed_loop` on ``task`` succeeds most often, then in fewest mean steps.

    ``task`` is the tuning set (the training split, or :func:`tuning_subset`
    of it, under the conditions the controller is judged under); ties keep
    the earlier gain.
    """
    if not gains:
        raise ValueError("gains must not be empty")
    best: tuple[Gain, ClosedLoopResult] | None = None
    for gain in gains:
        result = closed_loop(task, InteractionController(task=task, mode=mode, gain=gain), steps=steps)
        if best is None or _rank(result) > _rank(best[1]):
            best = (gain, result)
    assert best is not None
    return best


@functools.lru_cache(maxsize=8)
def tuned_gains(name: str, *, conditions: str = "ideal", seed: int = 0, steps: int = 10,
                tune_tasks: int = TUNE_TASKS, split: str = "train", modes: tuple[str, ...] = tuple(DEPTH_MODES)
                ) -> dict[str, dict[str, tuple[Gain, ClosedLoopResult]]]:
    """Per mode of ``modes`` (:data:`DEPTH_MODES`): the ``constant`` (:data:`CONSTANT_GAINS`), ``adaptive``
    (:func:`adaptive_grid`) and ``two_level`` (:func:`two_level_grid`) gain tuned by :func:`tune_gain`
    on ``tune_tasks`` moves of ``split``, with their result there. Cached per process (each split of a
    distribution is judged with the same tuned gains)."""
    train = conditions_task(name, split=split, seed=seed, conditions=conditions)
    tuning = tuning_subset(train, tune_tasks, seed=seed)
    grids: dict[str, list[Gain]] = {"constant": [ConstantGain(g) for g in CONSTANT_GAINS],
                                    "adaptive": list(adaptive_grid()), "two_level": two_level_grid()}
    return {mode: {kind: tune_gain(tuning, mode, grid, steps=steps) for kind, grid in grids.items()}
            for mode in modes}


def gain_fields(gain: Gain) -> dict[str, Any]:
    if isinstance(gain, AdaptiveGain):
        return {"alpha": None, "gain": "adaptive", "adaptive": [gain.at_zero, gain.at_infinity, gain.slope]}
    if isinstance(gain, TwoLevelGain):
        return {"alpha": None, "gain": f"two-level {gain.label()}", "adaptive": None}
    return {"alpha": float(gain.value) if isinstance(gain, ConstantGain) else None, "gain": gain.label(),
            "adaptive": None}


def controller_table(name: str, *, split: str = "test", seed: int = 0, conditions: str = "ideal",
                     steps: int = 0, gains: tuple[Gain, ...] = (), tune: bool = False,
                     tune_tasks: int = TUNE_TASKS) -> list[dict[str, Any]]:
    """One row per controller: no move and every :data:`DEPTH_MODES` choice, undamped and ``_damped``.

    ``one_step``: eq. (1) after one move on ``split``; ``alpha`` of the damped
    variants is fitted on the training split (same conditions); with ``steps``
    the row also holds :func:`closed_loop`'s fields for that many steps.
    ``gains``: further rows ``<mode>_gain_<label>`` with those gains
    (:class:`ConstantGain`, :class:`AdaptiveGain`, :class:`TwoLevelGain`); ``tune``
    (needs ``steps``): rows ``<mode>_tuned_constant``, ``_tuned_adaptive`` and
    ``_tuned_two_level``, their gains tuned by :func:`tune_gain` on ``tune_tasks``
    moves of the training split of ``split``'s distribution (:data:`TUNING_SPLITS`:
    ``hard_train`` for ``hard``) over :data:`CONSTANT_GAINS`, :func:`adaptive_grid`
    and :func:`two_level_grid` (``tuned_on``: the split, those moves' success and
    mean steps). The gain-1 rows stay for reference.
    """
    if tune and not steps:
        raise ValueError("tune needs steps >= 1 (the gains are tuned for the closed loop)")
    task = conditions_task(name, split=split, seed=seed, conditions=conditions)
    train = task if split == "train" else conditions_task(name, split="train", seed=seed, conditions=conditions)
    head = {"task": name, "split": split, "seed": seed, "conditions": conditions}
    zero = torch.zeros(task.n_tasks, task.dof, dtype=task.dtype)
    rows = [{**head, "controller": "no_move", "alpha": 0.0, "gain": "0", "adaptive": None,
             "one_step": float(task.fitness_of_motion(zero))}]
    if steps:
        rows[0].update(asdict(closed_loop(task, lambda inputs: zero, steps=steps)))
    tuned = tuned_gains(name, conditions=conditions, seed=seed, steps=steps, tune_tasks=tune_tasks,
                        split=TUNING_SPLITS[split]) if tune else {}
    for mode in DEPTH_MODES:
        alpha = damped_alpha(train, interaction_motion(train, mode))
        motion = interaction_motion(task, mode)
        variants: list[tuple[str, Gain, dict[str, Any]]] = [
            (mode, ConstantGain(1.0), {}), (f"{mode}_damped", ConstantGain(alpha), {})]
        variants += [(f"{mode}_gain_{gain.label()}", gain, {}) for gain in gains]
        for kind, (gain, result) in tuned.get(mode, {}).items():
            variants.append((f"{mode}_tuned_{kind}", gain, {"tuned_on": {
                "split": TUNING_SPLITS[split], "tasks": min(tune_tasks, N_TASKS[task.dof, TUNING_SPLITS[split]]),
                "success_rate": result.success_rate,
                "mean_steps": result.mean_steps}}))
        for label, gain, extra in variants:
            row = {**head, "controller": label, **gain_fields(gain), **extra}
            # one step from the start image: the gain at that image's error norm
            seen = task.sense(task.start_features)
            lam = gain(torch.linalg.vector_norm(task.desired_features - seen, dim=-1))
            row["one_step"] = float(task.fitness_of_motion(lam[:, None] * motion))
            if steps:
                row.update(asdict(closed_loop(task, InteractionController(task=task, mode=mode, gain=gain),
                                              steps=steps)))
            rows.append(row)
    return rows
