"""Visuo-motor control ("Static Image-based Look-and-Move"), paper sections 2.1 and 5.

An eye-in-hand camera sees an object with 4 markers. A task pairs a start
pose with one of 29 teach poses; the network sees the image error (and some
context), outputs one relative camera movement, the simulated robot executes
it, and the fitness is eq. (1): ``F = -sqrt(mean_i(mean_j d_ij^2 + b_i))``.
Scene, calibration and constants: ``docs/servo.md``; geometry: ``camera.py``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor, nn

from eant_torch.tasks import camera
from eant_torch.tasks.base import BuiltFromArguments, checked_weights
from eant_torch.tasks.servo_kernel import INVALID_PENALTY, MoveErrors, output_scale, sanitise

N_TEACH = 29
N_TASKS = {(3, "train"): 1023, (3, "test"): 1023, (6, "train"): 58_677, (6, "test"): 1023}
TASK_NAMES = {"servo3dof": 3, "servo6dof": 6}
SPLITS = ("train", "test")

# Marker centres in the object plane (mm, x right / y down as seen from a teach pose).
# Deliberately not a square: the diagonals 1-3 and 2-4 are 109.8 mm and 99.2 mm long.
MARKERS = np.array([[-50.0, -30.0], [40.0, -35.0], [45.0, 25.0], [-35.0, 30.0]])

INPUT_SCALE = 1.0  # network inputs are image quantities in mm times this
# Output scales, clamping and the NaN penalty of the robot: servo_kernel.py.


@dataclass(frozen=True)
class SceneParams:
    """The start/teach pose distribution; the defaults are the calibrated scene of docs/servo.md.

    A start is its teach pose moved by a translation (6 DOF: and a rotation);
    ``log(start depth / teach depth)`` is uniform in ``+-log_depth_range``.
    3 DOF lateral move: the start image's position is blended, by the factor
    ``lateral_mix``, from where the depth move alone puts it to a position
    uniform over all that keep every marker on the sensor; with
    ``no_move_rms`` set, ``lateral_mix`` is solved per split by bisection so
    that the no-move RMS error is ``no_move_rms`` mm. 6 DOF lateral move: a
    normal image shift with standard deviation ``lateral_spread`` times the
    sensor's half-size per axis; start rotations are uniform in
    ``+-rotation_range``; the whole move is shrunk until every marker is visible.
    """

    teach_depth: tuple[float, float] = (500.0, 1000.0)  # mm, geometric spread over the 29 poses
    log_depth_range: float = 0.485  # start/teach depth ratio in [0.616, 1.624]
    lateral_mix: float = 1.0  # 3 DOF (solved when no_move_rms is set: about 0.96)
    lateral_spread: float = 0.75  # 6 DOF
    teach_tilt: float = 0.35  # rad, 6 DOF: max object tilt about the camera's x and y axes
    teach_spin: float = 0.5  # rad, 6 DOF: max object rotation about the optical axis
    rotation_range: tuple[float, float, float] = (0.1, 0.1, 0.3)  # rad, 6 DOF start (yaw, pitch, roll)
    start_margin: float = 0.05  # mm: start images keep every marker this far inside the sensor
    min_start_distance: float = 100.0  # mm from the camera to the nearest marker at a start pose
    no_move_rms: float | None = 0.85  # mm, the paper's 3 DOF no-move level (section 2.1)


DEFAULT_PARAMS = SceneParams()
_HALF_SENSOR = torch.tensor([camera.HALF_WIDTH, camera.HALF_HEIGHT], dtype=torch.float64)


@dataclass(frozen=True)
class Scene:
    """Generated tasks (float64): marker points at start and teach poses, in camera frames."""

    start_points: Tensor  # [s, 4, 3]
    teach_points: Tensor  # [s, 4, 3]
    teach_index: Tensor  # [s] which of the 29 teach poses
    lateral: float  # 3 DOF: the lateral_mix used (solved); 6 DOF: lateral_spread


def _r2(n: int, dim: int) -> np.ndarray:
    """The first n points of Roberts' R_d low-discrepancy sequence in [0, 1)^dim."""
    phi = 2.0
    for _ in range(50):
        phi = (1.0 + phi) ** (1.0 / (dim + 1))
    alpha = (1.0 / phi) ** np.arange(1, dim + 1)
    return (0.5 + np.arange(1, n + 1)[:, None] * alpha) % 1.0


