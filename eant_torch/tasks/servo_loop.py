"""The fused closed-loop fitness: K look-and-move steps of P candidates in one compiled loop (numba).

:meth:`ServoTask.closed_loop_fitness` with ``loop="stepwise"`` steps a network
and the kernel of ``servo_kernel.py`` K times from Python: every step writes
the poses and the next image's inputs of all candidate-task pairs to memory,
runs the network's batched matmuls, and the actuation errors as separate ops.
Here :func:`fused_closed_loop` takes :data:`LANES` tasks at a time and runs
one candidate through all K steps on them before the next candidate: the
network pass (gene by gene, :class:`NetworkPlan`), the actuation error, the
move, the projection, eq. (1)'s summand and the next image's network inputs.
Everything a block of lanes needs lives in two scratch arrays (one in the
simulation's dtype, one in the network's), and every step is a series of
short loops over the lanes in straight-line arithmetic, which LLVM
vectorises.

The network is data, not code: one machine code serves every structure, so a
structure search pays no compile per network (the numba cache, ``cache=True``,
keeps it in ``__pycache__``: a process compiles it once per dtype,
some seconds, then loads it). The geometry is ``servo_kernel._errors``'
operation for operation, badness included; the rotation's sine and cosine
are plain arithmetic (:func:`~eant_torch.tasks.cartpole_physics.sin_cos` in
float64, :func:`_sin_cos32` in float32) so that their loops vectorise too.
The sums over the tasks are accumulated in float64. The numbers equal K
explicit steps of the reference loop up to rounding
(tests/test_closed_loop_kernel.py).
"""

from __future__ import annotations

import functools
import math
import weakref
from dataclasses import dataclass

import numba
import numpy as np
from numba import types
from numba.extending import overload
import torch
from torch import Tensor

from eant_torch.genome.compiler import CompiledNetwork
from eant_torch.tasks import camera
from eant_torch.tasks.cartpole_physics import sin_cos_inline
from eant_torch.tasks.servo_kernel import INPUT_SCALE, INVALID_PENALTY, MAX_MOVE, _scales

#: Tasks stepped side by side (longer rows amortise each short loop's start; 256 measured fastest).
LANES = 256
#: Scratch rows of a step's partial results, besides ``3M`` for the moved markers.
WORK_ROWS = 19


