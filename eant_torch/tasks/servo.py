"""Visuo-motor control ("Static Image-based Look-and-Move"), paper sections 2.1 and 5.

An eye-in-hand camera sees an object with 4 markers. A task pairs a start
pose with one of 29 teach poses; the network sees the image error (and some
context), outputs one relative camera movement, the simulated robot executes
it, and the fitness is eq. (1): ``F = -sqrt(mean_i(mean_j d_ij^2 + b_i))``.
Scene, calibration and constants: ``docs/servo.md``; geometry: ``camera.py``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from eant_torch.tasks import camera
from eant_torch.tasks.base import BuiltFromArguments, checked_weights
from eant_torch.genome.compiler import CompiledNetwork
from eant_torch.genome.initial import Layered
from eant_torch.genome.linear import INPUT, Genome
from eant_torch.tasks.ibvs_kernel import mean_matrix_commands
from eant_torch.tasks.sensing import Conditions, Disturbances
from eant_torch.tasks.servo_kernel import INPUT_SCALE, INVALID_PENALTY, MoveErrors, output_scale, sanitise
from eant_torch.tasks.servo_loop import NetworkPlan, filled_weights, fused_closed_loop
from eant_torch.tasks.servo_scene import (  # noqa: F401 (re-exported: the task's public names)
    ALL_SPLITS, DEFAULT_PARAMS, HARD_SPLITS, MARKERS, N_TASKS, N_TEACH, SPLITS, Scene, SceneParams, build_scene,
    rms_error, scene, teach_points,
)

TASK_NAMES = {"servo3dof": 3, "servo6dof": 6}
IO_SIZES = {3: (10, 3), 6: (16, 6)}  # the network's inputs and outputs per DOF (the paper's)
# Output and input scales, clamping and the NaN penalty of the robot: servo_kernel.py.

OBJECTIVES = ("one_step", "closed_loop", "closed_loop_log", "closed_loop_task_log", "closed_loop_success")
LOG_OBJECTIVES = ("closed_loop_log", "closed_loop_task_log", "closed_loop_success")
LOG_FLOOR = 1e-12  # mm: the log objectives' floor under an RMS error (none is reached with sensing noise)
LOOPS = ("stepwise", "fused")  # how a closed loop runs a CompiledNetwork (closed_loop_fitness)
OBSERVATIONS = {
    "paper": "the paper's inputs: y* - y and, 3 DOF, two marker distances of y, 6 DOF, y",
    "ibvs": "the paper's inputs and the mean-matrix IBVS command L^+ (y* - y) at gain 1 (dof more inputs)",
}
SIM_DTYPES = {"float32": torch.float32, "float64": torch.float64}  # the config's names of the simulation dtype


def _is_integer(tensor: Tensor) -> bool:
    return not (tensor.dtype == torch.bool or tensor.is_floating_point() or tensor.is_complex())


class _PerMove:
    """A per-move tensor of a :class:`ServoTask` (one row per task, or None). A full task holds it as
    an attribute; a subset gathers its rows from the full task's on first use, since evaluating
    candidates on a fresh subset every generation needs none of them (only inputs and kernel columns)."""

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    def __get__(self, task: ServoTask | None, owner: type | None = None) -> Any:
        if task is None:
            return self
        full, rows = task._source
        value = getattr(full, self.name)
        value = None if value is None else value.index_select(0, rows)
        task.__dict__[self.name] = value  # the next read finds it in the instance
        return value


PER_MOVE = ("teach_index", "start_rotation", "marker_points", "teach_points", "true_focal_length",
            "start_features", "desired_features")


def _subset_of(task: ServoTask, indices: list[int]) -> ServoTask:
    """Unpickle a :meth:`ServoTask.subset` (``task`` arrives rebuilt from its arguments, once per process)."""
    return task.subset(indices)


class ServoTask(BuiltFromArguments):
    """One split of the visuo-motor control task (``Task`` protocol): 3 or 6 DOF.

    ``inputs [s, n_inputs]`` (float32) is what a network sees at the start
    poses: 3 DOF ``y* - y`` and the two diagonal marker distances of ``y``
    (10), 6 DOF ``y* - y`` and ``y`` (16), all in mm times
    :data:`INPUT_SCALE`; ``observation="ibvs"``: then also the IBVS command
    (:meth:`ibvs_command`, :data:`OBSERVATIONS`). A network output ``u [..., s, dof]`` is a relative
    camera movement in units of ``output_scale`` (mm, rad per unit).
    Simulation tensors (``marker_points`` etc.) use ``dtype`` (``task.dtype``
    in the config, ``float64`` by default; ``float32`` is faster on 6 DOF with fitness
    within 3e-7 relative, measured in docs/servo.md). The fitness
    runs through the fused kernel of ``servo_kernel.py``, compiled with
    ``torch.compile`` at the first evaluation in each process (some seconds;
    ``compiled=False`` runs it eagerly, slower but with no start-up cost).
    The task pickles as its arguments (:class:`BuiltFromArguments`); scenes
    are cached per process, so building the same split twice costs nothing.

    ``objective``: ``"one_step"`` (the paper's eq. (1) after one move) or
    ``"closed_loop"``: eq. (1) after each of ``steps`` look-and-move steps,
    averaged over the steps, or ``"closed_loop_log"``: the mean over the steps of
    ``-log(-F_k)``, or ``"closed_loop_task_log"``: the mean over the steps and
    the tasks of each task's log error, or ``"closed_loop_success"``: the mean
    over the tasks of the log of the error that decides each one's success
    (see :meth:`closed_loop_fitness`); ``loop="fused"``
    runs it through the fused loop of ``servo_loop.py`` (one compiled loop
    for every network structure, 1.6 to 1.8 times as fast as ``"stepwise"``).
    ``feature_noise`` .. ``turn_noise``: realistic sensing and actuation
    (``sensing.py``; all 0, the default, is the paper's ideal setup).
    ``split="hard"`` (6 DOF): large rotations and depth changes (``servo_scene.py``);
    ``split="hard_train"``: 58,677 moves drawn the same way from a stream of their own, to train on.
    :meth:`subset` gives the same task on a subsample of its moves (CMA-ES
    candidates scored on a fresh subsample each generation: ``exploitation.subsample``).
    """

    teach_index, start_rotation, marker_points, teach_points, true_focal_length, start_features, desired_features = (
        _PerMove() for _ in PER_MOVE)

    def __init__(
        self, *, dof: int = 3, split: str = "train", seed: int = 0, dtype: torch.dtype | str = "float64",
        params: SceneParams = DEFAULT_PARAMS, compiled: bool = True, objective: str = "one_step", steps: int = 10,
        one_step_weight: float = 0.0, log_floor: float = 0.0, feature_noise: float = 0.0, focal_error: float = 0.0,
        gain_error: float = 0.0, move_noise: float = 0.0, turn_noise: float = 0.0, loop: str = "stepwise",
        observation: str = "paper",
    ):
        if dof not in (3, 6):
            raise ValueError(f"dof must be 3 or 6, got {dof!r}")
        if split not in ALL_SPLITS or (dof, split) not in N_TASKS:
            raise ValueError(f"split must be one of {[s for d, s in N_TASKS if d == dof]} for {dof} DOF, got {split!r}")
        dtype = SIM_DTYPES.get(dtype, dtype) if isinstance(dtype, str) else dtype
        if dtype not in (torch.float32, torch.float64):
            raise ValueError(f"task.dtype must be float32 or float64, got {dtype!r}")
        if objective not in OBJECTIVES:
            raise ValueError(f"task.objective must be one of {OBJECTIVES}, got {objective!r}")
        if not (isinstance(steps, int) and not isinstance(steps, bool) and steps >= 1):
            raise ValueError(f"task.steps must be an integer >= 1, got {steps!r}")
        if loop not in LOOPS:
            raise ValueError(f"task.loop must be one of {LOOPS}, got {loop!r}")
        if observation not in OBSERVATIONS:
            raise ValueError(f"task.observation must be one of {sorted(OBSERVATIONS)}, got {observation!r}")
        if objective == "closed_loop_success" and loop == "fused":
            raise ValueError("task.objective=closed_loop_success runs in the stepwise loop only: set task.loop=stepwise")
        if observation != "paper" and loop == "fused":
            raise ValueError(f"task.observation={observation} runs in the stepwise loop only: set task.loop=stepwise")
        if not (isinstance(one_step_weight, (int, float)) and not isinstance(one_step_weight, bool)
                and 0.0 <= one_step_weight <= 1.0):
            raise ValueError(f"task.one_step_weight must be a number in [0, 1], got {one_step_weight!r}")
        if not (isinstance(log_floor, (int, float)) and not isinstance(log_floor, bool)
                and math.isfinite(log_floor) and log_floor >= 0.0):
            raise ValueError(f"task.log_floor must be a finite number >= 0 (mm), got {log_floor!r}")
        self.conditions = Conditions(feature_noise=feature_noise, focal_error=focal_error, gain_error=gain_error,
                                     move_noise=move_noise, turn_noise=turn_noise)
        data = scene(dof, split, int(seed), params)
        self.dof, self.split, self.seed, self.dtype, self.params = dof, split, int(seed), dtype, params
        self.objective, self.steps, self.one_step_weight = objective, steps, float(one_step_weight)
        self.log_floor = float(log_floor)
        self.loop, self.observation = loop, observation
        self.n_inputs, self.n_outputs = IO_SIZES[dof]
        self.n_inputs += dof if observation == "ibvs" else 0
        self.n_tasks = len(data.start_points)
        self.lateral = data.lateral
        self.start_rotation = data.rotation
        self.focal_length = camera.FOCAL_LENGTH  # nominal: what controllers may know
        self.output_scale = output_scale(dof, dtype)
        self.teach_index = data.teach_index
        self.marker_points = data.start_points.to(dtype)
        self.teach_points = data.teach_points.to(dtype)
        self.disturbances = Disturbances(
            conditions=self.conditions, dof=dof, split_index=ALL_SPLITS.index(split), seed=self.seed,
            start_features=camera.project(data.start_points), desired_features=camera.project(data.teach_points),
        )
        factor = self.disturbances.focal_factor
        self.true_focal_length = None if factor is None else (camera.FOCAL_LENGTH * factor).to(dtype)  # [s]
        self.start_features = self.project(self.marker_points)
        self.desired_features = self.project(self.teach_points)
        self.inputs = self.observe(self.sense(self.start_features)).float()
        self._inputs = {torch.float32: self.inputs}
        self._noise: dict[int, Tensor | None] = {}
        self._loop: dict[str, Any] = {}  # the fused closed loop's per-task rows (servo_loop.py)
        self._errors = MoveErrors(points=self.marker_points, desired=self.desired_features,
                                  focal=self.true_focal_length, compiled=compiled)
        self._source: tuple[ServoTask, Tensor] | None = None  # a subset: the full task and these tasks' rows in it

    def __repr__(self) -> str:
        extra = "" if self.objective == "one_step" else f", objective={self.objective!r}, steps={self.steps}"
        extra += f", one_step_weight={self.one_step_weight}" if self.objective != "one_step" and self.one_step_weight else ""
        extra += f", log_floor={self.log_floor}" if self.objective in LOG_OBJECTIVES and self.log_floor else ""
        extra += "" if self.observation == "paper" else f", observation={self.observation!r}"
        extra += "" if self.conditions.ideal else f", {self.conditions}"
        extra += "" if self._source is None else f", subset of {self._source[0].n_tasks}"
        return f"ServoTask(dof={self.dof}, split={self.split!r}, seed={self.seed}, n_tasks={self.n_tasks}{extra})"

    # --------------------------------------------------------------- subsets
    def subset(self, indices: Any) -> ServoTask:
        """The same task on the tasks ``indices`` of this one only: eq. (1) averages over those tasks.

        For evaluating CMA-ES candidates on a subsample of the training moves
        (``exploitation.subsample``): ``task.subset(idx).evaluate(net, W)`` is eq. (1) (one step
        or closed loop) over tasks ``idx`` (1-D integers in ``[0, n_tasks)``,
        any order; in order and complete it is bit for bit the full fitness).
        Every task keeps its own start and teach pose, true focal length,
        gains and per-look noise draws, so a subset's fitness is exactly the
        full set's per-task errors averaged over ``idx``. Cheap enough for
        every generation: it gathers the network inputs and the kernel's
        columns of those tasks, and the other per-move tensors (poses,
        features) only when they are read (nothing is regenerated or
        redrawn); it builds no new kernel, and compiled graphs are
        per task count, so a fixed subsample size compiles once and every
        later subset of that size reuses the graph. A subset pickles as this
        task's arguments plus ``indices`` (workers build the full set once).
        ``subset`` of a subset indexes into the subset.
        """
        rows = torch.as_tensor(indices)
        if rows.dim() != 1 or len(rows) == 0 or not _is_integer(rows):
            raise ValueError(f"indices must be a non-empty 1-D sequence of task indices, got {rows.dtype} "
                             f"{tuple(rows.shape)}")
        rows = rows.long()
        if int(rows.min()) < 0 or int(rows.max()) >= self.n_tasks:
            raise ValueError(f"indices must lie in [0, {self.n_tasks}), got {int(rows.min())} to {int(rows.max())}")
        sub = object.__new__(type(self))
        sub.__dict__.update((name, value) for name, value in self.__dict__.items() if name not in PER_MOVE)
        sub._source = (self, rows) if self._source is None else (self._source[0], self._source[1][rows])
        sub.n_tasks = len(rows)
        sub.disturbances = self.disturbances.subset(rows)
        # index_select: a third of the time of tensor[rows] for these row gathers
        sub._inputs = {dtype: inputs.index_select(0, rows) for dtype, inputs in self._inputs.items()}
        sub.inputs, sub._noise, sub._loop = sub._inputs[torch.float32], {}, {}
        sub._errors = self._errors.subset(rows)  # the per-move tensors (PER_MOVE) are gathered when read
        return sub

    def __reduce__(self):
        if self._source is None:
            return super().__reduce__()
        return _subset_of, (self._source[0], self._source[1].tolist())

    # ------------------------------------------------------------ simulation
    def observe(self, features: Tensor) -> Tensor:
        """Network inputs for image features ``[..., s, 8]`` (same dtype as ``features``): :data:`OBSERVATIONS`."""
        error = self.desired_features.to(features.dtype) - features
        if self.dof == 3:
            image = features.unflatten(-1, (4, 2))
            context = torch.linalg.vector_norm(image[..., :2, :] - image[..., 2:, :], dim=-1)
        else:
            context = features
        inputs = torch.cat([error, context], dim=-1) * INPUT_SCALE
        if self.observation == "ibvs":
            return torch.cat([inputs, self.ibvs_command(features).to(features.dtype)], dim=-1)
        return inputs

    def _with_command(self, inputs: Tensor) -> Tensor:
        """The paper's ``inputs [..., s, n]`` (the stepwise loop's, made by the kernel) followed by the IBVS
        command of the image they were made of (``y = y* - (y* - y)``)."""
        seen = self.desired_features.to(torch.float64) - inputs[..., :8].to(torch.float64) / INPUT_SCALE
        return torch.cat([inputs, self.ibvs_command(seen).to(inputs.dtype)], dim=-1)

    def mean_matrix(self, features: Tensor) -> Tensor:
        """Malis' mean interaction matrix ``(L(y, Z*) + L*) / 2`` ``[..., s, 8, dof]`` per unit of ``u``.

        ``L(y, Z*)`` at the seen features ``y [..., s, 8]`` and the taught
        depths ``Z*``, ``L*`` at the taught features; both with the nominal
        focal length: what a controller without depth sensing can build.
        """
        desired, taught = self.desired_features.to(features.dtype), self.teach_points[..., 2].to(features.dtype)
        seen_depth = taught.expand(*features.shape[:-1], taught.shape[-1])
        matrix = 0.5 * (camera.interaction_matrix(features, seen_depth, self.dof, self.focal_length)
                        + camera.interaction_matrix(desired, taught, self.dof, self.focal_length))
        return matrix * self.output_scale.to(features.dtype)

    def ibvs_command(self, features: Tensor) -> Tensor:
        """The mean-matrix IBVS command ``u = L^+ (y* - y)`` ``[..., s, dof]`` at gain 1 for seen features (float64).

        :meth:`mean_matrix` solved in the least-squares sense by the compiled
        normal equations of ``ibvs_kernel.py`` (a singular one by an SVD: the
        least-norm solution). ``observation="ibvs"`` shows it to the network
        beside the paper's inputs, so that a network can start as a tuned IBVS
        and learn what to change.
        """
        features = features.to(torch.float64)
        desired = self.desired_features.to(torch.float64)
        commands, singular = mean_matrix_commands(features, desired, self.teach_points[..., 2],
                                                  focal=self.focal_length, scale=self.output_scale)
        if singular.any():
            matrix = self.mean_matrix(features)[singular]
            commands[singular] = torch.linalg.lstsq(matrix, (desired - features)[singular][..., None],
                                                    driver="gelsd").solution[..., 0]
        return commands

    def project(self, points: Tensor) -> Tensor:
        """Image features ``[..., s, 8]`` of marker points ``[..., s, 4, 3]`` through each task's true camera."""
        if self.true_focal_length is None:
            return camera.project(points, self.focal_length)
        return camera.project(points, self.true_focal_length.to(points.dtype)[:, None, None])

    def sense(self, features: Tensor, look: int = 0) -> Tensor:
        """What the camera reports at look ``look`` (0: the start image): ``features`` plus that look's noise."""
        noise = self.disturbances.feature_noise(look)
        return features if noise is None else features + noise.to(features.dtype)

    def actuate(self, u: Tensor, look: int = 0) -> Tensor:
        """The command the robot actually executes after look ``look`` (controller units; ``u`` if ideal).

        ``u x gain + noise / output_scale``: the per-task gain error and this
        move's additive noise; NaN and infinite components stay what they were.
        """
        if not self.conditions.actuation:
            return u
        gain, noise = self.disturbances.gain, self.disturbances.move_noise(look)
        executed = u.to(self.dtype)
        if gain is not None:
            executed = executed * gain.to(self.dtype)
        if noise is not None:
            executed = executed + (noise.to(self.dtype) / self.output_scale)
        return executed

    def motion(self, u: Tensor, look: int = 0) -> tuple[Tensor, Tensor]:
        """Physical camera moves ``[..., s, dof]`` (mm, rad) for outputs ``u``, and which had a NaN.

        The robot executes ``actuate(u, look)``, clamps every component to
        +-MAX_MOVE (``inf`` included) and wraps angles to [-pi, pi); a command
        with a NaN component is not executed (zero move) and marked invalid.
        """
        u = torch.as_tensor(u, dtype=self.dtype)
        if u.shape[-2:] != (self.n_tasks, self.dof):
            raise ValueError(f"u must have shape [..., {self.n_tasks}, {self.dof}], got {tuple(u.shape)}")
        moves, invalid = sanitise(self.actuate(u, look), self.output_scale)
        if self.dof == 6:
            moves = torch.cat([moves[..., :3], camera.wrap_angle(moves[..., 3:])], dim=-1)
        return moves, torch.zeros(moves.shape[:-1], dtype=torch.bool) if invalid is None else invalid

    def step(self, u: Tensor, points: Tensor | None = None, look: int = 0) -> tuple[Tensor, Tensor, Tensor]:
        """Execute ``u`` from ``points`` (default: the start poses) after look ``look``.

        Returns (new points, their true features, badness); ``look`` picks the
        move's actuation noise (and :meth:`sense` the next image's: ``look + 1``).
        """
        points = self.marker_points if points is None else points
        moves, invalid = self.motion(u, look)
        moved = camera.move_points(points, moves)
        features = self.project(moved)
        bad = camera.badness(moved, features) + INVALID_PENALTY * invalid.to(self.dtype)
        return moved, features, bad

    def move(self, u: Tensor, points: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """Image features ``[..., s, 8]`` and badness ``[..., s]`` after executing ``u``."""
        _, features, bad = self.step(u, points)
        return features, bad

    def task_errors(self, features: Tensor, badness: Tensor, desired: Tensor | None = None) -> Tensor:
        """Per task ``mean_j d_j^2 + b`` (mm^2), the summand of eq. (1)."""
        desired = self.desired_features if desired is None else desired
        return (features - desired).square().unflatten(-1, (-1, 2)).sum(-1).mean(-1) + badness

    def errors_of_motion(self, u: Tensor) -> Tensor:
        """``task_errors`` after executing ``u [..., s, dof]`` from the start poses, shape ``[..., s]``.

        The fused kernel of ``servo_kernel.MoveErrors``: equal to
        ``task_errors(*move(u))`` up to rounding, many times faster.
        """
        return self._errors(self._checked_motion(u))

    def _checked_motion(self, u: Tensor) -> Tensor:
        u = torch.as_tensor(u)
        if u.shape[-2:] != (self.n_tasks, self.dof) or not u.is_floating_point():
            raise ValueError(f"u must be a float tensor of shape [..., {self.n_tasks}, {self.dof}], "
                             f"got {u.dtype} {tuple(u.shape)}")
        return self.actuate(u)

    def fitness_of_motion(self, u: Tensor) -> Tensor:
        """Eq. (1) for outputs ``u [..., s, dof]``: ``-sqrt(mean_i(mean_j d_ij^2 + b_i))``, shape ``[...]``.

        The one-step fitness of commands made at the start image (look 0).
        """
        return self._errors.fitness(self._checked_motion(u))

    def evaluate(self, net: nn.Module, weights: Tensor) -> Tensor:
        """Fitness ``[P]`` (float64) of weight rows ``W [P, n_weights]``, all tasks in one batch.

        One step: calls ``net(inputs, weights=W)`` once (inputs and ``W`` in the
        network's dtype) and simulates the ``[P, s, dof]`` moves; closed loop:
        :meth:`closed_loop_fitness`.
        """
        weights = checked_weights(net, weights, n_inputs=self.n_inputs, n_outputs=self.n_outputs,
                                  task=f"the {self.dof} DOF servo task")
        if self.objective != "one_step":
            return self.closed_loop_fitness(net, weights)
        dtype = weights.dtype
        with torch.no_grad():
            outputs = net(self.inputs_as(dtype), weights=weights)
        return self.fitness_of_motion(outputs).to(torch.float64)

    def closed_loop_fitness(self, net: nn.Module, weights: Tensor, *, fused: bool | None = None) -> Tensor:
        """``(1 - w) (1/K) sum_k F_k + w F_1`` ``[P]`` (float64): eq. (1) after each of ``K = steps`` steps, averaged.

        Every candidate starts at every start pose; at look ``k`` it sees
        :meth:`sense` of its current image, and its command is executed with
        that move's actuation error. Averaging the per-step fitness (not the
        final one alone) rewards converging fast, and a controller that stalls
        at an error pays it at every remaining step; with ``K = 1`` it is the
        one-step fitness. ``w = one_step_weight`` (default 0) weighs the first
        step, the paper's one-step fitness, beside the average: a controller
        then pays for a poor first move even where later steps correct it.
        ``objective="closed_loop_log"`` averages ``-log(-F_k)`` (the log of each
        step's RMS error, in mm) instead: the first moves' errors are some 100
        times the last ones', so the plain mean ignores the precision at the
        goal that decides success; on a log scale halving the error counts the
        same at every step. ``log_floor`` (mm) counts a step's RMS error below it
        as the floor itself: precision beyond it earns nothing, so the objective
        rewards reaching it in fewer steps rather than filtering the sensing noise
        at the goal. ``objective="closed_loop_task_log"`` averages each task's own
        ``-log(max(RMS_i, log_floor))`` over the tasks and steps: eq. (1) is an
        RMS over the tasks, so a few tasks that lose a marker dominate it; on
        each task's log scale they count as one task each.
        ``objective="closed_loop_success"`` (stepwise loop only) scores each task
        once, by the error that decides its success: the final one, or the
        largest error of an earlier step with badness where that is larger (a
        lost marker fails the task wherever it happens), as
        ``-log(max(RMS_i, log_floor))`` averaged over the tasks; how fast a task
        converges does not count, only where it ends and whether it got there.
        With ``fused`` (default: ``loop == "fused"``) a :class:`CompiledNetwork`
        runs through the fused loop of ``servo_loop.py`` (network, actuation,
        move and next image of all K steps in one compiled loop over blocks of
        tasks); other networks, and ``fused=False``, through the
        reference loop: ``K`` network
        passes (``net.step``, so recurrent state is carried from step to step) and ``K`` fused kernel
        calls for the whole population, each of which also makes the next
        image's network inputs (``MoveErrors.step``: the poses, features and
        inputs never leave the kernel's layout). Both give the same numbers up
        to rounding. ``weights`` in the network's dtype.
        """
        if (self.loop == "fused" if fused is None else fused) and isinstance(net, CompiledNetwork):
            if self.observation != "paper":
                raise ValueError(f"task.observation={self.observation} runs in the stepwise loop only")
            return self._combined(list(self._fused_fitness(net, weights)))
        dtype = weights.dtype
        inputs, pose, state = self.inputs_as(dtype), None, None
        per_step, deciding = [], None
        stepper = getattr(net, "step", None)
        with torch.no_grad():
            for look in range(self.steps):
                if stepper is not None:
                    outputs, state = stepper(inputs, state, weights)
                else:
                    outputs = net(inputs, weights=weights)
                commands = self.actuate(outputs, look)
                if look + 1 < self.steps:  # the kernel also makes the next image's inputs
                    step = self._errors.step(commands, pose, noise=self._noise_rows(look + 1), dtype=dtype)
                    errors, fitness, pose = step.errors, step.fitness, step.pose
                    inputs = self._with_command(step.inputs) if self.observation == "ibvs" else step.inputs
                    if self.objective == "closed_loop_success":  # a bad step's error decides its task
                        bad = torch.where(step.badness > 0.0, errors, 0.0)
                        deciding = bad if deciding is None else torch.maximum(deciding, bad)
                else:
                    errors, fitness = self._errors.last_step(commands, pose)
                if self.objective == "closed_loop_task_log":  # as the fused loop: the tasks' mean log RMS
                    fitness = self._mean_log_rms(errors)
                per_step.append(fitness.to(torch.float64))
        if self.objective == "closed_loop_success":
            return self._mean_log_rms(errors if deciding is None else torch.maximum(errors, deciding))
        return self._combined(per_step)

    def _mean_log_rms(self, errors: Tensor) -> Tensor:
        """``-log(max(RMS_i, floor))`` ``[P]`` averaged over the tasks, from per-task errors ``[P, s]`` (mm^2)."""
        return -0.5 * errors.to(torch.float64).clamp_min(self._floor ** 2).log().mean(dim=-1)

    def _combined(self, per_step: list[Tensor]) -> Tensor:
        """The closed-loop fitness ``[P]`` from eq. (1) after each step (``K`` tensors ``[P]``, float64)."""
        if self.objective == "closed_loop_log":  # the task log objective's steps come out of the loop as logs
            per_step = [-torch.log((-fitness).clamp_min(self._floor)) for fitness in per_step]
        total = per_step[0].clone()
        for fitness in per_step[1:]:  # step by step, in one fixed order
            total += fitness
        return (1.0 - self.one_step_weight) * total / self.steps + self.one_step_weight * per_step[0]

    @property
    def _floor(self) -> float:
        """The log objectives' floor under an RMS error (mm): ``log_floor``, or :data:`LOG_FLOOR` where that is 0."""
        return max(self.log_floor, LOG_FLOOR)

    def _fused_fitness(self, net: CompiledNetwork, weights: Tensor) -> Tensor:
        """Eq. (1) after each step ``[K, P]`` (float64) through ``servo_loop.fused_closed_loop``; for
        ``closed_loop_task_log`` each step's mean over the tasks of their log errors."""
        if "inputs" not in self._loop or self._loop["inputs"].dtype != weights.dtype:
            full, rows = (self, None) if self._source is None else self._source
            block = full._loop_block()
            self._loop["columns"] = (block if rows is None else block.index_select(0, rows)).t().contiguous()
            self._loop["inputs"] = self.inputs_as(weights.dtype).t().contiguous()
        with torch.no_grad():
            return fused_closed_loop(
                NetworkPlan.cached(net), filled_weights(net, weights), self._loop["inputs"], self._errors.rows,
                self._errors.target, self._errors.focal, self._loop["columns"], steps=self.steps,
                task_log_floor=self._floor if self.objective == "closed_loop_task_log" else None)

    def _loop_block(self) -> Tensor:
        """The fused loop's per-task rows ``[s, dof (1 + K) + 2M K]`` (simulation dtype, made once per full
        task): the actuation gain, each move's noise in controller units, each look's image noise (look 0's
        columns unused), in the order a subset gathers them (one ``index_select``, one transpose)."""
        if "block" not in self._loop:
            gain = self.disturbances.gain
            parts = [torch.ones(self.n_tasks, self.dof, dtype=self.dtype) if gain is None else gain.to(self.dtype)]
            moves = [self.disturbances.move_noise(look) for look in range(self.steps)]
            looks = [self.disturbances.feature_noise(look) for look in range(self.steps)]
            zeros_moves = torch.zeros(self.n_tasks, self.dof, dtype=self.dtype)
            zeros_looks = torch.zeros(self.n_tasks, 2 * len(MARKERS), dtype=self.dtype)
            parts += [zeros_moves if m is None else m.to(self.dtype) / self.output_scale for m in moves]
            parts += [zeros_looks if f is None else f.to(self.dtype) for f in looks]
            self._loop["block"] = torch.cat(parts, dim=1)
        return self._loop["block"]

    def _noise_rows(self, look: int) -> Tensor | None:
        """The feature noise of look ``look`` as the kernel reads it, ``[8, s]`` in ``dtype`` (cached)."""
        if look not in self._noise:
            noise = self.disturbances.feature_noise(look)
            self._noise[look] = None if noise is None else noise.to(self.dtype).t().contiguous()
        return self._noise[look]

    def inputs_as(self, dtype: torch.dtype) -> Tensor:
        """:attr:`inputs` in ``dtype`` (converted once, then cached)."""
        if dtype not in self._inputs:
            self._inputs[dtype] = self.observe(self.sense(self.start_features.to(torch.float64))).to(dtype)
        return self._inputs[dtype]

    # --------------------------------------------------------------- analysis
    def no_move_fitness(self) -> float:
        """Fitness of a controller that never moves (the paper's -0.85 for 3 DOF)."""
        return float(self.fitness_of_motion(torch.zeros(self.n_tasks, self.dof, dtype=self.dtype)))

    def image_jacobian(self, points: Tensor | None = None) -> Tensor:
        """Exact-depth Image Jacobian ``[s, 8, dof]`` at ``points`` (default: start), per unit of ``u``."""
        points = self.marker_points if points is None else points
        return camera.image_jacobian(points, self.dof, self.focal_length) * self.output_scale

    def exact_motion(self) -> Tensor:
        """The ``u [s, dof]`` that takes every start pose exactly to its teach pose."""
        start, teach = self.marker_points, self.teach_points
        mean_s, mean_t = start.mean(dim=1, keepdim=True), teach.mean(dim=1, keepdim=True)
        # Kabsch: start = R teach + t; the move (t, R) then maps start points back onto teach points.
        left, _, right_t = torch.linalg.svd((start - mean_s).transpose(1, 2) @ (teach - mean_t))
        sign = torch.linalg.det(left @ right_t)
        flip = torch.diag_embed(torch.stack([torch.ones_like(sign), torch.ones_like(sign), sign], dim=-1))
        rotation = left @ flip @ right_t
        translation = mean_s[:, 0] - (rotation @ mean_t.transpose(1, 2))[..., 0]
        if self.dof == 3:
            return translation / self.output_scale
        return torch.cat([translation, camera.euler_angles(rotation)], dim=-1) / self.output_scale


def ibvs_network(task: ServoTask, gain: float, *, schedule: float | None = None, hidden: int = 0,
                 seed: int = 0) -> Genome:
    """A network of an ``observation="ibvs"`` task that is IBVS at the constant ``gain``.

    Output ``k`` reads every component ``j`` of the IBVS command, with weight
    ``gain`` where ``j == k`` and 0 elsewhere: a start from which CMA-ES or
    EANT learns what to change. ``schedule``: each output also reads a tanh
    neuron on its own component, ``tanh(schedule * command_k)``, with weight 0
    (a gain that can bend with the command's size). ``hidden``: instead, a
    fully connected layer of that many tanh neurons beside the direct
    connections, as ``Layered`` builds it (the outputs then read every input),
    its input weights drawn N(0, 1 / n_inputs) over each input's standard
    deviation on the task's moves (``seed``), its output weights 0.
    """
    if task.observation != "ibvs":
        raise ValueError(f"ibvs_network needs a task with observation='ibvs', got {task.observation!r}")
    if schedule is not None and hidden:
        raise ValueError("ibvs_network takes a schedule or a hidden layer, not both")
    first = task.n_inputs - task.dof  # the command's inputs come after the paper's
    if hidden:
        genome = Layered(hidden=hidden, direct=True).build(n_inputs=task.n_inputs, n_outputs=task.n_outputs)
        spread = task.inputs_as(torch.float64).std(dim=0).clamp_min(1e-12).numpy()
        rng, parents, weights = np.random.default_rng(seed), genome.parents(), genome.weights.copy()
        for g in np.flatnonzero(genome.kind == INPUT):
            reader, source = int(genome.ref[parents[g]]), int(genome.ref[g])
            if reader >= task.dof:  # a hidden neuron
                weights[g] = rng.normal() / math.sqrt(task.n_inputs) / spread[source]
            elif source == first + reader:
                weights[g] = gain
        return genome.with_weights(weights)
    genes: list[dict[str, Any]] = []
    for k in range(task.dof):
        reads = [(first + j, float(gain) if j == k else 0.0) for j in range(task.dof)]
        genes.append({"kind": "neuron", "id": k, "inputs": len(reads) + (schedule is not None),
                      "activation": "linear", "weight": 1.0})
        if schedule is not None:
            genes += [{"kind": "neuron", "id": task.dof + k, "inputs": 1, "activation": "tanh", "weight": 0.0},
                      {"kind": "input", "input": first + k, "weight": float(schedule)}]
        genes += [{"kind": "input", "input": i, "weight": w} for i, w in reads]
    return Genome.from_genes(genes, n_inputs=task.n_inputs, n_outputs=task.n_outputs)


def make_servo_task(name: str, *, split: str = "train", seed: int = 0, dtype: torch.dtype = torch.float64,
                    compiled: bool = True, **options: Any) -> ServoTask:
    """The task ``servo3dof`` or ``servo6dof`` for one split; ``options``: further :class:`ServoTask` keys."""
    if name not in TASK_NAMES:
        raise ValueError(f"name must be one of {sorted(TASK_NAMES)}, got {name!r}")
    return ServoTask(dof=TASK_NAMES[name], split=split, seed=seed, dtype=dtype, compiled=compiled, **options)


def make_servo_splits(
    name: str, *, seed: int = 0, dtype: torch.dtype = torch.float64, compiled: bool = True
) -> tuple[ServoTask, ServoTask]:
    """``(train, test)`` for one seed; the test split is for reporting only."""
    return tuple(make_servo_task(name, split=split, seed=seed, dtype=dtype, compiled=compiled)  # type: ignore[return-value]
                 for split in SPLITS)
