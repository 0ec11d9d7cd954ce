"""The robot's one-step execution and the fused kernel behind the servo fitness.

A network output ``u [..., s, dof]`` is a command in controller units; the
robot scales it to a physical camera move (mm, rad), clamps every component
to ``+-MAX_MOVE`` and does not execute a command with a NaN component (it
costs ``INVALID_PENALTY`` instead). :class:`MoveErrors` turns commands into
the per-task summand of eq. (1), ``mean_j d_j^2 + b``, and eq. (1) itself,
in one fused elementwise pass over all candidate-task pairs
(``torch.compile``; the same code runs eagerly, in cache-sized chunks, where
compiling is unavailable or switched off). The kernel is the plain geometry
of ``camera.move_points``, ``camera.project`` and ``camera.badness``,
badness included, so it equals ``task_errors(*move(u))`` up to rounding.
"""

from __future__ import annotations

import os
import types
import warnings
from collections.abc import Callable
from typing import NamedTuple

import torch
from torch import Tensor

from eant_torch.tasks import camera

TRANSLATION_SCALE = 50.0  # mm of camera movement per unit of network output
ROTATION_SCALE = 0.25  # rad per unit of network output (6 DOF)
MAX_MOVE = 2000.0  # the robot clamps each commanded component to +-this (mm; rad, before wrapping)
INVALID_PENALTY = 1000.0  # mm^2 of badness for a command with a NaN component (not executed)
EAGER_CHUNK = 32_768  # candidate-task pairs per chunk of the eager kernel (keeps it in cache)
INPUT_SCALE = 1.0  # network inputs are image quantities in mm times this
COMPILE_ENV = "EANT_TORCH_COMPILE"  # set to 0 to run the eager kernel everywhere


def _scales(dof: int) -> list[float]:
    return [TRANSLATION_SCALE] * 3 + [ROTATION_SCALE] * (dof - 3)


def output_scale(dof: int, dtype: torch.dtype = torch.float64) -> Tensor:
    """Physical units per unit of network output, ``[dof]``: mm for translations, rad for rotations."""
    return torch.tensor(_scales(dof), dtype=dtype)


def sanitise(u: Tensor, scale: Tensor) -> tuple[Tensor, Tensor | None]:
    """Scaled, clamped moves (angles unwrapped) and the NaN mask (None: no NaN); NaN rows become 0."""
    moves = (u * scale).clamp_(-MAX_MOVE, MAX_MOVE)  # +-inf is clamped too
    if not torch.isnan(moves.sum()):
        return moves, None
    invalid = torch.isnan(moves).any(dim=-1)
    return torch.where(invalid[..., None], 0.0, moves), invalid


