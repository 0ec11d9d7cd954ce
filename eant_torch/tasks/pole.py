"""Pole balancing: single pole, double pole with and without velocities (docs/pole.md).

:class:`PoleTask` follows the formulation used to compare neuroevolution
methods (Gruau et al. 1996; ESP, Gomez & Miikkulainen 1999; NEAT, Stanley &
Miikkulainen 2002; Igel 2003; EANT, Kassahun & Sommer 2005). The physics is
in :mod:`eant_torch.tasks.cartpole_physics`. All ``P`` candidates (times all
start states) are simulated, each episode ending on its own. Two loops give
the same numbers: the compiled one of :mod:`eant_torch.tasks.pole_kernel`
(numba; the default where numba is importable) and the Python one, the
reference (``kernel="python"``), which runs all episodes as one batch, one
``net.step`` and one numpy physics step per action, until all have failed or
reached the step limit.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from eant_torch.checks import check_choice, check_int
from eant_torch.genome.compiler import CompiledNetwork
from eant_torch.tasks import pole_kernel
from eant_torch.tasks.base import BuiltFromArguments, checked_weights, network_dtype
from eant_torch.tasks.cartpole_physics import DOUBLE_POLE, SINGLE_POLE, CartPoleParams, simulate

__all__ = [
    "PoleTask", "PoleVariant", "VARIANTS", "simulate", "generalisation_starts", "gruau_fitness", "jiggle",
    "SOLVE_STEPS", "GENERALISATION_STEPS", "GENERALISATION_SOLVED", "JIGGLE_WINDOW", "TRACK_LIMIT", "KERNELS",
]

#: Steps a controller must balance to count as solved (all variants).
SOLVE_STEPS = 100_000
#: Steps per generalisation episode, and starts a DPNV champion must pass (of 625).
GENERALISATION_STEPS = 1000
GENERALISATION_SOLVED = 200
#: Gruau's anti-jiggle term looks at the last this many balanced steps.
JIGGLE_WINDOW = 100

#: Failure when the cart is further than this from the centre (metres).
TRACK_LIMIT = 2.4

_DEG = math.pi / 180.0
_NUMPY_DTYPES = {torch.float32: np.float32, torch.float64: np.float64}
_FORCE_MAPS = ("logistic", "clip")
#: ``kernel=`` choices: "auto" (compiled where it can run, else Python), "compiled" (required), "python".
KERNELS = ("auto", "compiled", "python")


@dataclass(frozen=True)
class PoleVariant:
    """What distinguishes the three tasks: physics, inputs, start, failure angle, fitness."""

    name: str
    params: CartPoleParams
    columns: tuple[int, ...]  # state columns fed to the network, in order
    scales: tuple[float, ...]  # each input is state[column] / scale
    start_angle: float  # theta1 at the start (radians); all else 0
    angle_limit: float  # radians; failure when any pole is past it
    max_steps: int  # default fitness episode length
    fitness: str  # "steps" or "gruau"
    needs_generalisation: bool  # solved only with >= 200 of 625 generalisation starts


VARIANTS: dict[str, PoleVariant] = {
    v.name: v
    for v in (
        PoleVariant("single_pole", SINGLE_POLE, (0, 1, 2, 3), (4.8, 2.0, 0.52, 2.0),
                    1.0 * _DEG, 12.0 * _DEG, SOLVE_STEPS, "steps", False),
        PoleVariant("double_pole", DOUBLE_POLE, (0, 1, 2, 3, 4, 5), (4.8, 2.0, 0.52, 2.0, 0.52, 2.0),
                    1.0 * _DEG, 36.0 * _DEG, SOLVE_STEPS, "steps", False),
        PoleVariant("double_pole_nv", DOUBLE_POLE, (0, 2, 4), (4.8, 0.52, 0.52),
                    4.5 * _DEG, 36.0 * _DEG, 1000, "gruau", True),
    )
}


def generalisation_starts() -> np.ndarray:
    """The 625 standard generalisation starts ``[625, 6]`` (Gruau et al. 1996; ESP; NEAT).

    Every combination of 5 values for each of x, x_dot, theta1, theta1_dot
    (x outermost), the short pole upright and at rest: the points 0.05, 0.25,
    0.5, 0.75, 0.95 of the ranges x in [-2.16, 2.16] m, x_dot in [-1.35, 1.35]
    m/s, theta1 in [-3.6, 3.6] degrees, theta1_dot in [-8.6, 8.6] degrees/s.
    """
    points = np.array([0.05, 0.25, 0.5, 0.75, 0.95])
    x = points * 4.32 - 2.16
    x_dot = points * 2.70 - 1.35
    theta = points * 0.12566304 - 0.06283152
    theta_dot = points * 0.30019504 - 0.15009752
    grid = np.stack(np.meshgrid(x, x_dot, theta, theta_dot, indexing="ij"), axis=-1).reshape(-1, 4)
    return np.concatenate([grid, np.zeros((len(grid), 2))], axis=1)


def jiggle(states: np.ndarray) -> np.ndarray:
    """Gruau's per-step jiggle ``|x| + |x_dot| + |theta1| + |theta1_dot|`` of ``states [..., 6]``."""
    states = np.asarray(states, dtype=np.float64)
    return np.abs(states[..., :4]).sum(axis=-1)


