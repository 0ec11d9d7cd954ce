"""Start and teach poses of the visual-servoing task sets (paper sections 2.1 and 5.1).

Deterministic per (DOF, split, seed), generated without files and cached per
process. Splits: ``train`` and ``test`` (the paper's distribution, calibrated
in ``docs/servo.md``) and, for 6 DOF, ``hard``: large rotations and depth
changes with every marker visible at the start.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from eant_torch.tasks import camera

N_TEACH = 29
N_TASKS = {(3, "train"): 1023, (3, "test"): 1023, (6, "train"): 58_677, (6, "test"): 1023, (6, "hard"): 1023,
           (3, "validation"): 1023, (6, "validation"): 1023, (6, "hard_train"): 58_677}
SPLITS = ("train", "test")  # the paper's pair; "hard" (6 DOF only) is an extra test set
# "validation": fresh start poses from the test split's distribution, for choosing a run's champion
# (champion=validation) without looking at the test split
# "hard_train" (6 DOF): as many moves as "train", drawn like "hard" from a stream of its own, to train on
ALL_SPLITS = (*SPLITS, "hard", "validation", "hard_train")
HARD_SPLITS = ("hard", "hard_train")  # large rotations and depth changes (_starts_hard)
TEST_SPLITS = {"train": "test", "hard_train": "hard"}  # the split a run trained on a split is judged on

# Marker centres in the object plane (mm, x right / y down as seen from a teach pose).
# Deliberately not a square: the diagonals 1-3 and 2-4 are 109.8 mm and 99.2 mm long.
MARKERS = np.array([[-50.0, -30.0], [40.0, -35.0], [45.0, 25.0], [-35.0, 30.0]])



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
    # The 6 DOF hard split: start rotations uniform in +-hard_rotation (yaw, pitch, roll), log depth ratio
    # uniform in +-hard_log_depth_range, about the object's centre (see _starts_hard).
    hard_rotation: tuple[float, float, float] = (0.5, 0.5, 0.5 * np.pi)
    hard_log_depth_range: float = 0.7  # start/teach depth ratio in [0.50, 2.01]
    hard_lateral_spread: float = 0.3  # image shift of the object centre, std in sensor half-sizes


DEFAULT_PARAMS = SceneParams()
_HALF_SENSOR = torch.tensor([camera.HALF_WIDTH, camera.HALF_HEIGHT], dtype=torch.float64)


@dataclass(frozen=True)
class Scene:
    """Generated tasks (float64): marker points at start and teach poses, in camera frames."""

    start_points: Tensor  # [s, 4, 3]
    teach_points: Tensor  # [s, 4, 3]
    teach_index: Tensor  # [s] which of the 29 teach poses
    lateral: float  # 3 DOF: the lateral_mix used (solved); 6 DOF: lateral_spread
    rotation: Tensor | None = None  # hard split: (yaw, pitch, roll) [s, 3] of each start camera in its teach frame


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
    sequence = np.random.SeedSequence(entropy=seed, spawn_key=(dof, ALL_SPLITS.index(split)))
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


def _starts_hard(teach: Tensor, draws: Tensor, params: SceneParams) -> tuple[Tensor, Tensor]:
    """6 DOF hard starts: the camera rotated by the drawn (yaw, pitch, roll) and placed to keep the object in view.

    The start camera sees the object's centre at the drawn depth (teach depth
    times the drawn ratio) and a normal image shift; rotations are never
    shrunk: where a marker would be off the sensor (or nearer than
    ``min_start_distance``) the shift is halved, then the camera backs off by 10 %
    at a time. Returns the start points and the rotations.
    """
    rotation = (2.0 * draws[:, 3:] - 1.0) * torch.tensor(params.hard_rotation, dtype=teach.dtype)
    matrix = camera.rotation_matrix(*rotation.unbind(-1))  # start camera axes in the teach frame
    centre = teach.mean(dim=1)  # [s, 3]
    depth = centre[:, 2] * torch.exp(params.hard_log_depth_range * (2.0 * draws[:, 2] - 1.0))
    shift = torch.special.ndtri(draws[:, :2]) * _HALF_SENSOR * params.hard_lateral_spread  # mm on the sensor
    start = torch.empty_like(teach)
    pending = torch.arange(len(teach))
    for attempt in range(200):
        spread = 0.5 ** min(attempt, 20)
        back = 1.1 ** max(attempt - 20, 0)
        z = depth[pending] * back
        seen = torch.cat([shift[pending] * spread * z[:, None] / camera.FOCAL_LENGTH, z[:, None]], dim=-1)
        # start = R^T (teach - t) with R^T (centre - t) = seen, so t = centre - R seen.
        origin = centre[pending] - (matrix[pending] @ seen[:, :, None])[..., 0]
        candidate = (teach[pending] - origin[:, None, :]) @ matrix[pending]
        ok = _visible(candidate, params.start_margin, params.min_start_distance)
        start[pending[ok]] = candidate[ok]
        pending = pending[~ok]
        if len(pending) == 0:
            break
    if len(pending):
        raise RuntimeError(f"{len(pending)} hard starts never became visible")
    return start, rotation


def rms_error(features: Tensor, desired: Tensor) -> Tensor:
    """Per task, the RMS over markers of the image distance ``d_j`` (mm), shape ``[...]``."""
    return (features - desired).square().unflatten(-1, (-1, 2)).sum(-1).mean(-1).sqrt()


def build_scene(dof: int, split: str, seed: int, params: SceneParams = DEFAULT_PARAMS) -> Scene:
    """Generate one split deterministically, without files (3 DOF: bisection on ``lateral_mix``)."""
    if (dof, split) not in N_TASKS:
        raise ValueError(f"split must be one of {[s for d, s in N_TASKS if d == dof]} for {dof} DOF, got {split!r}")
    index = torch.arange(N_TASKS[dof, split]) % N_TEACH
    teach = teach_points(dof, params)[index]
    draws = _draws(dof, split, seed)
    if split in HARD_SPLITS:
        start, rotation = _starts_hard(teach, draws, params)
        return Scene(start, teach, index, params.hard_lateral_spread, rotation)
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