def _errors(commands: Tensor | list[Tensor], points: Tensor, target: Tensor, shared_depth: bool = False,
            focal: Tensor | None = None, keep: bool = False, offset: Tensor | None = None
            ) -> Tensor | tuple[Tensor, list[Tensor], list[Tensor]]:
    """Per-pair ``mean_j d_j^2 + b`` ``[P, n]`` for ``commands [P, dof, n]`` (controller units; or a list of
    the ``dof`` planes ``[P, n]``, which the fused closed loop passes without stacking them).

    ``points [3M, n]`` (or ``[3M, P, n]``, one pose per pair) holds the markers'
    start coordinates (x1, y1, z1, x2, ...) and ``target [2M, n]`` the desired
    features, in the simulation dtype; ``shared_depth``: every pose has all its
    markers at one depth; ``focal [n]``: per-task focal lengths (None: the
    nominal one); ``offset [3, P, n]`` (3 DOF): the camera translation
    already made since ``points`` (None: none); ``keep``: also return the
    badness alone and the pose after the move and its (clamped) features as
    lists of planes (each ``[P, n]`` or broadcastable to it), for the next
    look-and-move step: 3 DOF the 3 planes of the new ``offset``, 6 DOF the
    ``3M`` of the moved points. The same geometry as ``camera.move_points``, ``camera.project`` and
    ``camera.badness``, written as float elementwise ops on ``[P, n]`` planes,
    marker by marker, so that ``torch.compile`` fuses it into one vectorised
    loop (boolean outputs and ``isnan`` compile to scalar code here).
    """
    n_markers = len(points) // 3  # points: a tensor, or a list of planes (the fused closed loop's)
    planes = list(commands) if isinstance(commands, (list, tuple)) else commands.unbind(1)  # a list: dof planes
    parts = [(plane.to(target.dtype) * scale).clamp(-MAX_MOVE, MAX_MOVE)
             for plane, scale in zip(planes, _scales(len(planes)))]
    invalid = torch.where(parts[0] != parts[0], 1.0, 0.0)  # a NaN component: the command is not executed
    for part in parts[1:]:
        invalid = torch.maximum(invalid, torch.where(part != part, 1.0, 0.0))
    tx, ty, tz, *angles = (torch.where(invalid > 0.0, 0.0, part) for part in parts)
    if offset is not None:  # translations add up: 3 planes carry a 3 DOF pose instead of 3M
        tx, ty, tz = offset[0] + tx, offset[1] + ty, offset[2] + tz
    if angles:
        # p' = R^T (p - t) with R = R_y(yaw) R_x(pitch) R_z(roll): row i of R^T is column i of R.
        yaw, pitch, roll = angles
        cy, sy, cp, sp = torch.cos(yaw), torch.sin(yaw), torch.cos(pitch), torch.sin(pitch)
        cr, sr = torch.cos(roll), torch.sin(roll)
        sy_sp, cy_sp = sy * sp, cy * sp
        axes = (
            (cy * cr + sy_sp * sr, cp * sr, cy_sp * sr - sy * cr),
            (sy_sp * cr - cy * sr, cp * cr, sy * sr + cy_sp * cr),
            (sy * cp, -sp, cy * cp),
        )
    squared = badness = nearest = 0.0
    focal_length = camera.FOCAL_LENGTH if focal is None else focal
    moved: list[Tensor] = []
    seen: list[Tensor] = []
    for j in range(n_markers):
        new_depth = j == 0 or bool(angles) or not shared_depth  # else: translated markers share one depth
        px, py, pz = points[3 * j] - tx, points[3 * j + 1] - ty, points[3 * j + 2] - tz
        if angles:
            x, y, z = (a * px + b * py + c * pz for a, b, c in axes)
        else:
            x, y, z = px, py, (pz if new_depth else z)
        if new_depth:
            inverse = focal_length / z.clamp_min(camera.MIN_DEPTH)
        u = (x * inverse).clamp(-camera.FEATURE_LIMIT_X, camera.FEATURE_LIMIT_X)
        v = (y * inverse).clamp(-camera.FEATURE_LIMIT_Y, camera.FEATURE_LIMIT_Y)
        du, dv = u - target[2 * j], v - target[2 * j + 1]
        excess_u = (u.abs() - camera.HALF_WIDTH).clamp_min(0.0)
        excess_v = (v.abs() - camera.HALF_HEIGHT).clamp_min(0.0)
        outside = (excess_u * excess_u + excess_v * excess_v).sqrt()
        marker = torch.where(outside > 0.0, camera.OFF_SENSOR_PENALTY + outside, 0.0)
        behind = camera.BEHIND_PENALTY + (camera.MIN_DEPTH - z) * (1.0 / camera.BADNESS_DEPTH_UNIT)
        distance = x * x + y * y + z * z  # squared
        squared = squared + (du * du + dv * dv)
        badness = badness + torch.where(z >= camera.MIN_DEPTH, marker, behind)
        nearest = distance if j == 0 else torch.minimum(nearest, distance)
        if keep:
            moved += [x, y, z]
            seen += [u, v]
    nearest = nearest.sqrt()
    close = camera.CLOSE_PENALTY + (camera.SAFETY_DISTANCE - nearest) * (1.0 / camera.BADNESS_DEPTH_UNIT)
    badness = badness + torch.where(nearest < camera.SAFETY_DISTANCE, close, 0.0) + invalid * INVALID_PENALTY
    errors = squared * (1.0 / n_markers) + badness
    if keep:
        return errors, badness, moved if angles else [tx, ty, tz], seen
    return errors


