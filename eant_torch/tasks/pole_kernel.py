"""Pole-balancing episodes in one compiled loop: network step, physics, failure test and jiggle (numba).

:func:`run_episodes` runs every candidate from every start, each episode to
its own end, in one ``@njit`` loop over candidates x starts x steps. It is
:class:`~eant_torch.tasks.pole.PoleTask`'s default where numba is importable
(:data:`AVAILABLE`); the task's Python loop (``kernel="python"``) is the
reference it is tested against.

The network part is not a second reading of the genome: it runs the
:class:`~eant_torch.genome.compiler.NetworkLayout` the compiler laid out (the
same levels, dense weight blocks, recurrent block and tanh-as-sigmoid form),
adding every product in the order the compiled network's small matrix
products add them, in the network's dtype (float32 or float64). The physics
is :mod:`~eant_torch.tasks.cartpole_physics`' RK4 step written out on
scalars, operation for operation. Elementary functions are libm's
(``exp``, ``sin``, ``cos``, ``tanh``), the ones the reference calls on a
handful of rows, so the two loops give the same bits. They can differ in the
last bit where the reference's torch kernels take a vectorised path (a
sigmoid or tanh group of 8 or more values: torch's SLEEF exp) or BLAS (a
matrix product of 400 or more multiply-adds: MKL, with fused multiply-adds),
as for wide generalisation batches; tests/test_pole_kernel.py checks both.

The numba cache (``cache=True``) keeps the machine code beside this module
in ``__pycache__``: a process compiles it once per dtype, then loads it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from eant_torch.genome.compiler import NetworkLayout
from eant_torch.tasks.cartpole_physics import CartPoleParams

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
    ``stop_below`` > 1 a candidate's remaining starts are skipped (0 steps)
    once fewer than ``stop_below`` of its episodes can still balance
    ``max_steps``. ``record [max_steps + 1, 6]`` (only for ``P = B = 1``)
    receives the start and the state after each action.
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
def _njit(fn):  # noqa: ANN001, ANN202 - numba's decorator, or the plain function without numba
    return fn if numba is None else numba.njit(cache=True)(fn)


@_njit
def _derivs(x_dot, th1, w1, th2, w2, f, g, M, muc, m1, l1, ml1, q1, m2, l2, ml2, q2, two):  # noqa: ANN001, ANN202
    """cartpole_physics._derivs on scalars: the same operations in the same order."""
    c1 = math.cos(th1)
    s1 = math.sin(th1)
    gs1 = g * s1
    r1 = q1 * w1
    fsum = 0.0 + (ml1 * w1 * w1 * s1 + 0.75 * m1 * c1 * (r1 - gs1))
    msum = 0.0 + m1 * (1.0 - 0.75 * c1 * c1)
    c2 = gs2 = r2 = 0.0
    if two:
        c2 = math.cos(th2)
        s2 = math.sin(th2)
        gs2 = g * s2
        r2 = q2 * w2
        fsum = fsum + (ml2 * w2 * w2 * s2 + 0.75 * m2 * c2 * (r2 - gs2))
        msum = msum + m2 * (1.0 - 0.75 * c2 * c2)
    sign = 1.0 if x_dot > 0 else (-1.0 if x_dot < 0 else 0.0)
    xacc = (f - muc * sign + fsum) / (M + msum)
    a1 = -0.75 * (xacc * c1 - gs1 + r1) / l1
    a2 = -0.75 * (xacc * c2 - gs2 + r2) / l2 if two else 0.0
    return xacc, a1, a2


@_njit
def _action(s, f, ph, two, substeps):  # noqa: ANN001, ANN202
    """One network action in place on ``s [6]``: ``substeps`` RK4 steps (cartpole_physics._rk4)."""
    g, M, muc, h, hh, h6 = ph[0], ph[1], ph[2], ph[3], ph[4], ph[5]
    m1, l1, ml1, q1, m2, l2, ml2, q2 = ph[6], ph[7], ph[8], ph[9], ph[10], ph[11], ph[12], ph[13]
    x, v, t1, w1, t2, w2 = s[0], s[1], s[2], s[3], s[4], s[5]
    for _ in range(substeps):
        ax, a1, a2 = _derivs(v, t1, w1, t2, w2, f, g, M, muc, m1, l1, ml1, q1, m2, l2, ml2, q2, two)
        # a = (v, ax, w1, a1, w2, a2)
        bx, b1, b2 = _derivs(v + hh * ax, t1 + hh * w1, w1 + hh * a1, t2 + hh * w2, w2 + hh * a2,
                             f, g, M, muc, m1, l1, ml1, q1, m2, l2, ml2, q2, two)
        bv, bw1, bw2 = v + hh * ax, w1 + hh * a1, w2 + hh * a2  # b's position derivatives
        cx, c1, c2 = _derivs(v + hh * bx, t1 + hh * bw1, w1 + hh * b1, t2 + hh * bw2, w2 + hh * b2,
                             f, g, M, muc, m1, l1, ml1, q1, m2, l2, ml2, q2, two)
        cv, cw1, cw2 = v + hh * bx, w1 + hh * b1, w2 + hh * b2
        dx, d1, d2 = _derivs(v + h * cx, t1 + h * cw1, w1 + h * c1, t2 + h * cw2, w2 + h * c2,
                             f, g, M, muc, m1, l1, ml1, q1, m2, l2, ml2, q2, two)
        dv, dw1, dw2 = v + h * cx, w1 + h * c1, w2 + h * c2
        x = x + h6 * (v + 2.0 * bv + 2.0 * cv + dv)
        v = v + h6 * (ax + 2.0 * bx + 2.0 * cx + dx)
        t1 = t1 + h6 * (w1 + 2.0 * bw1 + 2.0 * cw1 + dw1)
        w1 = w1 + h6 * (a1 + 2.0 * b1 + 2.0 * c1 + d1)
        if two:
            t2 = t2 + h6 * (w2 + 2.0 * bw2 + 2.0 * cw2 + dw2)
            w2 = w2 + h6 * (a2 + 2.0 * b2 + 2.0 * c2 + d2)
    s[0], s[1], s[2], s[3], s[4], s[5] = x, v, t1, w1, t2, w2


@_njit
def _episodes(weights, slots, weight_scale, n_slots, n_in, n_neurons, levels, rec_lo, rec_rows, rec_offset,  # noqa: ANN001, ANN202, C901
              state_columns, output_column, output_offset, starts, columns, inverse_scales, c,
              ph, two, substeps, clip, max_steps, track_jiggle, stop_below, record, steps, jiggle):
    zero, one, minus_one, dbl = c[0], c[1], c[2], c[3]
    P, L = weights.shape
    B = starts.shape[0]
    n_state = state_columns.shape[0]
    angle_limit, track_limit = ph[14], ph[15]
    F = np.empty(n_slots, dtype=weights.dtype)
    acts = np.empty(n_neurons, dtype=weights.dtype)
    previous = np.zeros(n_state, dtype=weights.dtype)
    x = np.empty(n_in, dtype=weights.dtype)
    s = np.empty(6)
    ring = np.zeros(_JIGGLE_WINDOW)
    recorded = 0
    for p in range(P):
        F[:] = zero
        for i in range(L):  # index_add_ of the (tanh-doubled) weights, in gene order
            F[slots[i]] += weights[p, i] * weight_scale[i]
        failed = 0
        for b in range(B):
            if B - failed < stop_below:
                break
            s[:] = starts[b]
            ring[:] = 0.0
            if record.shape[0]:
                record[0, :] = s
                recorded = 1
            balanced = 0
            for t in range(max_steps):
                # ------- network: inputs, recurrent block (not at the first step), levels, output
                for j in range(n_in):
                    x[j] = s[columns[j]]  # rounded to the network's dtype, then scaled in it
                    x[j] = x[j] * inverse_scales[j]
                for r in range(n_neurons):
                    acc = zero
                    for j in range(n_in):
                        acc += F[r * n_in + j] * x[j]
                    acts[r] = acc
                if t > 0:
                    for r in range(rec_rows):
                        acc = zero
                        for j in range(n_state):
                            acc += F[rec_offset + r * n_state + j] * previous[j]
                        acts[rec_lo + r] = acts[rec_lo + r] + acc
                for level in range(levels.shape[0]):
                    start, m, tanh_start, n_tanh = levels[level, 0], levels[level, 1], levels[level, 2], levels[level, 3]
                    sigmoid_start, n_sigmoid, lo, k, offset = (levels[level, 4], levels[level, 5], levels[level, 6],
                                                               levels[level, 7], levels[level, 8])
                    if k:
                        for r in range(m):
                            acc = zero
                            for j in range(k):
                                acc += F[offset + r * k + j] * acts[lo + j]
                            acts[start + r] = acts[start + r] + acc
                    for i in range(tanh_start, tanh_start + n_tanh):
                        acts[i] = minus_one + dbl * (one / (one + math.exp(-acts[i])))
                    for i in range(sigmoid_start, sigmoid_start + n_sigmoid):
                        acts[i] = one / (one + math.exp(-acts[i]))
                y = np.float64(acts[output_column] * F[output_offset])
                for j in range(n_state):
                    previous[j] = acts[state_columns[j]]
                if clip:
                    a = 0.0 if y < 0.0 else (1.0 if y > 1.0 else y)
                    force = (a - 0.5) * 20.0
                else:
                    force = 10.0 * math.tanh(0.5 * y)
                # ------- physics, failure test, jiggle
                _action(s, force, ph, two, substeps)
                if record.shape[0]:
                    record[t + 1, :] = s
                    recorded = t + 2
                inside = abs(s[0]) <= track_limit and abs(s[2]) <= angle_limit
                if two:
                    inside = inside and abs(s[4]) <= angle_limit
                if not inside:  # NaN fails too
                    break
                balanced += 1
                if track_jiggle:
                    ring[t % _JIGGLE_WINDOW] = abs(s[0]) + abs(s[1]) + abs(s[2]) + abs(s[3])
            previous[:] = zero
            steps[p, b] = balanced
            if balanced < max_steps:
                failed += 1
            if track_jiggle:
                total = ring[0]
                for j in range(1, _JIGGLE_WINDOW):
                    total += ring[j]
                jiggle[p, b] = total
    return recorded