def gruau_fitness(balanced: np.ndarray, jiggle_sum: np.ndarray, *, max_steps: int = 1000) -> np.ndarray:
    """``0.1 * t / max_steps + 0.9 * f2``; ``f2 = 0.75 / jiggle_sum`` if ``t >= 100`` else 0.

    ``balanced`` is ``t``, the steps balanced (at most ``max_steps``, 1000 in
    Gruau et al.); ``jiggle_sum`` is the sum of :func:`jiggle` over the states
    after the last 100 balanced steps.
    """
    t = np.asarray(balanced, dtype=np.float64)
    total = np.asarray(jiggle_sum, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        f2 = np.where(t >= JIGGLE_WINDOW, 0.75 / total, 0.0)
    return 0.1 * t / max_steps + 0.9 * f2


class PoleTask(BuiltFromArguments):
    """Balance one or two poles on a cart; ``evaluate(net, W) -> Tensor[P]`` (higher is better).

    ``variant``: ``"single_pole"`` (4 inputs, 12 degree failure angle),
    ``"double_pole"`` (6 inputs) or ``"double_pole_nv"`` (3 inputs: no
    velocities, so a recurrent network is needed). Fitness is the number of
    steps balanced (up to ``max_steps``, default 100,000) for the first two,
    and Gruau's anti-jiggle fitness over ``max_steps`` (default 1000) for
    DPNV. The single linear output ``y`` becomes ``a = 1 / (1 + exp(-y))``
    (``force_map="logistic"``) or ``a = clip(y, 0, 1)`` (``"clip"``, for an
    output neuron that already squashes), and the force is ``(a - 0.5) * 20`` N.

    Solve-and-count (:attr:`solve_threshold`, :meth:`is_solved`): the
    exploiters ask :meth:`is_solved` only for a generation's best candidate whose
    fitness is at least :attr:`solve_threshold`; ``solve_steps`` (default
    :data:`SOLVE_STEPS`, 100,000) is the balance the criterion demands.

    ``kernel``: which episode loop runs. ``"compiled"`` is
    :mod:`eant_torch.tasks.pole_kernel` (numba), for a
    :class:`~eant_torch.genome.compiler.CompiledNetwork` in float32 or
    float64; ``"python"`` is the reference loop (``net.step`` on the whole
    batch, numpy physics), for any network with ``step``; ``"auto"`` (the
    default) takes the compiled loop where numba is importable and the
    network is one it runs, else the Python loop. Both give the same numbers
    (tests/test_pole_kernel.py).

    The standard tasks are deterministic; ``seed`` is recorded (in
    :meth:`report`) so all tasks share one constructor convention. Tasks
    pickle as their constructor arguments (:class:`BuiltFromArguments`).
    """

    def __init__(self, *, variant: str = "double_pole_nv", max_steps: int | None = None,
                 force_map: str = "logistic", solve_steps: int | None = None, seed: int = 0,
                 kernel: str = "auto"):
        self.variant = VARIANTS[check_choice("variant", variant, VARIANTS)]
        check_choice("force_map", force_map, _FORCE_MAPS)
        self.kernel = check_choice("kernel", kernel, KERNELS)
        if kernel == "compiled" and not pole_kernel.AVAILABLE:
            raise ValueError("kernel='compiled' needs numba, which is not importable; use kernel='auto' or 'python'")
        self.max_steps = check_int("max_steps", max_steps, 1, none_ok=True) or self.variant.max_steps
        if self.variant.fitness == "gruau" and self.max_steps < JIGGLE_WINDOW:
            raise ValueError(f"max_steps must be >= {JIGGLE_WINDOW} for Gruau's fitness, got {self.max_steps}")
        self.force_map = force_map
        self._solve_steps = check_int("solve_steps", solve_steps, 1, none_ok=True)
        self.seed = int(seed)
        self.n_inputs = len(self.variant.columns)
        self.n_outputs = 1
        c = self.variant.columns  # an arithmetic progression, so a slice (a view, no copy)
        self._inputs = slice(c[0], c[-1] + 1, c[1] - c[0] if len(c) > 1 else 1)
        self._scales = np.array(self.variant.scales, dtype=np.float64)
        n_poles = self.variant.params.n_poles
        self._bounded = slice(0, 2 + 2 * n_poles, 2)  # x, then each pole's angle
        self._limits = np.array([TRACK_LIMIT] + [self.variant.angle_limit] * n_poles)
        self._spec = pole_kernel.EpisodeSpec(params=self.variant.params, columns=self.variant.columns,
                                             inverse_scales=1.0 / self._scales, angle_limit=self.variant.angle_limit,
                                             track_limit=TRACK_LIMIT, clip=force_map == "clip")
        # The rows of the last evaluate() that balanced the whole fitness episode (see _proven_steps).
        self._full_episode: tuple[weakref.ref | None, frozenset[bytes]] = (None, frozenset())

    @property
    def solve_steps(self) -> int:
        """Steps from the start that :meth:`is_solved` demands (default :data:`SOLVE_STEPS`)."""
        return SOLVE_STEPS if self._solve_steps is None else self._solve_steps

    @property
    def solve_threshold(self) -> float:
        """The lowest fitness of a candidate that balanced the whole fitness episode.

        Steps fitness: ``max_steps`` (only a capped episode reaches it). Gruau's
        fitness: ``0.1``, since ``0.1 * t / max_steps + 0.9 * f2`` with
        ``f2 > 0`` exceeds 0.1 for every full episode ``t = max_steps``. A
        failed episode can exceed 0.1 too (``f2`` ignores the short pole, which
        may fall while cart and long pole are calm); :meth:`is_solved` rejects
        those after re-running at most ``max_steps`` steps.
        """
        return float(self.max_steps) if self.variant.fitness == "steps" else 0.1

    # --------------------------------------------------------------- protocol
    def evaluate(self, net: nn.Module, weights: torch.Tensor) -> torch.Tensor:
        """Fitness ``[P]`` (float64) of each row of ``weights [P, L]`` from the variant's start."""
        weights = self._check(net, weights)
        steps, jiggle_sum = self._run(net, weights, self.start()[None], self.max_steps,
                                      track_jiggle=self.variant.fitness == "gruau")
        full = np.flatnonzero(steps[:, 0] >= self.max_steps)
        self._full_episode = (weakref.ref(net), frozenset(_key(weights[i]) for i in full))
        if self.variant.fitness == "steps":
            return torch.from_numpy(steps[:, 0].astype(np.float64))
        return torch.from_numpy(gruau_fitness(steps[:, 0], jiggle_sum[:, 0], max_steps=self.max_steps))

    # ---------------------------------------------------------------- queries
    def start(self) -> np.ndarray:
        """The variant's start state ``[6]``: the long pole tilted, everything else 0."""
        state = np.zeros(6)
        state[2] = self.variant.start_angle
        return state

    def simulate(self, state: np.ndarray, force: np.ndarray) -> np.ndarray:
        """One action of this variant's physics (see :func:`cartpole_physics.simulate`)."""
        return simulate(state, force, self.variant.params)

    def balanced_steps(self, net: nn.Module, weights: torch.Tensor, *, max_steps: int) -> torch.Tensor:
        """Steps balanced ``[P]`` (int64, at most ``max_steps``) from the variant's start."""
        weights = self._check(net, weights)
        steps, _ = self._run(net, weights, self.start()[None], check_int("max_steps", max_steps, 1))
        return torch.from_numpy(steps[:, 0])

    def generalisation_starts(self) -> np.ndarray:
        """The 625 standard starts ``[625, 6]`` (see :func:`generalisation_starts`)."""
        return generalisation_starts()

    def generalisation_score(self, net: nn.Module, weights_1d: torch.Tensor | np.ndarray) -> int:
        """How many of the 625 starts the weights balance for 1000 steps (one batch of 625 episodes)."""
        weights = self._one(net, weights_1d)
        steps, _ = self._run(net, weights, generalisation_starts(), GENERALISATION_STEPS)
        return int(np.count_nonzero(steps[0] >= GENERALISATION_STEPS))

    def is_solved(self, net: nn.Module, weights_1d: torch.Tensor | np.ndarray) -> bool:
        """``solve_steps`` balanced from the start; for DPNV also >= 200 of 625 generalisation starts.

        Cheapest test first: for DPNV, 1000 steps from the start (skipped if
        the last :meth:`evaluate` saw these weights balance its whole episode),
        then the generalisation test (it ends as soon as fewer than 200 of the
        625 episodes are still balanced), then the long episode (skipped when the
        last :meth:`evaluate` already balanced ``max_steps >= solve_steps`` steps
        with these weights). What each part costs: docs/pole.md.
        """
        weights = self._one(net, weights_1d)
        proven, needed = self._proven_steps(net, weights), self.solve_steps
        if self.variant.needs_generalisation:
            short = min(needed, GENERALISATION_STEPS)
            if proven < short and int(self.balanced_steps(net, weights, max_steps=short)[0]) < short:
                return False
            steps, _ = self._run(net, weights, generalisation_starts(), GENERALISATION_STEPS,
                                 stop_below=GENERALISATION_SOLVED)  # ends once 200 passes are out of reach
            if np.count_nonzero(steps[0] >= GENERALISATION_STEPS) < GENERALISATION_SOLVED:
                return False
        return proven >= needed or int(self.balanced_steps(net, weights, max_steps=needed)[0]) >= needed

    def trajectory(self, net: nn.Module, weights_1d: torch.Tensor | np.ndarray, *,
                   max_steps: int | None = None, start: np.ndarray | None = None) -> np.ndarray:
        """States ``[T + 1, 6]`` of one episode: the start, then the state after each action.

        The episode runs until failure (the last row is the failing state) or
        for ``max_steps`` (default: the task's) actions.
        """
        weights = self._one(net, weights_1d)
        max_steps = check_int("max_steps", max_steps, 1, none_ok=True) or self.max_steps
        first = self.start() if start is None else np.asarray(start, dtype=np.float64)
        if first.shape != (6,):
            raise ValueError(f"start must have shape [6], got {list(first.shape)}")
        record: list[np.ndarray] = [first.copy()]
        self._run(net, weights, first[None], max_steps, record=record)
        return np.stack(record)

    def report(self, net: nn.Module, weights: torch.Tensor | np.ndarray, *, solve_check: bool = False) -> dict[str, Any]:
        """Steps balanced and fitness over ``max_steps``, and the generalisation score (of 625).

        Costs the fitness episode (up to ``max_steps``) and one 1000-step batch
        of 625 episodes; ``solve_check=True`` adds the full :meth:`is_solved`
        criterion (a 100,000-step episode).
        """
        w = self._one(net, weights)
        steps, jiggle_sum = self._run(net, w, self.start()[None], self.max_steps, track_jiggle=True)
        t = int(steps[0, 0])
        fitness = float(t) if self.variant.fitness == "steps" else float(
            gruau_fitness(t, jiggle_sum[0, 0], max_steps=self.max_steps))
        result: dict[str, Any] = {
            "variant": self.variant.name, "balanced_steps": t, "max_steps": self.max_steps,
            "fitness": fitness, "generalisation": self.generalisation_score(net, w),
            "generalisation_of": len(generalisation_starts()), "seed": self.seed,
        }
        if solve_check:
            result["solved"] = self.is_solved(net, w)
        return result

    # -------------------------------------------------------------- internals
    def _proven_steps(self, net: nn.Module, weights: torch.Tensor) -> int:
        """``max_steps`` if the last :meth:`evaluate` on ``net`` balanced these exact weights ``[1, L]``, else 0."""
        ref, rows = self._full_episode
        if ref is not None and ref() is net and _key(weights[0]) in rows:
            return self.max_steps
        return 0

    def _force(self, y: np.ndarray) -> np.ndarray:
        if self.force_map == "logistic":  # == (1 / (1 + exp(-y)) - 0.5) * 20, without overflow
            # libm's tanh (the compiled loop's): numpy's SIMD tanh differs from it in the last bit for many inputs
            return 10.0 * np.fromiter(map(math.tanh, (0.5 * y).tolist()), dtype=np.float64, count=len(y))
        return (np.clip(y, 0.0, 1.0) - 0.5) * 20.0

    def runs_compiled(self, net: nn.Module, weights: torch.Tensor) -> bool:
        """Whether episodes of ``net`` with ``weights`` run in the compiled loop (see ``kernel``)."""
        if self.kernel == "python":
            return False
        fits = (pole_kernel.AVAILABLE and isinstance(net, CompiledNetwork) and net.n_outputs == 1
                and net.dtype in _NUMPY_DTYPES and weights.dtype == net.dtype)
        if self.kernel == "compiled" and not fits:
            raise ValueError(f"kernel='compiled' runs a float32/float64 CompiledNetwork with one output, got "
                             f"{type(net).__name__} ({getattr(net, 'dtype', None)}); use kernel='auto' or 'python'")
        return fits

    def _run(self, net: nn.Module, weights: torch.Tensor, starts: np.ndarray, max_steps: int, *,
             track_jiggle: bool = False, record: list[np.ndarray] | None = None,
             stop_below: int = 1) -> tuple[np.ndarray, np.ndarray | None]:
        """Balanced steps ``[P, B]`` and, if asked, the jiggle over the last 100 balanced steps ``[P, B]``.

        Row ``p * B + b`` of the batch is candidate ``p`` from start ``b``.
        The loop ends early once fewer than ``stop_below`` episodes are still
        running (the steps of those are then undercounted).
        ``record`` (for ``P = B = 1``) collects the state after every action.
        The compiled loop (:meth:`runs_compiled`) runs each episode on its own:
        with ``stop_below`` it skips a candidate's remaining starts once fewer
        than ``stop_below`` can balance ``max_steps`` (those count 0 steps).
        """
        if self.runs_compiled(net, weights):
            rows = None if record is None else np.zeros((max_steps + 1, 6))
            w = weights.detach().cpu().numpy()
            steps, jiggle_sum, n = pole_kernel.run_episodes(
                net.layout(), w, np.asarray(starts, dtype=np.float64), self._spec, max_steps=max_steps,
                track_jiggle=track_jiggle, stop_below=stop_below, record=rows)
            if record is not None:
                record.extend(rows[1:n])
            return steps, jiggle_sum
        P, B = weights.shape[0], starts.shape[0]
        N = P * B
        params = self.variant.params
        state = np.tile(np.asarray(starts, dtype=np.float64), (P, 1))
        steps = np.zeros(N, dtype=np.int64)
        rows = np.arange(N)  # the episodes still running
        ring = np.zeros((JIGGLE_WINDOW, N)) if track_jiggle else None
        dtype, inputs, inverse_scales = weights.dtype, self._inputs, 1.0 / self._scales
        as_numpy = _NUMPY_DTYPES.get(dtype)  # build x in the net's dtype directly where numpy has it
        bounded, limits = self._bounded, self._limits
        hidden = None
        with torch.no_grad():
            for t in range(max_steps):
                if as_numpy is None:
                    x = torch.from_numpy(state[:, inputs] * inverse_scales).to(dtype)
                else:
                    x = torch.from_numpy(np.multiply(state[:, inputs], inverse_scales, dtype=as_numpy))
                y, hidden = net.step(x.view(P, B, -1), hidden, weights=weights)
                force = self._force(y.reshape(N).numpy().astype(np.float64))  # n_outputs == 1
                everyone = len(rows) == N
                new = simulate(state if everyone else state[rows], force if everyone else force[rows], params)
                ok = (np.abs(new[:, bounded]) <= limits).all(axis=1)  # NaN fails too
                if everyone:
                    state = new
                else:
                    state[rows] = new
                if record is not None:
                    record.append(new[0].copy())
                if not ok.all():
                    rows, new = rows[ok], new[ok]
                    if len(rows) < stop_below:
                        break
                steps[rows] += 1
                if ring is not None:
                    ring[t % JIGGLE_WINDOW, rows] = np.abs(new[:, :4]).sum(axis=1)  # jiggle()
        jiggle_sum = None
        if ring is not None:  # slot by slot (ring.sum(axis=0) adds pairwise when N == 1)
            jiggle_sum = ring[0].copy()
            for row in ring[1:]:
                jiggle_sum += row
            jiggle_sum = jiggle_sum.reshape(P, B)
        return steps.reshape(P, B), jiggle_sum

    def _check(self, net: nn.Module, weights: torch.Tensor | np.ndarray) -> torch.Tensor:
        return checked_weights(net, weights, n_inputs=self.n_inputs, n_outputs=self.n_outputs, task=f"the {self.variant.name} task")

    def _one(self, net: nn.Module, weights_1d: torch.Tensor | np.ndarray) -> torch.Tensor:
        """A single weight vector ``[L]`` (or an already batched ``[1, L]``) as ``[1, L]`` in the net's dtype."""
        weights = torch.as_tensor(weights_1d)
        if weights.ndim == 1:
            weights = weights[None]
        if weights.ndim != 2 or weights.shape[0] != 1:
            raise ValueError(f"weights_1d must have shape [L], got {list(torch.as_tensor(weights_1d).shape)}")
        return self._check(net, weights.to(network_dtype(net, weights)))



def _key(row: torch.Tensor) -> bytes:
    """The exact bytes of one weight row (dtype included by length), to recognise it again."""
    return row.detach().cpu().contiguous().numpy().tobytes()