def teach_points(dof: int, params: SceneParams = DEFAULT_PARAMS) -> Tensor:
    """Marker points ``[29, 4, 3]`` (mm) in the 29 teach camera frames (seed-independent).

    3 DOF: a fronto-parallel object at depths spread geometrically over
    ``teach_depth``, placed laterally by a low-discrepancy sequence with every
    marker at least 0.1 mm inside the sensor. 6 DOF: the object is also
    tilted (up to ``teach_tilt``) and spun about the optical axis (``teach_spin``).
    """
    lo, hi = params.teach_depth
    q = torch.from_numpy(_r2(N_TEACH, 5))
    depth = lo * (hi / lo) ** ((torch.arange(N_TEACH, dtype=torch.float64) + 0.5) / N_TEACH)
    pattern = torch.from_numpy(np.concatenate([MARKERS, np.zeros((4, 1))], axis=1)).expand(N_TEACH, 4, 3)
    if dof == 6:
        tilt = (2.0 * q[:, 2:5] - 1.0) * torch.tensor([params.teach_tilt, params.teach_tilt, params.teach_spin])
        pattern = pattern @ camera.rotation_matrix(*tilt.unbind(-1)).transpose(-1, -2)
    # Lateral placement: a fraction (0.15..0.85 by q) of the room left on the sensor, shrunk until visible.
    scale = camera.FOCAL_LENGTH / depth[:, None]
    image = pattern[..., :2] * scale[..., None]
    half = _HALF_SENSOR - 0.1
    low, high = -half - image.amin(dim=1), half - image.amax(dim=1)
    centre = low + (high - low) * (0.15 + 0.7 * q[:, :2])
    offset = torch.cat([centre / scale, depth[:, None]], dim=-1)
    points = pattern + offset[:, None, :]
    for _ in range(40):
        bad = ~_visible(points, 0.1)
        if not bad.any():
            break
        points[bad, :, :2] -= 0.1 * offset[bad, None, :2]
    return points


def _visible(points: Tensor, margin: float, min_distance: float = 0.0) -> Tensor:
    """Per pose: every marker in front and ``margin`` inside the sensor, nearest marker far enough."""
    z = points[..., 2]
    image = camera.FOCAL_LENGTH * points[..., :2] / z.clamp_min(camera.MIN_DEPTH)[..., None]
    inside = (image.abs() <= _HALF_SENSOR.to(points.dtype) - margin).all(dim=-1)
    near = torch.linalg.vector_norm(points, dim=-1).amin(dim=-1)
    return (inside & (z > camera.MIN_DEPTH)).all(dim=-1) & (near >= min_distance)


def _draws(dof: int, split: str, seed: int) -> Tensor:
    """Latin-hypercube draws in (0, 1), ``[s, dof]``, for one split from its own child stream of ``seed``.

    Every column is stratified (each of the ``s`` equal-probability strata
    is hit once, in random order), which keeps each split's statistics close
    to the distribution's. Columns: lateral x, y, log depth ratio and, for
    6 DOF, yaw, pitch, roll.
    """
    sequence = np.random.SeedSequence(entropy=seed, spawn_key=(dof, SPLITS.index(split)))
    rng = np.random.default_rng(sequence)
    n = N_TASKS[dof, split]
    strata = np.stack([rng.permutation(n) for _ in range(dof)], axis=1)
    return torch.from_numpy((strata + rng.random((n, dof))) / n)


