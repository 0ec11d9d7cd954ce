"""Realistic sensing and actuation for the servo task: feature noise, focal-length and robot errors.

All off by default (the paper's ideal camera and robot). Every draw comes
from its own child stream of ``SeedSequence(seed, spawn_key=(dof, split,
kind, look))``, so a task set's disturbances are fixed by its seed (common
random numbers: every candidate meets the same noise and the fitness stays
deterministic), differ between splits, and look ``k`` of a closed loop gets
its own fresh draw. Look 0 is the start image, the one the one-step fitness sees.

- feature noise: Gaussian, ``feature_noise`` pixels (standard deviation, per
  image coordinate) of a 640 x 480 sensor on the 8/3 mm x 2 mm chip
  (:data:`PIXEL` = 4.17 um);
- calibration: the true focal length is the nominal one times a factor
  uniform in ``1 +- focal_error`` per task (lowered, for the rare task where
  it would push a start or teach marker off the sensor, to keep it on);
  networks never see f, baselines use the nominal one;
- actuation: the executed move is the commanded one times a per-task,
  per-axis gain uniform in ``1 +- gain_error``, plus Gaussian noise of
  ``move_noise`` mm per translation and ``turn_noise`` rad per rotation
  component, drawn afresh at every move.
"""

from __future__ import annotations

import copy
from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import Tensor

from eant_torch.tasks import camera

PIXELS = (640, 480)
PIXEL = camera.SENSOR_WIDTH / PIXELS[0]  # mm per pixel (= SENSOR_HEIGHT / 480)
_KINDS = {"focal": 1, "gain": 2, "features": 3, "move": 4}


@dataclass(frozen=True)
class Conditions:
    """Sensing and actuation errors (all 0: the ideal camera and robot)."""

    feature_noise: float = 0.0  # px, standard deviation per image coordinate
    focal_error: float = 0.0  # relative: true f = nominal f x U(1 - e, 1 + e) per task
    gain_error: float = 0.0  # relative: executed = commanded x U(1 - g, 1 + g) per task and axis
    move_noise: float = 0.0  # mm, standard deviation per translation component and move
    turn_noise: float = 0.0  # rad, standard deviation per rotation component and move (6 DOF)

    def __post_init__(self) -> None:
        for key, value in asdict(self).items():
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value >= 0):
                raise ValueError(f"task.{key} must be a finite number >= 0, got {value!r}")
        for key in ("focal_error", "gain_error"):
            if getattr(self, key) >= 0.5:
                raise ValueError(f"task.{key} must be below 0.5 (a relative error), got {getattr(self, key)!r}")

    @property
    def ideal(self) -> bool:
        return not any(asdict(self).values())

    @property
    def actuation(self) -> bool:
        return bool(self.gain_error or self.move_noise or self.turn_noise)


IDEAL = Conditions()


class Disturbances:
    """The draws of one task set: per-task focal lengths and gains, per-look noise (float64, cached).

    Caches live on the instance (one per task set), never in a module-level cache.
    """

    def __init__(self, *, conditions: Conditions, dof: int, split_index: int, seed: int,
                 start_features: Tensor, desired_features: Tensor):
        self.conditions, self.dof, self.n_tasks = conditions, dof, len(start_features)
        self._key = (dof, split_index)
        self.seed = seed
        c = conditions
        self.focal_factor: Tensor | None = None
        if c.focal_error:
            factor = 1.0 + c.focal_error * (2.0 * self._rng("focal").random(self.n_tasks) - 1.0)
            half = torch.tensor([camera.HALF_WIDTH, camera.HALF_HEIGHT], dtype=torch.float64)
            extent = torch.maximum(start_features.abs(), desired_features.abs()).double().unflatten(-1, (-1, 2))
            room = (half / extent.clamp_min(1e-12)).amin(dim=(-2, -1)) * (1.0 - 1e-6)  # factor that keeps all on
            self.focal_factor = torch.minimum(torch.from_numpy(factor), room)
        self.gain: Tensor | None = None
        if c.gain_error:
            draws = self._rng("gain").random((self.n_tasks, dof))
            self.gain = torch.from_numpy(1.0 + c.gain_error * (2.0 * draws - 1.0))
        self._move_std = torch.tensor([c.move_noise] * 3 + [c.turn_noise] * (dof - 3), dtype=torch.float64)
        self._cache: dict[tuple[str, int], Tensor] = {}
        self._parent: Disturbances | None = None  # set by subset(): the full set, and these tasks' rows in it
        self._rows: Tensor | None = None

    def _rng(self, kind: str, look: int = 0) -> np.random.Generator:
        sequence = np.random.SeedSequence(entropy=self.seed, spawn_key=(*self._key, 100 + _KINDS[kind], look))
        return np.random.default_rng(sequence)

    def subset(self, rows: Tensor) -> Disturbances:
        """The draws of tasks ``rows`` (indices into this set): every task keeps its own draws.

        Per-look noise is drawn (and cached) for the whole set once and
        indexed, so a fresh subset every generation costs no new draws.
        """
        sub = copy.copy(self)
        sub._parent, sub._rows = (self, rows) if self._parent is None else (self._parent, self._rows[rows])
        sub.n_tasks, sub._cache = len(rows), {}
        sub.focal_factor = None if self.focal_factor is None else self.focal_factor.index_select(0, rows)
        sub.gain = None if self.gain is None else self.gain.index_select(0, rows)
        return sub

    def feature_noise(self, look: int) -> Tensor | None:
        """Noise ``[s, 8]`` (mm) added to the image at look ``look``; None without feature noise."""
        if not self.conditions.feature_noise:
            return None
        return self._cached("features", look, 8, self.conditions.feature_noise * PIXEL)

    def move_noise(self, look: int) -> Tensor | None:
        """Additive noise ``[s, dof]`` (mm, rad) of the move made after look ``look``; None without."""
        if not (self.conditions.move_noise or self.conditions.turn_noise):
            return None
        return self._cached("move", look, self.dof, self._move_std)

    def _cached(self, kind: str, look: int, width: int, scale: float | Tensor) -> Tensor:
        """Standard normal draws ``[s, width]`` of ``kind`` at ``look``, times ``scale`` (cached per look)."""
        if (kind, look) not in self._cache:
            if self._parent is not None:
                self._cache[kind, look] = self._parent._cached(kind, look, width, scale).index_select(0, self._rows)
            else:
                draws = self._rng(kind, look).standard_normal((self.n_tasks, width))
                self._cache[kind, look] = torch.from_numpy(draws) * scale
        return self._cache[kind, look]
