"""Pole-balancing episodes in one compiled loop: network step, physics, failure test and jiggle (numba).

:func:`run_episodes` runs every candidate from every start, each episode to
its own end, in one ``@njit`` loop. It is
:class:`~eant_torch.tasks.pole.PoleTask`'s default where numba is importable
(:data:`AVAILABLE`); the task's Python loop (``kernel="python"``) is the
reference it is tested against.

Up to :data:`LANES` episodes step side by side, one per lane, and a lane
takes the next episode (candidate-major order) as soon as its own ends. The
physics of a step is a loop over the lanes in straight-line arithmetic,
which LLVM vectorises; the physics' sine and cosine
(:func:`~eant_torch.tasks.cartpole_physics.sin_cos`) are part of it, as
plain arithmetic rather than library calls.

The network part is not a second reading of the genome: it runs the
:class:`~eant_torch.genome.compiler.NetworkLayout` the compiler laid out (the
same levels, dense weight blocks, recurrent block and tanh-as-sigmoid form),
adding every product in the order the compiled network's small matrix
products add them, in the network's dtype (float32 or float64). The physics
is :mod:`~eant_torch.tasks.cartpole_physics`' RK4 step, operation for
operation. Its ``exp`` and ``tanh`` are libm's, the ones the reference calls
on a handful of rows, so the two loops give the same bits. They can differ
in the last bit where the reference's torch kernels take a vectorised path
(a sigmoid or tanh group of 8 or more values: torch's SLEEF exp) or BLAS (a
matrix product of 400 or more multiply-adds: MKL, with fused multiply-adds),
as for wide generalisation batches; tests/test_pole_kernel.py checks both.

The numba cache (``cache=True``) keeps the machine code beside this module
in ``__pycache__``: a process compiles it once per dtype (some seconds),
then loads it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from eant_torch.genome.compiler import NetworkLayout
from eant_torch.tasks.cartpole_physics import CartPoleParams, sin_cos_inline

try:
    import numba
except ImportError:  # the task falls back to its Python loop
    numba = None

__all__ = ["AVAILABLE", "EpisodeSpec", "run_episodes"]

#: Whether numba is importable (the compiled loop can run).
AVAILABLE = numba is not None

_JIGGLE_WINDOW = 100
_DTYPES = (np.float32, np.float64)


@dataclass(frozen=True)
class EpisodeSpec:
    """What an episode needs besides the network: physics, inputs, bounds, force map."""

    params: CartPoleParams
    columns: tuple[int, ...]  # state columns fed to the network
    inverse_scales: np.ndarray  # [n_inputs] float64, 1 / scale
    angle_limit: float
    track_limit: float
    clip: bool  # force_map "clip" (else "logistic")


def run_episodes(layout: NetworkLayout, weights: np.ndarray, starts: np.ndarray, spec: EpisodeSpec, *,
                 max_steps: int, track_jiggle: bool = False, stop_below: int = 1,
                 record: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None, int]:
    """Steps balanced ``[P, B]``, the jiggle sums ``[P, B]`` (or None) and the rows written to ``record``.

    ``weights [P, L]`` (float32 or float64: the network's dtype), ``starts
    [B, 6]``. Episode ``(p, b)`` is candidate ``p`` from start ``b`` with zero
    recurrent state. The jiggle sum adds, ring slot by ring slot, the jiggle
    of the last 100 balanced states (as the Python loop's ring). With
    ``stop_below`` > 1 a candidate's starts not yet begun are skipped (0
    steps) once fewer than ``stop_below`` of its episodes can still balance
    ``max_steps``; whether at least ``stop_below`` balance is then the same
    as with all its episodes run. ``record [max_steps + 1, 6]`` (only for
    ``P = B = 1``) receives the start and the state after each action.
    """
    if numba is None:
        raise RuntimeError("the compiled pole loop needs numba (pip install numba); use kernel='python'")
    if weights.dtype.type not in _DTYPES:
        raise ValueError(f"weights must be float32 or float64, got {weights.dtype}")
    dtype = weights.dtype.type
    P, B = weights.shape[0], starts.shape[0]
    if record is None:
        record = np.zeros((0, 6))
    elif P * B != 1 or record.shape != (max_steps + 1, 6):
        raise ValueError(f"record needs P = B = 1 and shape [{max_steps + 1}, 6], got P={P}, B={B}, "
                         f"{list(record.shape)}")
    k = spec.params._constants
    two = spec.params.n_poles == 2
    physics = np.array([k.g, k.M, k.muc, k.h, 0.5 * k.h, k.h / 6.0,
                        k.m[0], k.l[0], k.ml[0], k.q[0],
                        k.m[1] if two else 0.0, k.l[1] if two else 0.0, k.ml[1] if two else 0.0,
                        k.q[1] if two else 0.0, spec.angle_limit, spec.track_limit])
    steps = np.zeros((P, B), dtype=np.int64)
    jiggle = np.zeros((P, B))
    recorded = _episodes(
        np.ascontiguousarray(weights), layout.slots, layout.weight_scale.astype(dtype), layout.n_slots,
        layout.n_inputs, layout.n_neurons, layout.levels, layout.rec_lo, layout.rec_rows, layout.rec_offset,
        layout.state_columns, int(layout.output_columns[0]), layout.output_offset,
        np.ascontiguousarray(starts, dtype=np.float64), np.asarray(spec.columns, dtype=np.int64),
        spec.inverse_scales.astype(dtype), np.array([0.0, 1.0, -1.0, 2.0], dtype=dtype),
        physics, bool(two), spec.params.substeps, spec.clip, max_steps, bool(track_jiggle), int(stop_below),
        record, steps, jiggle)
    return steps, (jiggle if track_jiggle else None), int(recorded)


# ------------------------------------------------------------------ kernel
#: Episodes stepped side by side: the physics of a step runs as loops over these lanes, which LLVM
#: turns into vector instructions (4 float64 per AVX2 operation); each lane takes the next episode
#: when its own ends.
LANES = 64

# Rows of the lanes' physics array Z [_Z_ROWS, LANES]: the state (0-5), the force and the four RK4
# stages' accelerations (cart, pole 1, pole 2). One array keeps the lane loops free of aliasing checks.
_FORCE, _A, _B, _C, _D = 6, 7, 10, 13, 16
_Z_ROWS = 19


def _njit(fn):  # noqa: ANN001, ANN202 - numba's decorator, or the plain function without numba
    # error_model="numpy": a division by zero gives inf (as in numpy) instead of raising; without that
    # check the loops over lanes vectorise. The physics never divides by zero.
    return fn if numba is None else numba.njit(cache=True, error_model="numpy")(fn)


_sin_cos = sin_cos_inline


@_njit
def _derivs(Z, n, ph, two, h, row, before, out):  # noqa: ANN001, ANN202
    """cartpole_physics._derivs at an RK4 stage's state, for lanes ``0 .. n-1``: the same operations.

    The stage's state is the state in rows 0-5 (``row < 0``) or ``s + h k``
    with ``k`` the stage in rows ``row .. row + 2``; its angles move with
    the state's angular velocities after a first stage (``before < 0``),
    else with ``w + h/2 k'``, ``k'`` the stage in rows ``before ..``
    (cartpole_physics._rk4). Writes the accelerations to rows ``out .. out + 2``.
    """
    g, M, muc, hh = ph[0], ph[1], ph[2], ph[4]
    m1, l1, ml1, q1, m2, l2, ml2, q2 = ph[6], ph[7], ph[8], ph[9], ph[10], ph[11], ph[12], ph[13]
    for lane in range(n):
        x_dot, th1, w1, th2, w2 = Z[1, lane], Z[2, lane], Z[3, lane], Z[4, lane], Z[5, lane]
        if row >= 0:
            p1, p2 = w1, w2
            if before >= 0:
                p1 = w1 + hh * Z[before + 1, lane]
                p2 = w2 + hh * Z[before + 2, lane]
            x_dot, th1, w1 = x_dot + h * Z[row, lane], th1 + h * p1, w1 + h * Z[row + 1, lane]
            th2, w2 = th2 + h * p2, w2 + h * Z[row + 2, lane]
        s1, c1 = _sin_cos(th1)
        gs1 = g * s1
        r1 = q1 * w1
        fsum = 0.0 + (ml1 * w1 * w1 * s1 + 0.75 * m1 * c1 * (r1 - gs1))
        msum = 0.0 + m1 * (1.0 - 0.75 * c1 * c1)
        c2 = gs2 = r2 = 0.0
        if two:
            s2, c2 = _sin_cos(th2)
            gs2 = g * s2
            r2 = q2 * w2
            fsum = fsum + (ml2 * w2 * w2 * s2 + 0.75 * m2 * c2 * (r2 - gs2))
            msum = msum + m2 * (1.0 - 0.75 * c2 * c2)
        sign = 1.0 if x_dot > 0 else (-1.0 if x_dot < 0 else 0.0)
        xacc = (Z[_FORCE, lane] - muc * sign + fsum) / (M + msum)
        Z[out, lane] = xacc
        Z[out + 1, lane] = -0.75 * (xacc * c1 - gs1 + r1) / l1
        Z[out + 2, lane] = -0.75 * (xacc * c2 - gs2 + r2) / l2 if two else 0.0


@_njit
def _action(Z, n, ph, two, substeps):  # noqa: ANN001, ANN202
    """One network action on the states in rows 0-5 of lanes ``0 .. n-1``: ``substeps`` RK4 steps."""
    h, hh, h6 = ph[3], ph[4], ph[5]
    for _ in range(substeps):
        _derivs(Z, n, ph, two, 0.0, -1, -1, _A)
        _derivs(Z, n, ph, two, hh, _A, -1, _B)
        _derivs(Z, n, ph, two, hh, _B, _A, _C)
        _derivs(Z, n, ph, two, h, _C, _B, _D)
        for lane in range(n):
            v, w1, w2 = Z[1, lane], Z[3, lane], Z[5, lane]
            ax, a1, a2 = Z[_A, lane], Z[_A + 1, lane], Z[_A + 2, lane]
            bx, b1, b2 = Z[_B, lane], Z[_B + 1, lane], Z[_B + 2, lane]
            cx, c1, c2 = Z[_C, lane], Z[_C + 1, lane], Z[_C + 2, lane]
            dx, d1, d2 = Z[_D, lane], Z[_D + 1, lane], Z[_D + 2, lane]
            bv, bw1, bw2 = v + hh * ax, w1 + hh * a1, w2 + hh * a2  # the stages' position derivatives
            cv, cw1, cw2 = v + hh * bx, w1 + hh * b1, w2 + hh * b2
            dv, dw1, dw2 = v + h * cx, w1 + h * c1, w2 + h * c2
            Z[0, lane] = Z[0, lane] + h6 * (v + 2.0 * bv + 2.0 * cv + dv)
            Z[1, lane] = v + h6 * (ax + 2.0 * bx + 2.0 * cx + dx)
            Z[2, lane] = Z[2, lane] + h6 * (w1 + 2.0 * bw1 + 2.0 * cw1 + dw1)
            Z[3, lane] = w1 + h6 * (a1 + 2.0 * b1 + 2.0 * c1 + d1)
            if two:
                Z[4, lane] = Z[4, lane] + h6 * (w2 + 2.0 * bw2 + 2.0 * cw2 + dw2)
                Z[5, lane] = w2 + h6 * (a2 + 2.0 * b2 + 2.0 * c2 + d2)


@_njit
def _network(Fl, n, n_in, n_neurons, levels, rec_lo, rec_rows, rec_offset, state_columns, output_column,  # noqa: ANN001, ANN202
             output_offset, Z, columns, inverse_scales, c, t, x, acts, previous, y):
    """One network step of lanes ``0 .. n-1`` (weights ``Fl [n_slots, LANES]``): the command ``y [LANES]``.

    Per lane the same sums in the same order as the compiled network's small
    matrix products; the recurrent block is added from a lane's second step on.
    """
    zero, one, minus_one, dbl = c[0], c[1], c[2], c[3]
    n_state = state_columns.shape[0]
    for j in range(n_in):
        column, scale = columns[j], inverse_scales[j]
        for lane in range(n):
            x[j, lane] = Z[column, lane]  # rounded to the network's dtype, then scaled in it
            x[j, lane] = x[j, lane] * scale
    for r in range(n_neurons):
        for lane in range(n):
            acts[r, lane] = zero
        for j in range(n_in):
            for lane in range(n):
                acts[r, lane] += Fl[r * n_in + j, lane] * x[j, lane]
    for r in range(rec_rows):
        for lane in range(n):
            if t[lane] > 0:
                acc = zero
                for j in range(n_state):
                    acc += Fl[rec_offset + r * n_state + j, lane] * previous[j, lane]
                acts[rec_lo + r, lane] = acts[rec_lo + r, lane] + acc
    for level in range(levels.shape[0]):
        start, m, tanh_start, n_tanh = levels[level, 0], levels[level, 1], levels[level, 2], levels[level, 3]
        sigmoid_start, n_sigmoid, lo, k, offset = (levels[level, 4], levels[level, 5], levels[level, 6],
                                                   levels[level, 7], levels[level, 8])
        if k:
            for r in range(m):
                for lane in range(n):
                    acc = zero
                    for j in range(k):
                        acc += Fl[offset + r * k + j, lane] * acts[lo + j, lane]
                    acts[start + r, lane] = acts[start + r, lane] + acc
        for i in range(tanh_start, tanh_start + n_tanh):
            for lane in range(n):
                acts[i, lane] = minus_one + dbl * (one / (one + math.exp(-acts[i, lane])))
        for i in range(sigmoid_start, sigmoid_start + n_sigmoid):
            for lane in range(n):
                acts[i, lane] = one / (one + math.exp(-acts[i, lane]))
    for lane in range(n):
        y[lane] = np.float64(acts[output_column, lane] * Fl[output_offset, lane])
    for j in range(n_state):
        for lane in range(n):
            previous[j, lane] = acts[state_columns[j], lane]


@_njit
def _episodes(weights, slots, weight_scale, n_slots, n_in, n_neurons, levels, rec_lo, rec_rows, rec_offset,  # noqa: ANN001, ANN202, C901
              state_columns, output_column, output_offset, starts, columns, inverse_scales, c,
              ph, two, substeps, clip, max_steps, track_jiggle, stop_below, record, steps, jiggle):
    """:func:`run_episodes`' loop: fills ``steps``, ``jiggle`` (and ``record``), returns the rows recorded."""
    zero = c[0]
    P, L = weights.shape
    B = starts.shape[0]
    n_state = state_columns.shape[0]
    angle_limit, track_limit = ph[14], ph[15]
    F = np.zeros((P, n_slots), dtype=weights.dtype)
    for p in range(P):
        for i in range(L):  # index_add_ of the (tanh-doubled) weights, in gene order
            F[p, slots[i]] += weights[p, i] * weight_scale[i]
    Fl = np.empty((n_slots, LANES), dtype=weights.dtype)
    acts = np.empty((n_neurons, LANES), dtype=weights.dtype)
    previous = np.zeros((n_state, LANES), dtype=weights.dtype)
    x = np.empty((n_in, LANES), dtype=weights.dtype)
    y = np.empty(LANES)
    Z = np.zeros((_Z_ROWS, LANES))
    ring = np.zeros((LANES, _JIGGLE_WINDOW))
    lane_p = np.empty(LANES, dtype=np.int64)
    lane_b = np.empty(LANES, dtype=np.int64)
    t = np.zeros(LANES, dtype=np.int64)
    slot = np.zeros(LANES, dtype=np.int64)
    ended = np.zeros(LANES, dtype=np.bool_)
    failed = np.zeros(P, dtype=np.int64)
    recorded = 0
    if record.shape[0]:
        record[0, :] = starts[0]
        recorded = 1
    if max_steps == 0 or P * B == 0:
        return recorded
    # Episode e = p * B + b, begun in order; a candidate's later starts are skipped (0 steps) once fewer
    # than stop_below of its episodes can still balance max_steps.
    following = 0
    n = 0
    while n < LANES:
        following = _next_episode(following, P, B, failed, stop_below)
        if following >= P * B:
            break
        _begin(n, following // B, following % B, F, Fl, Z, starts, previous, ring, lane_p, lane_b, t, slot, zero)
        following += 1
        n += 1
    while n > 0:
        _network(Fl, n, n_in, n_neurons, levels, rec_lo, rec_rows, rec_offset, state_columns, output_column,
                 output_offset, Z, columns, inverse_scales, c, t, x, acts, previous, y)
        for lane in range(n):
            if clip:
                a = 0.0 if y[lane] < 0.0 else (1.0 if y[lane] > 1.0 else y[lane])
                Z[_FORCE, lane] = (a - 0.5) * 20.0
            else:
                Z[_FORCE, lane] = 10.0 * math.tanh(0.5 * y[lane])
        _action(Z, n, ph, two, substeps)
        for lane in range(n):
            step = t[lane]
            if record.shape[0]:
                record[step + 1, :] = Z[:6, 0]
                recorded = step + 2
            inside = abs(Z[0, lane]) <= track_limit and abs(Z[2, lane]) <= angle_limit
            if two:
                inside = inside and abs(Z[4, lane]) <= angle_limit
            ended[lane] = not inside  # NaN fails too
            if inside:
                if track_jiggle:  # ring slot step % 100, counted without a division
                    ring[lane, slot[lane]] = abs(Z[0, lane]) + abs(Z[1, lane]) + abs(Z[2, lane]) + abs(Z[3, lane])
                    slot[lane] = 0 if slot[lane] == _JIGGLE_WINDOW - 1 else slot[lane] + 1
                t[lane] = step + 1
                ended[lane] = step + 1 == max_steps
        for lane in range(n - 1, -1, -1):  # from the last: a lane moved down has been stepped
            if not ended[lane]:
                continue
            p, b, balanced = lane_p[lane], lane_b[lane], t[lane]
            steps[p, b] = balanced
            if balanced < max_steps:
                failed[p] += 1
            if track_jiggle:
                total = ring[lane, 0]
                for j in range(1, _JIGGLE_WINDOW):
                    total += ring[lane, j]
                jiggle[p, b] = total
            following = _next_episode(following, P, B, failed, stop_below)
            if following < P * B:
                _begin(lane, following // B, following % B, F, Fl, Z, starts, previous, ring, lane_p, lane_b,
                       t, slot, zero)
                following += 1
            else:
                n -= 1
                if lane != n:
                    _move(n, lane, Fl, Z, previous, ring, lane_p, lane_b, t, slot)
    return recorded


@_njit
def _next_episode(e, P, B, failed, stop_below):  # noqa: ANN001, ANN202
    """The first episode from ``e`` on whose candidate can still reach ``stop_below`` balanced starts."""
    while e < P * B:
        p = e // B
        if B - failed[p] >= stop_below:
            return e
        e = (p + 1) * B
    return e


@_njit
def _begin(lane, p, b, F, Fl, Z, starts, previous, ring, lane_p, lane_b, t, slot, zero):  # noqa: ANN001, ANN202
    """Lane ``lane`` starts candidate ``p`` from start ``b``: weights, state, zero recurrent state and ring."""
    for i in range(F.shape[1]):
        Fl[i, lane] = F[p, i]
    for j in range(6):
        Z[j, lane] = starts[b, j]
    for j in range(previous.shape[0]):
        previous[j, lane] = zero
    ring[lane, :] = 0.0
    lane_p[lane], lane_b[lane], t[lane], slot[lane] = p, b, 0, 0


@_njit
def _move(source, lane, Fl, Z, previous, ring, lane_p, lane_b, t, slot):  # noqa: ANN001, ANN202
    """Lane ``source``'s episode continues in lane ``lane``."""
    for i in range(Fl.shape[0]):
        Fl[i, lane] = Fl[i, source]
    for j in range(6):
        Z[j, lane] = Z[j, source]
    for j in range(previous.shape[0]):
        previous[j, lane] = previous[j, source]
    ring[lane, :] = ring[source, :]
    lane_p[lane], lane_b[lane], t[lane], slot[lane] = lane_p[source], lane_b[source], t[source], slot[source]