def _starts_3dof(teach: Tensor, draws: Tensor, mix: float, params: SceneParams) -> Tensor:
    """3 DOF start points: each fronto-parallel teach pose moved by a translation.

    The depth changes first (raised where the pattern would not fit on the
    sensor); then the image of marker 1 moves ``mix`` of the way to a point
    uniform over the range that keeps all markers ``start_margin`` inside the
    sensor (continuous in ``mix``; every start is visible by construction).
    """
    pattern = teach[:, :, :2] - teach[:, :1, :2]  # marker offsets from marker 1, in mm
    depth = teach[:, 0, 2] * torch.exp(params.log_depth_range * (2.0 * draws[:, 2] - 1.0))
    half = _HALF_SENSOR - params.start_margin
    extent = pattern.amax(dim=1) - pattern.amin(dim=1)
    fit = (camera.FOCAL_LENGTH * extent / (2.0 * half)).amax(dim=-1) * (1.0 + 1e-9)
    depth = torch.maximum(depth, fit.clamp_min(params.min_start_distance * 1.01))
    ratio = (camera.FOCAL_LENGTH / depth)[:, None]
    low, high = -half - ratio * pattern.amin(dim=1), half - ratio * pattern.amax(dim=1)
    first = camera.FOCAL_LENGTH * teach[:, 0, :2] / depth[:, None]  # image of marker 1 after the depth move
    first = torch.minimum(torch.maximum(first, low), high)
    first = first + mix * (low + draws[:, :2] * (high - low) - first)
    lateral = first[:, None, :] / ratio[..., None] + pattern
    return torch.cat([lateral, depth[:, None, None].expand(-1, 4, 1)], dim=-1)


def _starts_6dof(teach: Tensor, draws: Tensor, params: SceneParams) -> Tensor:
    """6 DOF start points: teach poses moved by a translation and a rotation, shrunk until visible."""
    depth = teach[:, :, 2].mean(dim=1, keepdim=True)
    shift = torch.special.ndtri(draws[:, :2]) * _HALF_SENSOR * params.lateral_spread  # mm on the sensor
    lateral = shift * depth / camera.FOCAL_LENGTH
    dz = depth * (1.0 - torch.exp(params.log_depth_range * (2.0 * draws[:, 2:3] - 1.0)))
    rotation = (2.0 * draws[:, 3:] - 1.0) * torch.tensor(params.rotation_range, dtype=teach.dtype)
    motion = torch.cat([lateral, dz, rotation], dim=-1)
    start = teach.clone()
    pending = torch.arange(len(teach))
    for step in range(40):  # shrink by 0.85 per step; what never fits stays at the teach pose
        candidate = camera.move_points(teach[pending], motion[pending] * 0.85**step)
        ok = _visible(candidate, params.start_margin, params.min_start_distance)
        start[pending[ok]] = candidate[ok]
        pending = pending[~ok]
        if len(pending) == 0:
            break
    return start


def rms_error(features: Tensor, desired: Tensor) -> Tensor:
    """Per task, the RMS over markers of the image distance ``d_j`` (mm), shape ``[...]``."""
    return (features - desired).square().unflatten(-1, (-1, 2)).sum(-1).mean(-1).sqrt()


def build_scene(dof: int, split: str, seed: int, params: SceneParams = DEFAULT_PARAMS) -> Scene:
    """Generate one split deterministically, without files (3 DOF: bisection on ``lateral_mix``)."""
    index = torch.arange(N_TASKS[dof, split]) % N_TEACH
    teach = teach_points(dof, params)[index]
    draws = _draws(dof, split, seed)
    if dof == 6:
        return Scene(_starts_6dof(teach, draws, params), teach, index, params.lateral_spread)
    mix = params.lateral_mix
    if params.no_move_rms is not None:
        desired = camera.project(teach)

        def no_move(value: float) -> float:
            features = camera.project(_starts_3dof(teach, draws, value, params))
            return float(rms_error(features, desired).square().mean().sqrt())

        if not no_move(0.0) <= params.no_move_rms <= no_move(1.0):
            raise ValueError(
                f"no_move_rms={params.no_move_rms} is out of reach for this scene "
                f"({no_move(0.0):.3f} to {no_move(1.0):.3f} mm)"
            )
        low, high = 0.0, 1.0
        for _ in range(50):
            mix = 0.5 * (low + high)
            low, high = (mix, high) if no_move(mix) < params.no_move_rms else (low, mix)
        mix = 0.5 * (low + high)
    return Scene(_starts_3dof(teach, draws, mix, params), teach, index, mix)