@dataclass(frozen=True)
class NetworkPlan:
    """A :class:`CompiledNetwork`'s structure as the plane-wise pass reads it (hashable: one graph per plan).

    Columns are the network's neuron columns; each term ``(slot, source)``
    multiplies weight slot ``slot`` of the filled weight rows ``F [P,
    n_slots]`` by input ``source`` (``inputs``), recurrent state ``source``
    (``recurrent``) or neuron column ``source`` (``levels``); slots no gene
    fills are left out (they are zero).
    """

    n_neurons: int
    inputs: tuple[tuple[tuple[int, int], ...], ...]  # per column: (slot, input index)
    recurrent: tuple[tuple[tuple[int, int], ...], ...]  # per column: (slot, state index)
    levels: tuple[tuple[tuple[tuple[tuple[int, int], ...], ...], int, int, int, int, int], ...]
    # per level: (per member column: (slot, source column)), start, tanh_start, n_tanh, sigmoid_start, n_sigmoid
    outputs: tuple[tuple[int, int], ...]  # per output: (column, slot)
    state_columns: tuple[int, ...]

    @staticmethod
    def cached(net: CompiledNetwork) -> NetworkPlan:
        """:meth:`of` ``net``, made once per network object."""
        plan = _plans.get(net)
        if plan is None:
            plan = _plans[net] = NetworkPlan.of(net)
        return plan

    @staticmethod
    def of(net: CompiledNetwork) -> NetworkPlan:
        """The plan of ``net`` (read from its compiled layout: ``_slots``, ``_levels``, ``_rec``, ...)."""
        n, n_in = net.n_neurons, net.n_inputs
        used = sorted(set(net._slots.tolist()))
        inputs: list[list[tuple[int, int]]] = [[] for _ in range(n)]
        recurrent: list[list[tuple[int, int]]] = [[] for _ in range(n)]
        rec_lo, rec_rows, rec_offset = net._rec
        level_terms = [[[] for _ in range(lv.m)] for lv in net._levels]
        for slot in used:
            if slot < n * n_in:
                inputs[slot // n_in].append((slot, slot % n_in))
            elif net.n_state and rec_offset <= slot < rec_offset + rec_rows * net.n_state:
                row, source = divmod(slot - rec_offset, net.n_state)
                recurrent[rec_lo + row].append((slot, source))
            else:
                for terms, lv in zip(level_terms, net._levels):
                    if lv.k and lv.offset <= slot < lv.offset + lv.m * lv.k:
                        row, source = divmod(slot - lv.offset, lv.k)
                        terms[row].append((slot, lv.lo + source))
        levels = tuple((tuple(tuple(t) for t in terms), lv.start, lv.tanh_start, lv.n_tanh, lv.sigmoid_start,
                        lv.n_sigmoid) for terms, lv in zip(level_terms, net._levels))
        outputs = tuple((int(c), net._out_offset + d) for d, c in enumerate(net._output_columns.tolist()))
        return NetworkPlan(n_neurons=n, inputs=tuple(tuple(t) for t in inputs),
                           recurrent=tuple(tuple(t) for t in recurrent), levels=levels, outputs=outputs,
                           state_columns=tuple(int(c) for c in net._state_columns.tolist()))


_plans: weakref.WeakKeyDictionary[CompiledNetwork, NetworkPlan] = weakref.WeakKeyDictionary()


def filled_weights(net: CompiledNetwork, weights: Tensor) -> Tensor:
    """The weight rows ``[P, n_slots]`` as the network's kernel fills them (tanh inputs doubled)."""
    if net._has_tanh:
        weights = weights * net._weight_scale
    return weights.new_zeros(weights.shape[0], net._n_slots).index_add_(1, net._slots, weights)


def _njit(fn):  # noqa: ANN001, ANN202 - numba's decorator with this module's options
    # error_model="numpy": a division by zero gives inf instead of raising, so the lane loops vectorise
    return numba.njit(cache=True, error_model="numpy")(fn)


_F = np.float32
_TWO_OVER_PI32, _ROUND32 = _F(0.636619772), _F(12582912.0)  # 1.5 * 2**23: adding it rounds to an integer
_PIO2_A, _PIO2_B, _PIO2_C = _F(1.5703125), _F(4.837512969970703125e-4), _F(7.54978995489188216e-8)
_S3, _S5, _S7 = _F(-1.6666654611e-1), _F(8.3321608736e-3), _F(-1.9515295891e-4)
_C4, _C6, _C8 = _F(4.166664568298827e-2), _F(-1.388731625493765e-3), _F(2.443315711809948e-5)
_HALF, _ONE, _TWO, _QUARTER, _FOUR = _F(0.5), _F(1.0), _F(2.0), _F(0.25), _F(4.0)
_ONE_HALF32 = _F(1.5)


def _sin_cos32(x):  # noqa: ANN001, ANN202
    """``(sin x, cos x)`` in float32 arithmetic (Cephes' sinf and cosf polynomials): within 2 ulp for
    ``|x| < 10``, 4e-7 for ``|x|`` up to 2,000 (the clamped command). The plan of
    :func:`~eant_torch.tasks.cartpole_physics.sin_cos` (a Cody-Waite reduction by pi/2, the quadrant
    picked by multiplying with 0 or 1), so that a loop of it vectorises 8 wide."""
    k = (x * _TWO_OVER_PI32 + _ROUND32) - _ROUND32
    r = ((x - k * _PIO2_A) - k * _PIO2_B) - k * _PIO2_C
    z = r * r
    s = r + (r * z) * (_S3 + z * (_S5 + z * _S7))
    c = (_ONE - _HALF * z) + (z * z) * (_C4 + z * (_C6 + z * _C8))
    quarter = ((k - _ONE_HALF32) * _QUARTER + _ROUND32) - _ROUND32  # floor(k / 4)
    q = k - _FOUR * quarter  # the quadrant, 0 .. 3
    half = ((q - _HALF) * _HALF + _ROUND32) - _ROUND32  # 0, 0, 1, 1
    odd = q - _TWO * half  # 0, 1, 0, 1
    even = _ONE - odd
    sine = (_ONE - _TWO * half) * (even * s + odd * c)
    cosine = (_ONE - _TWO * (half + odd - _TWO * half * odd)) * (even * c + odd * s)
    return sine, cosine


_sin_cos32 = numba.njit(inline="always", error_model="numpy")(_sin_cos32)

_T1, _T3, _T5, _T7 = _F(4.89352455891786e-03), _F(6.37261928875436e-04), _F(1.48572235717979e-05), _F(5.12229709037114e-08)
_T9, _T11, _T13 = _F(-8.60467152213735e-11), _F(2.00018790482477e-13), _F(-2.76076847742355e-16)
_U0, _U2, _U4, _U6 = _F(4.89352518554385e-03), _F(2.26843463243900e-03), _F(1.18534705686654e-04), _F(1.19825839466702e-06)
_TANH_CLAMP, _TANH_TINY = _F(7.90531110763549805), _F(0.0004)


@numba.njit(inline="always", error_model="numpy")
def _tanh32(x):  # noqa: ANN001, ANN202
    """``tanh x`` in float32 arithmetic, within 7 ulp (Eigen's rational approximation, no library call, so
    that a loop of it vectorises; torch's float32 tanh and sigmoid are within 1 ulp)."""
    y = min(max(x, -_TANH_CLAMP), _TANH_CLAMP)
    z = y * y
    p = y * (_T1 + z * (_T3 + z * (_T5 + z * (_T7 + z * (_T9 + z * (_T11 + z * _T13))))))
    q = _U0 + z * (_U2 + z * (_U4 + z * _U6))
    return x if abs(x) < _TANH_TINY else p / q


def _by_type(single, double):  # noqa: ANN001, ANN202
    """A function of one number that calls ``single`` on a float32 and ``double`` on a float64: in numba the
    choice is made as it compiles (so each dtype's machine code holds one), in Python on each call."""

    def chosen(x):  # noqa: ANN001, ANN202
        return single(x) if isinstance(x, np.float32) else double(x)

    @overload(chosen, inline="always")
    def _typed(x):  # noqa: ANN001, ANN202
        return (lambda x: single(x)) if x == types.float32 else (lambda x: double(x))

    return chosen


@numba.njit(inline="always", error_model="numpy")
def _half_tanh64(x):  # noqa: ANN001, ANN202
    return 1.0 / (1.0 + math.exp(-x)) * 2.0 - 1.0  # 2 sigmoid(x) - 1, as the compiled network computes it


@numba.njit(inline="always", error_model="numpy")
def _sigmoid64(x):  # noqa: ANN001, ANN202
    return 1.0 / (1.0 + math.exp(-x))


@numba.njit(inline="always", error_model="numpy")
def _half_tanh32(x):  # noqa: ANN001, ANN202
    return _tanh32(_HALF * x)


@numba.njit(inline="always", error_model="numpy")
def _sigmoid32(x):  # noqa: ANN001, ANN202
    return _HALF + _HALF * _tanh32(_HALF * x)


#: ``(sin x, cos x)`` in the precision of ``x``.
_sin_cos_of = _by_type(_sin_cos32, sin_cos_inline)
#: ``tanh(x / 2)``: a tanh neuron of doubled inputs.
_half_tanh_of = _by_type(_half_tanh32, _half_tanh64)
#: ``sigmoid x``.
_sigmoid_of = _by_type(_sigmoid32, _sigmoid64)


@functools.lru_cache(maxsize=256)
def plan_arrays(plan: NetworkPlan) -> tuple[np.ndarray, ...]:
    """``plan`` as the loop reads it (made once per plan).

    ``groups [G, 3]``: ``(column, first term, end)``, each column's terms of
    one kind in ``terms [T, 2]`` ``(slot, source)``, summed in order and added
    to the column: first the input groups, then the recurrent ones, then each
    level's; ``levels [L, 6]``: ``(first group, end, tanh start, n_tanh,
    sigmoid start, n_sigmoid)``; ``kinds [2, 2]``: the input and the
    recurrent groups' ranges; ``outputs [dof, 2]``:
    ``(column, slot)``; ``state [n_state]``: the state columns.
    """
    groups: list[tuple[int, int, int]] = []
    terms: list[tuple[int, int]] = []

    def add(column: int, column_terms) -> None:  # noqa: ANN001
        if column_terms:
            groups.append((column, len(terms), len(terms) + len(column_terms)))
            terms.extend(column_terms)

    for column, column_terms in enumerate(plan.inputs):
        add(column, column_terms)
    n_input_groups = len(groups)
    for column, column_terms in enumerate(plan.recurrent):
        add(column, column_terms)
    n_before_levels = len(groups)
    levels = []
    for members, start, tanh_start, n_tanh, sigmoid_start, n_sigmoid in plan.levels:
        first = len(groups)
        for row, column_terms in enumerate(members):
            add(start + row, column_terms)
        levels.append((first, len(groups), tanh_start, n_tanh, sigmoid_start, n_sigmoid))
    as_int = lambda rows, width: np.asarray(rows, dtype=np.int64).reshape(-1, width)  # noqa: E731
    return (as_int(groups, 3), as_int(terms, 2), as_int(levels, 6),
            as_int([(0, n_input_groups), (n_input_groups, n_before_levels)], 2),
            as_int(plan.outputs, 2), np.asarray(plan.state_columns, dtype=np.int64))


def _constants(dtype: np.dtype, n_markers: int) -> np.ndarray:
    """The geometry's constants in the simulation dtype, as ``_errors`` rounds them (see ``_C_*``)."""
    values = [0.0, 1.0, MAX_MOVE, camera.MIN_DEPTH, camera.FEATURE_LIMIT_X, camera.FEATURE_LIMIT_Y,
              camera.HALF_WIDTH, camera.HALF_HEIGHT, camera.OFF_SENSOR_PENALTY, camera.BEHIND_PENALTY,
              1.0 / camera.BADNESS_DEPTH_UNIT, camera.CLOSE_PENALTY, camera.SAFETY_DISTANCE, INVALID_PENALTY,
              1.0 / n_markers, INPUT_SCALE, SAFE_SQUARED_DISTANCE, *_scales(6)]
    return np.asarray(values, dtype=dtype)


(_C_ZERO, _C_ONE, _C_MAX_MOVE, _C_MIN_DEPTH, _C_LIMIT_X, _C_LIMIT_Y, _C_HALF_W, _C_HALF_H, _C_OFF, _C_BEHIND,
 _C_DEPTH_UNIT, _C_CLOSE, _C_SAFETY, _C_INVALID, _C_PER_MARKER, _C_INPUT_SCALE, _C_SAFE_SQUARED, _C_SCALES) = range(18)
#: A squared distance (mm^2) whose root is surely not below the safety distance, in float32 too.
SAFE_SQUARED_DISTANCE = camera.SAFETY_DISTANCE ** 2 * (1.0 + 1e-4)


def fused_closed_loop(plan: NetworkPlan, filled: Tensor, inputs: Tensor, rows: Tensor, target: Tensor,
                      focal: Tensor | None, columns: Tensor, *, steps: int,
                      task_log_floor: float | None = None) -> Tensor:
    """Eq. (1) ``[K, P]`` (float64) after each of ``K = steps`` look-and-move steps of every candidate.

    ``filled [P, n_slots]``: :func:`filled_weights`; ``inputs [n_inputs, s]``:
    the start image's network inputs. The network runs in the simulation's
    dtype (a float32 network in a float64 simulation in float64: one machine
    code per dtype);
    ``rows [3M, s]``, ``target [2M, s]``, ``focal [s]`` (None: nominal): the
    kernel's columns (``MoveErrors``); ``columns [dof (1 + K) + 2M K, s]``
    (``ServoTask._loop_block`` transposed): the actuation gain, each move's
    noise in controller units, each look's image noise (look 0's unused).
    With ``task_log_floor`` (mm) each step's value is the mean over the tasks
    of ``-log(max(RMS_i, floor))`` instead of eq. (1).
    """
    groups, terms, levels, kinds, outputs, state = plan_arrays(plan)
    sim = target.dtype
    focal = torch.full((target.shape[1],), camera.FOCAL_LENGTH, dtype=sim) if focal is None else focal
    numpy = lambda t: t.detach().to(sim).contiguous().numpy()  # noqa: E731 - the simulation's arrays
    out = np.zeros((steps, filled.shape[0]), dtype=np.float64)
    floor = -1.0 if task_log_floor is None else task_log_floor * task_log_floor  # mm^2, as the errors
    desired = numpy(target)
    _loop(numpy(filled), numpy(inputs), numpy(rows), desired, numpy(focal), numpy(columns), steps, len(outputs), floor,
          plan.n_neurons, groups, terms, levels, kinds, outputs, state, _constants(desired.dtype, len(desired) // 2), out)
    return torch.from_numpy(out)


@_njit
def _loop(F, inputs, rows, target, focal, columns, steps, dof, floor, n_neurons,  # noqa: ANN001, ANN202, C901
          groups, terms, levels, kinds, outputs, state_columns, c, out):
    """:func:`fused_closed_loop`'s loop: adds each block's per-step sums to ``out [K, P]``, then averages."""
    P = F.shape[0]
    n_in, s = inputs.shape
    M = target.shape[0] // 2
    n_state = state_columns.shape[0]
    # the simulation's scratch rows: the block's task data, then one candidate's pose and step
    r_rows, r_target, r_focal, r_columns = 0, 3 * M, 5 * M, 5 * M + 1
    r_pose = r_columns + columns.shape[0]  # 6 DOF: the moved points (3M rows); 3 DOF: the offset (3 rows)
    r_cmd = r_pose + 3 * M
    r_seen = r_cmd + dof
    r_sensed = r_seen + 2 * M
    r_error = r_sensed + 2 * M
    r_work = r_error + 1
    Z = np.empty((r_work + WORK_ROWS + 3 * M, LANES), dtype=target.dtype)
    # the network's scratch rows: inputs, neuron columns, state, a sum
    a_x, a_col = 0, n_in
    a_state = a_col + n_neurons
    a_acc = a_state + n_state
    A = np.empty((a_acc + 1, LANES), dtype=F.dtype)
    zero_n = F.dtype.type(0.0)
    base_looks = dof * (1 + steps)
    for start in range(0, s, LANES):
        n = min(LANES, s - start)
        for r in range(3 * M):
            for i in range(n):
                Z[r_rows + r, i] = rows[r, start + i]
        for r in range(2 * M):
            for i in range(n):
                Z[r_target + r, i] = target[r, start + i]
        for i in range(n):
            Z[r_focal, i] = focal[start + i]
        for r in range(columns.shape[0]):
            for i in range(n):
                Z[r_columns + r, i] = columns[r, start + i]
        for p in range(P):
            for r in range(3 * M):  # 6 DOF: the points at the start; 3 DOF: no offset yet
                for i in range(n):
                    Z[r_pose + r, i] = Z[r_rows + r, i] if dof == 6 else c[_C_ZERO]
            for r in range(n_in):
                for i in range(n):
                    A[a_x + r, i] = inputs[r, start + i]
            for k in range(steps):
                _network(F, p, A, n, a_x, a_col, a_state, a_acc, n_neurons, k > 0, groups, terms, levels, kinds,
                         state_columns, zero_n)
                for d in range(dof):  # the command, actuated: per-task gain, per-move noise
                    column, slot = outputs[d, 0], outputs[d, 1]
                    weight = F[p, slot]
                    for i in range(n):
                        Z[r_cmd + d, i] = (Z.dtype.type(A[a_col + column, i] * weight) * Z[r_columns + d, i]
                                           + Z[r_columns + dof * (1 + k) + d, i])
                _move(Z, n, M, dof, r_rows, r_target, r_focal, r_pose, r_cmd, r_seen, r_work, r_error, c)
                total = 0.0
                if floor < 0.0:
                    for i in range(n):
                        total += Z[r_error, i]
                else:
                    for i in range(n):
                        total += math.log(max(np.float64(Z[r_error, i]), floor))
                out[k, p] += total
                if k + 1 < steps:
                    _inputs(Z, A, n, M, dof, r_target, r_seen, r_sensed, r_columns + base_looks + 2 * M * (k + 1),
                            a_x, c)
    for k in range(steps):
        for p in range(P):
            out[k, p] = -math.sqrt(out[k, p] / s) if floor < 0.0 else -0.5 * out[k, p] / s


@_njit
def _network(F, p, A, n, a_x, a_col, a_state, a_acc, n_neurons, with_state, groups, terms, levels, kinds,  # noqa: ANN001, ANN202
             state_columns, zero):
    """Candidate ``p``'s network pass on lanes ``0 .. n-1``: ``CompiledNetwork.step``'s sums, each neuron's
    terms in gene order."""
    for r in range(n_neurons):
        for i in range(n):
            A[a_col + r, i] = zero
    _groups(F, p, A, n, a_x, a_col, a_acc, kinds[0, 0], kinds[0, 1], groups, terms)
    if with_state:  # the first step's state is zero: it adds nothing
        _groups(F, p, A, n, a_state, a_col, a_acc, kinds[1, 0], kinds[1, 1], groups, terms)
    for level in range(levels.shape[0]):
        _groups(F, p, A, n, a_col, a_col, a_acc, levels[level, 0], levels[level, 1], groups, terms)
        for r in range(levels[level, 2], levels[level, 2] + levels[level, 3]):  # inputs doubled: tanh(A / 2)
            for i in range(n):
                A[a_col + r, i] = _half_tanh_of(A[a_col + r, i])
        for r in range(levels[level, 4], levels[level, 4] + levels[level, 5]):
            for i in range(n):
                A[a_col + r, i] = _sigmoid_of(A[a_col + r, i])
    for j in range(state_columns.shape[0]):
        for i in range(n):
            A[a_state + j, i] = A[a_col + state_columns[j], i]


@_njit
def _groups(F, p, A, n, a_source, a_col, a_acc, first, end, groups, terms):  # noqa: ANN001, ANN202
    """Groups ``first .. end-1``: each column plus the sum of its terms over source rows ``a_source + source``."""
    for g in range(first, end):
        column, t0, t1 = groups[g, 0], groups[g, 1], groups[g, 2]
        weight, source = F[p, terms[t0, 0]], a_source + terms[t0, 1]
        for i in range(n):
            A[a_acc, i] = weight * A[source, i]
        for t in range(t0 + 1, t1):
            weight, source = F[p, terms[t, 0]], a_source + terms[t, 1]
            for i in range(n):
                A[a_acc, i] = A[a_acc, i] + weight * A[source, i]
        for i in range(n):
            A[a_col + column, i] = A[a_col + column, i] + A[a_acc, i]


@_njit
def _move(Z, n, M, dof, r_rows, r_target, r_focal, r_pose, r_cmd, r_seen, r_work, r_error, c):  # noqa: ANN001, ANN202, C901
    """``_errors`` with ``keep``: the commands in ``r_cmd`` moved, projected and scored, the pose and image kept.

    Each loop over the lanes is innermost, branch-free and touches a few rows only (LLVM gives up
    vectorising a loop whose rows it would have to check pairwise for overlap), so every one vectorises.
    Badness is scored exactly only in a block where a lane may have some: a command with a NaN, a
    marker off the sensor or behind the camera, or the camera near the safety distance. ``r_work``
    holds :data:`WORK_ROWS` + ``3M`` rows of partial results.
    """
    zero, one, limit = c[_C_ZERO], c[_C_ONE], c[_C_MAX_MOVE]
    invalid, squared, flag, nearest, trig, turn, moved = (r_work, r_work + 1, r_work + 2, r_work + 3, r_work + 4,
                                                          r_work + 10, r_work + 19)
    for i in range(n):
        Z[invalid, i] = zero
    for d in range(dof):  # scaled, clamped (NaN stays NaN, and marks the lane)
        scale = c[_C_SCALES + d]
        for i in range(n):
            part = min(max(Z[r_cmd + d, i] * scale, -limit), limit)
            Z[r_cmd + d, i] = part
            Z[invalid, i] = Z[invalid, i] + (part - part)
    any_invalid = _any_nan(Z, invalid, n)
    if any_invalid:  # rare: a command with a NaN component is not executed
        for i in range(n):
            Z[invalid, i] = one if Z[invalid, i] != Z[invalid, i] else zero
        for d in range(dof):
            for i in range(n):
                Z[r_cmd + d, i] = zero if Z[invalid, i] > zero else Z[r_cmd + d, i]
    points = r_pose
    if dof == 3:  # translations add up: the pose is the offset so far; the markers seen from it
        for d in range(3):
            for i in range(n):
                Z[r_pose + d, i] = Z[r_pose + d, i] + Z[r_cmd + d, i]
        points = moved
        for j in range(M):
            for k in range(3):
                for i in range(n):
                    Z[points + 3 * j + k, i] = Z[r_rows + 3 * j + k, i] - Z[r_pose + k, i]
    else:
        _turn(Z, n, M, r_pose, r_cmd, trig, turn, moved)
    min_depth, limit_x, limit_y = c[_C_MIN_DEPTH], c[_C_LIMIT_X], c[_C_LIMIT_Y]
    half_w, half_h = c[_C_HALF_W], c[_C_HALF_H]
    for i in range(n):  # a sum starts at 0 as _errors' does (0 + x is x); inf is above every distance
        Z[squared, i], Z[flag, i], Z[nearest, i] = zero, zero, np.inf
    for j in range(M):
        x, y, z, u, v, t = points + 3 * j, points + 3 * j + 1, points + 3 * j + 2, r_seen + 2 * j, r_seen + 2 * j + 1, r_target + 2 * j
        inverse = r_error  # a free row until the end
        for i in range(n):
            Z[inverse, i] = Z[r_focal, i] / max(Z[z, i], min_depth)
        for i in range(n):
            Z[u, i] = min(max(Z[x, i] * Z[inverse, i], -limit_x), limit_x)
        for i in range(n):
            Z[v, i] = min(max(Z[y, i] * Z[inverse, i], -limit_y), limit_y)
        for i in range(n):
            du, dv = Z[u, i] - Z[t, i], Z[v, i] - Z[t + 1, i]
            Z[squared, i] = Z[squared, i] + (du * du + dv * dv)
        for i in range(n):  # > 0: off the sensor or behind the camera
            excess_u = max(abs(Z[u, i]) - half_w, zero)
            excess_v = max(abs(Z[v, i]) - half_h, zero)
            Z[flag, i] = Z[flag, i] + (excess_u * excess_u + excess_v * excess_v) + (one if Z[z, i] < min_depth else zero)
        for i in range(n):
            Z[nearest, i] = min(Z[nearest, i], Z[x, i] * Z[x, i] + Z[y, i] * Z[y, i] + Z[z, i] * Z[z, i])
    per_marker = c[_C_PER_MARKER]
    for i in range(n):  # no badness: eq. (1)'s summand is the squared error (+ 0)
        Z[r_error, i] = Z[squared, i] * per_marker
    _badness(Z, n, M, points, r_seen, invalid, squared, flag, nearest, r_error, c)


@_njit
def _turn(Z, n, M, r_pose, r_cmd, trig, turn, moved):  # noqa: ANN001, ANN202
    """6 DOF: the points ``p' = R^T (p - t)``, ``R = R_y(yaw) R_x(pitch) R_z(roll)`` (row i of ``R^T`` is
    column i of ``R``), ``_errors``' products; ``moved``: 3 rows of ``p - t``."""
    sy, cy, sp, cp, sr, cr = trig, trig + 1, trig + 2, trig + 3, trig + 4, trig + 5
    for a in range(3):
        angle = r_cmd + 3 + a
        for i in range(n):
            sine, cosine = _sin_cos_of(Z[angle, i])
            Z[trig + 2 * a, i] = sine
            Z[trig + 2 * a + 1, i] = cosine
    for i in range(n):
        Z[turn, i] = Z[cy, i] * Z[cr, i] + (Z[sy, i] * Z[sp, i]) * Z[sr, i]
    for i in range(n):
        Z[turn + 1, i] = Z[cp, i] * Z[sr, i]
    for i in range(n):
        Z[turn + 2, i] = (Z[cy, i] * Z[sp, i]) * Z[sr, i] - Z[sy, i] * Z[cr, i]
    for i in range(n):
        Z[turn + 3, i] = (Z[sy, i] * Z[sp, i]) * Z[cr, i] - Z[cy, i] * Z[sr, i]
    for i in range(n):
        Z[turn + 4, i] = Z[cp, i] * Z[cr, i]
    for i in range(n):
        Z[turn + 5, i] = Z[sy, i] * Z[sr, i] + (Z[cy, i] * Z[sp, i]) * Z[cr, i]
    for i in range(n):
        Z[turn + 6, i] = Z[sy, i] * Z[cp, i]
    for i in range(n):
        Z[turn + 7, i] = -Z[sp, i]
    for i in range(n):
        Z[turn + 8, i] = Z[cy, i] * Z[cp, i]
    for j in range(M):
        r = r_pose + 3 * j
        for k in range(3):
            for i in range(n):
                Z[moved + k, i] = Z[r + k, i] - Z[r_cmd + k, i]
        for k in range(3):
            a, b, cc = turn + 3 * k, turn + 3 * k + 1, turn + 3 * k + 2
            for i in range(n):
                Z[r + k, i] = Z[a, i] * Z[moved, i] + Z[b, i] * Z[moved + 1, i] + Z[cc, i] * Z[moved + 2, i]


@_njit
def _badness(Z, n, M, points, r_seen, invalid, squared, flag, nearest, r_error, c):  # noqa: ANN001, ANN202
    """Eq. (1)'s summand with ``_errors``' badness, exactly, in the lanes that may have some: a marker off
    the sensor or behind the camera (``flag`` above 0), the camera near the safety distance, a command
    not executed."""
    zero = c[_C_ZERO]
    min_depth, half_w, half_h = c[_C_MIN_DEPTH], c[_C_HALF_W], c[_C_HALF_H]
    off, behind_penalty, depth_unit = c[_C_OFF], c[_C_BEHIND], c[_C_DEPTH_UNIT]
    close_penalty, safety, per_marker, invalid_penalty = c[_C_CLOSE], c[_C_SAFETY], c[_C_PER_MARKER], c[_C_INVALID]
    safe_squared = c[_C_SAFE_SQUARED]
    for i in range(n):
        if Z[flag, i] <= zero and Z[nearest, i] >= safe_squared and Z[invalid, i] == zero:
            continue
        badness = zero
        for j in range(M):
            u, v, z = Z[r_seen + 2 * j, i], Z[r_seen + 2 * j + 1, i], Z[points + 3 * j + 2, i]
            excess_u = max(abs(u) - half_w, zero)
            excess_v = max(abs(v) - half_h, zero)
            outside = math.sqrt(excess_u * excess_u + excess_v * excess_v)
            marker = off + outside if outside > zero else zero
            behind = behind_penalty + (min_depth - z) * depth_unit
            badness = badness + (marker if z >= min_depth else behind)
        closest = math.sqrt(Z[nearest, i])
        close = close_penalty + (safety - closest) * depth_unit
        badness = badness + (close if closest < safety else zero) + Z[invalid, i] * invalid_penalty
        Z[r_error, i] = Z[squared, i] * per_marker + badness


@_njit
def _any_nan(Z, row, n):  # noqa: ANN001, ANN202
    """Whether a lane of ``Z[row]`` is NaN."""
    for i in range(n):
        if Z[row, i] != Z[row, i]:
            return True
    return False


@_njit
def _inputs(Z, A, n, M, dof, r_target, r_seen, r_sensed, r_noise, a_x, c):  # noqa: ANN001, ANN202
    """The next look's network inputs from the kept image plus that look's noise (``_step_inputs``' planes)."""
    scale = c[_C_INPUT_SCALE]
    for r in range(2 * M):
        for i in range(n):
            Z[r_sensed + r, i] = Z[r_seen + r, i] + Z[r_noise + r, i]
            A[a_x + r, i] = A.dtype.type((Z[r_target + r, i] - Z[r_sensed + r, i]) * scale)
    if dof == 3:  # the two diagonals' lengths in the sensed image
        for d in range(2):
            a, b = 2 * d, 2 * d + 4
            for i in range(n):
                du = Z[r_sensed + a, i] - Z[r_sensed + b, i]
                dv = Z[r_sensed + a + 1, i] - Z[r_sensed + b + 1, i]
                A[a_x + 2 * M + d, i] = A.dtype.type(math.sqrt(du * du + dv * dv) * scale)
    else:
        for r in range(2 * M):
            for i in range(n):
                A[a_x + 2 * M + r, i] = A.dtype.type(Z[r_sensed + r, i] * scale)