def _step_inputs(seen: list[Tensor], target: Tensor, noise: Tensor | None, population: int, dof: int,
                 dtype: torch.dtype) -> Tensor:
    """Network inputs ``[P, n_inputs, n]`` in ``dtype`` for features ``seen`` (``2M`` planes) plus ``noise``.

    ``servo.ServoTask.observe`` of ``sense`` written plane by plane, in its
    order: the camera reports ``y = seen + noise`` (``noise [2M, n]``; None:
    exact) and the inputs are ``y* - y`` followed, with 3 DOF, by the two
    diagonal marker distances of ``y``, with 6 DOF by ``y`` itself.
    """
    sensed = seen if noise is None else [f + noise[k] for k, f in enumerate(seen)]
    planes = [target[k] - f for k, f in enumerate(sensed)]
    if dof == 3:
        planes += [((sensed[a] - sensed[b]) ** 2 + (sensed[a + 1] - sensed[b + 1]) ** 2).sqrt() for a, b in ((0, 4), (2, 6))]
    else:
        planes += sensed
    n = target.shape[-1]
    return torch.stack([(plane * INPUT_SCALE).to(dtype).expand(population, n) for plane in planes], dim=1)


def _errors_and_fitness(commands: Tensor, points: Tensor, target: Tensor, shared_depth: bool,
                        focal: Tensor | None = None, offset: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """:func:`_errors` ``[P, n]`` and eq. (1), ``-sqrt(mean over tasks)`` ``[P]``, in one pass."""
    errors = _errors(commands, points, target, shared_depth, focal, offset=offset)
    return errors, -errors.mean(dim=-1).sqrt()


def _step_and_fitness(commands: Tensor, points: Tensor, target: Tensor, shared_depth: bool,
                      focal: Tensor | None = None, offset: Tensor | None = None, noise: Tensor | None = None,
                      dtype: torch.dtype = torch.float32) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """One look-and-move step: :func:`_errors` and its badness ``[P, n]``, eq. (1) ``[P]``, the new pose (``keep``)
    and the next inputs.

    The pose is stacked, ``[3, P, n]`` or ``[3M, P, n]``; the inputs ``[P,
    n_inputs, n]`` (in ``dtype``, the network's) are those of the moved image
    with feature noise ``noise [2M, n]`` (:func:`_step_inputs`).
    """
    errors, badness, moved, seen = _errors(commands, points, target, shared_depth, focal, keep=True, offset=offset)
    population, dof, n = commands.shape
    rows = torch.stack([m.expand(population, n) for m in moved])
    badness = badness.expand(population, n)
    return (errors, badness, -errors.mean(dim=-1).sqrt(), rows,
            _step_inputs(seen, target, noise, population, dof, dtype))


def _own_code(fn: Callable[..., tuple[Tensor, ...]], name: str) -> Callable[..., tuple[Tensor, ...]]:
    """``fn`` with a code object of its own: torch.compile keeps its graphs per code object."""
    code = fn.__code__.replace(co_name=name, co_qualname=name)
    return types.FunctionType(code, fn.__globals__, name, fn.__defaults__, fn.__closure__)


# One entry point per (DOF, kind): torch.compile keeps at most 8 graphs per code object (dtypes x task
# counts x optional tensors), so the ideal one-step fitness, the one with per-task focal lengths and
# the first, middle and last closed-loop steps (start poses shared by all candidates or one pose per
# candidate; the last needs no next image) each get their own.
_KINDS = {"ideal": _errors_and_fitness, "focal": _errors_and_fitness, "first": _step_and_fitness,
          "step": _step_and_fitness, "last": _errors_and_fitness}
_ENTRY: dict[tuple[int, str], Callable[..., tuple[Tensor, ...]]] = {
    (dof, kind): _own_code(fn, f"servo{dof}_{kind}") for dof in (3, 6) for kind, fn in _KINDS.items()
}
_compiled: dict[tuple[int, str], Callable[..., tuple[Tensor, ...]]] = {}
_compile_failed = False


def compile_enabled() -> bool:
    """Whether the kernel is compiled: not after a failure to compile, nor with ``EANT_TORCH_COMPILE=0``."""
    return not _compile_failed and os.environ.get(COMPILE_ENV, "1") != "0"


def _run(kind: str, commands: Tensor, points: Tensor, target: Tensor, shared_depth: bool, compiled: bool,
         focal: Tensor | None = None, *extra: object) -> tuple[Tensor, ...]:
    """The kernel ``kind`` (see ``_KINDS``) on ``commands [P, dof, n]``: compiled once per process, DOF and kind.

    ``extra``: the further arguments of the kind's function (``offset``; for
    steps also ``noise``, ``dtype``). One-step kinds and the last step return
    (errors ``[P, n]``, fitness ``[P]``), the other steps
    :func:`_step_and_fitness`'s five. Eager: in cache-sized chunks for the
    errors, in one pass for a step.

    Compiled graphs are static in everything but the population size: the
    task count and the dtypes get a graph each (a static inner loop is
    fastest, and dynamic=True would also turn the module's float constants
    into graph inputs, which costs time at every call: docs/measurements.md).
    """
    global _compile_failed
    key = (commands.shape[1], kind)
    if compiled and compile_enabled():
        if key not in _compiled:
            _compiled[key] = torch.compile(_ENTRY[key], fullgraph=True)
        try:
            torch._dynamo.maybe_mark_dynamic(commands, 0)
            torch._dynamo.mark_static(commands, 2)
            return _compiled[key](commands, points, target, shared_depth, focal, *extra)
        except Exception as error:  # no C++ compiler, unsupported platform, ...
            _compile_failed = True
            first_line = (str(error).splitlines() or [""])[0][:200]
            warnings.warn(f"torch.compile failed ({type(error).__name__}: {first_line}); the servo fitness "
                          f"runs eagerly (slower). Set {COMPILE_ENV}=0 to skip compiling.", RuntimeWarning, stacklevel=3)
    if _KINDS[kind] is _step_and_fitness:
        return _step_and_fitness(commands, points, target, shared_depth, focal, *extra)  # type: ignore[arg-type]
    chunk = max(1, EAGER_CHUNK // commands.shape[0])  # tasks per chunk: each chunk stays in cache
    offset = extra[0] if extra else None
    parts = [_errors(*(None if t is None else t[..., i : i + chunk] for t in (commands, points, target)),
                     shared_depth, None if focal is None else focal[i : i + chunk],
                     offset=None if offset is None else offset[..., i : i + chunk])  # type: ignore[index]
             for i in range(0, commands.shape[-1], chunk)]
    errors = parts[0] if len(parts) == 1 else torch.cat(parts, dim=-1)
    return errors, -errors.mean(dim=-1).sqrt()  # type: ignore[union-attr]


class LoopStep(NamedTuple):
    """One look-and-move step of ``P`` candidates on ``s`` tasks (:meth:`MoveErrors.step`)."""

    errors: Tensor  # [P, s]: mean_j d_j^2 + b after the move (mm^2)
    badness: Tensor  # [P, s]: b alone (0: every marker seen, in front, far enough)
    fitness: Tensor  # [P]: eq. (1)
    pose: Tensor  # the new pose, as the next step takes it
    inputs: Tensor  # [P, s, n_inputs]: the next image's network inputs


class MoveErrors:
    """Per-task ``mean_j d_j^2 + b`` (mm^2) after executing commands from fixed start poses.

    ``points [s, M, 3]`` are the markers in the start camera frames and
    ``desired [s, 2M]`` the taught features, both in the simulation dtype;
    ``focal [s]``: the true focal length of each task's camera (None: the
    nominal one). ``compiled=False`` runs the kernel eagerly (no compile cost at start-up).
    """

    def __init__(self, *, points: Tensor, desired: Tensor, focal: Tensor | None = None, compiled: bool = True):
        self.compiled = compiled
        # one row per task: the points (x1, y1, z1, x2, ...), the desired features and the focal length,
        # the order subsets gather in (whole rows of a task are a few cache lines, its columns one each)
        parts = [points.reshape(len(points), -1), desired.to(points.dtype)]
        if focal is not None:
            parts.append(focal.to(points.dtype)[:, None])
        self._columns(torch.cat(parts, dim=1), n_points=parts[0].shape[1], has_focal=focal is not None)
        self.shared_depth = self._shared_depth()

    def _columns(self, by_task: Tensor, *, n_points: int, has_focal: bool) -> None:
        """The kernel's operands (``rows [3M, s]``, ``target [2M, s]``, ``focal [s]``): views of one
        transposed copy of ``by_task [s, 3M + 2M (+ 1)]``."""
        self._by_task, self._n_points, self._has_focal = by_task, n_points, has_focal
        columns = by_task.t().contiguous()
        n_features = columns.shape[0] - n_points - has_focal
        self.rows = columns[:n_points]  # [3M, s]
        self.target = columns[n_points: n_points + n_features]  # [2M, s]
        self.focal = columns[-1] if has_focal else None

    def _shared_depth(self) -> bool:
        """Whether every pose has all its markers at one depth (the z rows of :attr:`rows` agree)."""
        depth = self.rows[2::3]
        return bool((depth == depth[:1]).all())

    def subset(self, tasks: Tensor) -> MoveErrors:
        """The same errors on the tasks ``tasks`` (1-D indices) only: their rows gathered once, bit for
        bit what the constructor makes of those tasks' points."""
        sub = object.__new__(MoveErrors)
        sub.compiled = self.compiled
        sub._columns(self._by_task.index_select(0, tasks), n_points=self._n_points, has_focal=self._has_focal)
        sub.shared_depth = self.shared_depth or sub._shared_depth()
        return sub

    def __call__(self, u: Tensor) -> Tensor:
        """Errors ``[..., s]`` for commands ``u [..., s, dof]`` (any float dtype)."""
        return self.errors_and_fitness(u)[0]

    def fitness(self, u: Tensor) -> Tensor:
        """Eq. (1), ``-sqrt(mean_i(mean_j d_ij^2 + b_i))``, shape ``[...]``, for commands ``u [..., s, dof]``."""
        return self.errors_and_fitness(u)[1]

    def errors_and_fitness(self, u: Tensor) -> tuple[Tensor, Tensor]:
        """Both of the above from one pass."""
        lead, (n, dof) = u.shape[:-2], u.shape[-2:]
        flat = u.reshape(-1, n, dof)
        rows = flat.shape[0]
        if rows == 1:  # a 2-row batch keeps one compiled graph (no size-1 specialisation)
            flat = flat.expand(2, n, dof)
        commands = flat.transpose(1, 2).contiguous()  # free for network outputs: they are [P, dof, s] inside
        errors, fitness = _run("ideal" if self.focal is None else "focal", commands, self.rows, self.target,
                               self.shared_depth, self.compiled, self.focal)
        return errors[:rows].reshape(*lead, n), fitness[:rows].reshape(lead)

    def step(self, u: Tensor, pose: Tensor | None = None, *, noise: Tensor | None = None,
             dtype: torch.dtype = torch.float32) -> LoopStep:
        """One look-and-move step of ``P`` candidates: commands ``u [P, s, dof]`` from ``pose``.

        ``pose``: where each candidate's camera is, as this method returns it
        (None: the start poses): 3 DOF the translation made so far ``[3, P,
        s]``, 6 DOF the marker coordinates ``[3M, P, s]`` (simulation dtype).
        ``noise [2M, s]``: the feature noise of the next image (None: none).
        Returns a :class:`LoopStep`: the per-task errors and badness, eq. (1),
        the new pose and the network inputs ``[P, s, n_inputs]`` of the next
        image in ``dtype``, i.e. ``ServoTask.observe(features + noise)`` (a
        transposed view whose ``transpose(1, 2)`` is contiguous, as the
        network's batched matmul reads it).
        """
        commands, points, offset, single = self._batch(u, pose)
        kind = "first" if pose is None else "step"
        errors, badness, fitness, pose, inputs = _run(kind, commands, points, self.target, self.shared_depth,
                                                      self.compiled, self.focal, offset, noise, dtype)
        if single:
            return LoopStep(errors[:1], badness[:1], fitness[:1], pose[:, :1], inputs[:1].transpose(1, 2))
        return LoopStep(errors, badness, fitness, pose, inputs.transpose(1, 2))

    def last_step(self, u: Tensor, pose: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """The per-task errors ``[P, s]`` and eq. (1) ``[P]`` after a step as in :meth:`step`, without the
        next image (a closed loop's last)."""
        commands, points, offset, single = self._batch(u, pose)
        kind = "last" if pose is not None else "ideal" if self.focal is None else "focal"
        extra = () if pose is None else (offset,)
        errors, fitness = _run(kind, commands, points, self.target, self.shared_depth, self.compiled, self.focal,
                               *extra)
        return (errors[:1], fitness[:1]) if single else (errors, fitness)

    def _batch(self, u: Tensor, pose: Tensor | None) -> tuple[Tensor, Tensor, Tensor | None, bool]:
        """Commands ``[P, dof, s]``, points and offset for a step; ``P = 1`` runs as 2 (no size-1 graph)."""
        population, n, dof = u.shape
        single = population == 1
        if single:
            u = u.expand(2, n, dof)
            pose = None if pose is None else pose.expand(-1, 2, -1).contiguous()
        commands = u.transpose(1, 2).contiguous()
        if dof == 3:
            return commands, self.rows, pose, single
        return commands, self.rows if pose is None else pose, None, single