_SCENES: dict[tuple[int, str, int, SceneParams], Scene] = {}


def scene(dof: int, split: str, seed: int, params: SceneParams = DEFAULT_PARAMS) -> Scene:
    """:func:`build_scene`, cached per process: the same (dof, split, seed, params) is built once."""
    key = (dof, split, seed, params)
    if key not in _SCENES:
        _SCENES[key] = build_scene(dof, split, seed, params)
    return _SCENES[key]


class ServoTask(BuiltFromArguments):
    """One split of the visuo-motor control task (``Task`` protocol): 3 or 6 DOF.

    ``inputs [s, n_inputs]`` (float32) is what a network sees at the start
    poses: 3 DOF ``y* - y`` and the two diagonal marker distances of ``y``
    (10), 6 DOF ``y* - y`` and ``y`` (16), all in mm times
    :data:`INPUT_SCALE`. A network output ``u [..., s, dof]`` is a relative
    camera movement in units of ``output_scale`` (mm, rad per unit).
    Simulation tensors (``marker_points`` etc.) use ``dtype``. The fitness
    runs through the fused kernel of ``servo_kernel.py``, compiled with
    ``torch.compile`` at the first evaluation in each process (some seconds;
    ``compiled=False`` runs it eagerly, slower but with no start-up cost).
    The task pickles as its arguments (:class:`BuiltFromArguments`); scenes
    are cached per process, so building the same split twice costs nothing.
    """

    def __init__(
        self, *, dof: int = 3, split: str = "train", seed: int = 0, dtype: torch.dtype = torch.float64,
        params: SceneParams = DEFAULT_PARAMS, compiled: bool = True,
    ):
        if dof not in (3, 6):
            raise ValueError(f"dof must be 3 or 6, got {dof!r}")
        if split not in SPLITS:
            raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
        if dtype not in (torch.float32, torch.float64):
            raise ValueError(f"dtype must be torch.float32 or torch.float64, got {dtype}")
        data = scene(dof, split, int(seed), params)
        self.dof, self.split, self.seed, self.dtype, self.params = dof, split, int(seed), dtype, params
        self.n_inputs, self.n_outputs = (10, 3) if dof == 3 else (16, 6)
        self.n_tasks = len(data.start_points)
        self.lateral = data.lateral
        self.focal_length = camera.FOCAL_LENGTH
        self.output_scale = output_scale(dof, dtype)
        self.teach_index = data.teach_index
        self.marker_points = data.start_points.to(dtype)
        self.teach_points = data.teach_points.to(dtype)
        self.start_features = camera.project(self.marker_points, self.focal_length)
        self.desired_features = camera.project(self.teach_points, self.focal_length)
        self.inputs = self.observe(self.start_features).float()
        self._inputs = {torch.float32: self.inputs}
        self._errors = MoveErrors(points=self.marker_points, desired=self.desired_features, compiled=compiled)

    def __repr__(self) -> str:
        return f"ServoTask(dof={self.dof}, split={self.split!r}, seed={self.seed}, n_tasks={self.n_tasks})"

    # ------------------------------------------------------------ simulation
    def observe(self, features: Tensor) -> Tensor:
        """Network inputs for image features ``[..., s, 8]`` (same dtype as ``features``)."""
        error = self.desired_features.to(features.dtype) - features
        if self.dof == 3:
            image = features.unflatten(-1, (4, 2))
            context = torch.linalg.vector_norm(image[..., :2, :] - image[..., 2:, :], dim=-1)
        else:
            context = features
        return torch.cat([error, context], dim=-1) * INPUT_SCALE

    def motion(self, u: Tensor) -> tuple[Tensor, Tensor]:
        """Physical camera moves ``[..., s, dof]`` (mm, rad) for outputs ``u``, and which had a NaN.

        The robot clamps every component to +-MAX_MOVE (``inf`` included) and
        wraps angles to [-pi, pi); a command with a NaN component is not
        executed (zero move) and marked invalid.
        """
        u = torch.as_tensor(u, dtype=self.dtype)
        if u.shape[-2:] != (self.n_tasks, self.dof):
            raise ValueError(f"u must have shape [..., {self.n_tasks}, {self.dof}], got {tuple(u.shape)}")
        moves, invalid = sanitise(u, self.output_scale)
        if self.dof == 6:
            moves = torch.cat([moves[..., :3], camera.wrap_angle(moves[..., 3:])], dim=-1)
        return moves, torch.zeros(moves.shape[:-1], dtype=torch.bool) if invalid is None else invalid

    def step(self, u: Tensor, points: Tensor | None = None) -> tuple[Tensor, Tensor, Tensor]:
        """Execute ``u`` from ``points`` (default: the start poses): (new points, features, badness)."""
        points = self.marker_points if points is None else points
        moves, invalid = self.motion(u)
        moved = camera.move_points(points, moves)
        features = camera.project(moved, self.focal_length)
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
        return u

    def fitness_of_motion(self, u: Tensor) -> Tensor:
        """Eq. (1) for outputs ``u [..., s, dof]``: ``-sqrt(mean_i(mean_j d_ij^2 + b_i))``, shape ``[...]``."""
        return self._errors.fitness(self._checked_motion(u))

    def evaluate(self, net: nn.Module, weights: Tensor) -> Tensor:
        """Fitness ``[P]`` (float64) of weight rows ``W [P, n_weights]``, all tasks in one batch.

        Calls ``net(inputs, weights=W)`` once (inputs and ``W`` in the
        network's dtype) and simulates the ``[P, s, dof]`` moves.
        """
        weights = checked_weights(net, weights, n_inputs=self.n_inputs, n_outputs=self.n_outputs,
                                  task=f"the {self.dof} DOF servo task")
        dtype = weights.dtype
        with torch.no_grad():
            outputs = net(self.inputs_as(dtype), weights=weights)
        return self.fitness_of_motion(outputs).to(torch.float64)

    def inputs_as(self, dtype: torch.dtype) -> Tensor:
        """:attr:`inputs` in ``dtype`` (converted once, then cached)."""
        if dtype not in self._inputs:
            self._inputs[dtype] = self.observe(self.start_features.to(torch.float64)).to(dtype)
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


def make_servo_task(name: str, *, split: str = "train", seed: int = 0, dtype: torch.dtype = torch.float64,
                    compiled: bool = True) -> ServoTask:
    """The task config ``servo3dof`` or ``servo6dof`` for one split (scenes are cached per process)."""
    if name not in TASK_NAMES:
        raise ValueError(f"name must be one of {sorted(TASK_NAMES)}, got {name!r}")
    return ServoTask(dof=TASK_NAMES[name], split=split, seed=seed, dtype=dtype, compiled=compiled)


def make_servo_splits(
    name: str, *, seed: int = 0, dtype: torch.dtype = torch.float64, compiled: bool = True
) -> tuple[ServoTask, ServoTask]:
    """``(train, test)`` for one seed; the test split is for reporting only."""
    return tuple(make_servo_task(name, split=split, seed=seed, dtype=dtype, compiled=compiled)  # type: ignore[return-value]
                 for split in SPLITS)
