"""Cart-pole physics: Wieland's equations, 4th-order Runge-Kutta, batched over episodes.

The benchmark formulation used by Gruau et al. (1996), ESP, NEAT, the
CMA-ES studies of Igel (2003) and EANT: a cart on a 4.8 m track with one or
two hinged poles, pushed by a horizontal force. State rows are
``(x, x_dot, theta1, theta1_dot, theta2, theta2_dot)`` in metres, m/s,
radians and rad/s; angles are measured from the vertical, positive
clockwise (a positive force accelerates the cart towards +x and tips the
poles towards -theta), the same convention as Gymnasium's ``CartPole``. A
single-pole system uses the same 6-column state and leaves columns 4-5
untouched.

Equations of motion (Wieland 1991, as coded by Gomez for ESP and NEAT; with
``g = 9.8`` and ``q_i = mu_p * theta_i_dot / (m_i l_i)``)::

    F_i  = m_i l_i theta_i_dot^2 sin(theta_i) + 3/4 m_i cos(theta_i) (q_i - g sin(theta_i))
    m~_i = m_i (1 - 3/4 cos^2(theta_i))
    x_acc       = (F - mu_c sgn(x_dot) + sum_i F_i) / (M + sum_i m~_i)
    theta_i_acc = -3 / (4 l_i) (x_acc cos(theta_i) - g sin(theta_i) + q_i)

``l_i`` is the half-length. :func:`simulate` applies one network action:
``substeps`` (2) Runge-Kutta steps of ``tau`` (0.01 s) each with the force
held fixed. The equations are written once (:func:`_derivs`) over the state's
columns; a handful of rows runs them on Python floats (the long single-episode
checks, where numpy's per-call overhead would dominate), wider batches on
numpy rows: the same floating-point operations in the same order, so the two
give the same numbers. Sine and cosine are :func:`sin_cos`, arithmetic that
gives the same bits on floats, numpy rows and in the compiled episode loop.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np

try:
    import numba
except ImportError:  # sin_cos runs as plain Python
    numba = None

from eant_torch.checks import check_finite, check_int, check_positive

#: At most this many rows are simulated with Python floats, more with numpy rows
#: (the break-even of numpy's per-call overhead; docs/measurements.md).
SCALAR_ROWS = 16


@dataclass(frozen=True)
class CartPoleParams:
    """Physical constants (SI units); the defaults are the standard double-pole system."""

    cart_mass: float = 1.0
    pole_masses: tuple[float, ...] = (0.1, 0.01)
    half_lengths: tuple[float, ...] = (0.5, 0.05)
    gravity: float = 9.8
    cart_friction: float = 5e-4
    pole_friction: float = 2e-6
    tau: float = 0.01
    substeps: int = 2

    def __post_init__(self) -> None:
        if len(self.pole_masses) not in (1, 2):
            raise ValueError(f"pole_masses must name 1 or 2 poles, got {len(self.pole_masses)}")
        if len(self.half_lengths) != len(self.pole_masses):
            raise ValueError(
                f"half_lengths has {len(self.half_lengths)} entries for {len(self.pole_masses)} poles"
            )
        for name in ("cart_mass", "tau"):
            check_positive(name, getattr(self, name))
        check_finite("gravity", self.gravity)
        for name in ("pole_masses", "half_lengths"):
            for value in getattr(self, name):
                check_positive(name, value)
        for name in ("cart_friction", "pole_friction"):
            check_positive(name, getattr(self, name), allow_zero=True)
        check_int("substeps", self.substeps, 1)

    @property
    def n_poles(self) -> int:
        return len(self.pole_masses)

    @cached_property
    def _constants(self) -> _Constants:
        """The constants combined once per parameter set (cached on the frozen instance)."""
        ml = tuple(m * l for m, l in zip(self.pole_masses, self.half_lengths))
        return _Constants(g=self.gravity, M=self.cart_mass, muc=self.cart_friction, h=self.tau,
                          m=self.pole_masses, l=self.half_lengths, ml=ml,
                          q=tuple(self.pole_friction / v for v in ml))


DOUBLE_POLE = CartPoleParams()
SINGLE_POLE = CartPoleParams(pole_masses=(0.1,), half_lengths=(0.5,))


def derivatives(state: np.ndarray, force: np.ndarray, params: CartPoleParams = DOUBLE_POLE) -> np.ndarray:
    """Time derivative of ``state [N, 6]`` under ``force [N]`` (newtons); columns of absent poles are 0."""
    state, force = _check(state, force)
    width = 2 + 2 * params.n_poles
    out = np.zeros_like(state)
    out[:, :width] = np.stack(_derivs(list(state[:, :width].T), force, params._constants, _NUMPY)).T
    return out


def simulate(state: np.ndarray, force: np.ndarray, params: CartPoleParams = DOUBLE_POLE) -> np.ndarray:
    """The state after one action: ``params.substeps`` RK4 steps of ``params.tau`` with fixed force.

    ``state [N, 6]``, ``force [N]`` in newtons; returns a new float64 ``[N, 6]``
    array (the input is not modified).
    """
    state, force = _check(state, force)
    k = params._constants
    out = state.copy()
    width = 2 + 2 * params.n_poles
    if len(state) <= SCALAR_ROWS:
        rows = []
        for s, f in zip(state[:, :width].tolist(), force.tolist()):
            for _ in range(params.substeps):
                s = _rk4(s, f, k, _SCALAR)
            rows.append(s)
        out[:, :width] = rows
        return out
    s = list(np.ascontiguousarray(state[:, :width].T))
    for _ in range(params.substeps):
        s = _rk4(s, force, k, _NUMPY)
    out[:, :width] = np.stack(s).T
    return out


def failed(state: np.ndarray, *, n_poles: int, angle_limit: float, track_limit: float = 2.4) -> np.ndarray:
    """Rows with the cart off the track or a pole past ``angle_limit`` radians; NaN counts as failed."""
    state = np.asarray(state)
    inside = np.abs(state[:, 0]) <= track_limit
    for i in range(n_poles):
        inside &= np.abs(state[:, 2 + 2 * i]) <= angle_limit
    return ~inside


# ------------------------------------------------------------------ internals
@dataclass(frozen=True)
class _Constants:
    """Pre-combined constants: ``ml = m * l`` and ``q = mu_p / (m * l)`` per pole."""

    g: float
    M: float
    muc: float
    h: float
    m: tuple[float, ...]  # pole masses
    l: tuple[float, ...]  # half lengths
    ml: tuple[float, ...]
    q: tuple[float, ...]


def _sign(v: float) -> float:
    return 1.0 if v > 0 else (-1.0 if v < 0 else 0.0)


# sin_cos: pi/2 in three parts (33, 33 and 53 bits: k * part is exact for |k| < 2**20), the Taylor
# coefficients of sin (x^3 .. x^17) and cos (x^2 .. x^18), and 1.5 * 2**52 (adding and subtracting
# it rounds to the nearest integer).
_TWO_OVER_PI = 0.6366197723675814
_PIO2_1, _PIO2_2, _PIO2_3 = 1.5707963267341256, 6.077100506303966e-11, 2.0222662487959506e-21
_S3, _S5, _S7, _S9 = -0.16666666666666666, 0.008333333333333333, -0.0001984126984126984, 2.7557319223985893e-06
_S11, _S13, _S15, _S17 = -2.505210838544172e-08, 1.6059043836821613e-10, -7.647163731819816e-13, 2.8114572543455206e-15
_C2, _C4, _C6, _C8 = -0.5, 0.041666666666666664, -0.001388888888888889, 2.48015873015873e-05
_C10, _C12, _C14, _C16 = -2.755731922398589e-07, 2.08767569878681e-09, -1.1470745597729725e-11, 4.779477332387385e-14
_C18 = -1.5619206968586225e-16
_ROUND = 6755399441055744.0


def sin_cos(x: Any) -> tuple[Any, Any]:
    """``(sin x, cos x)`` within 1.3 ulp, in the same bits on Python floats, numpy arrays and in numba.

    Only ``+ - *``, no library call and no branch: the angle is reduced by
    the nearest multiple ``k`` of pi/2 (Cody-Waite, accurate for
    ``|x| < 2**20``), the two Taylor polynomials are evaluated on the
    remainder (``|r| <= pi/4``), and the quadrant ``k mod 4`` picks and signs
    them by multiplying with 0 or 1. The same operations in the same order
    give the same numbers on every kind of operand, so the compiled episode
    loop (``pole_kernel``) can vectorise over episodes and still equal the
    Python loop bit for bit. Library sines cannot promise that: libm's,
    numpy's and a vectorised one differ in the last bit for some inputs.
    """
    k = (x * _TWO_OVER_PI + _ROUND) - _ROUND
    r = ((x - k * _PIO2_1) - k * _PIO2_2) - k * _PIO2_3
    z = r * r
    z2 = z * z
    z4 = z2 * z2  # Estrin's scheme: short dependency chains, so that lanes overlap
    s = r + (r * z) * (((_S3 + z * _S5) + z2 * (_S7 + z * _S9))
                       + z4 * ((_S11 + z * _S13) + z2 * (_S15 + z * _S17)))
    c = 1.0 + z * (((_C2 + z * _C4) + z2 * (_C6 + z * _C8))
                   + z4 * (((_C10 + z * _C12) + z2 * (_C14 + z * _C16)) + z4 * _C18))
    quarter = (((k - 1.5) * 0.25 + _ROUND) - _ROUND)  # floor(k / 4)
    q = k - 4.0 * quarter  # the quadrant, 0 .. 3
    half = (((q - 0.5) * 0.5 + _ROUND) - _ROUND)  # 0, 0, 1, 1
    odd = q - 2.0 * half  # 0, 1, 0, 1
    even = 1.0 - odd
    sine = (1.0 - 2.0 * half) * (even * s + odd * c)
    cosine = (1.0 - 2.0 * (half + odd - 2.0 * half * odd)) * (even * c + odd * s)
    return sine, cosine


if numba is None:
    _sin_cos_float = _sin_cos_rows = sin_cos  # plain Python; on numpy rows, numpy's elementwise operations
    sin_cos_inline = sin_cos
else:  # the same operations compiled: the same bits, without Python's cost per operation
    _sin_cos_float = numba.njit(cache=True, error_model="numpy")(sin_cos)
    #: :func:`sin_cos` for the compiled loops (pole_kernel, servo_loop): inlined where it is called, so that a
    #: loop of it vectorises.
    sin_cos_inline = numba.njit(inline="always", error_model="numpy")(sin_cos)

    @numba.njit(cache=True, error_model="numpy")
    def _sin_cos_rows(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:func:`sin_cos` of a numpy row, element by element."""
        sine, cosine = np.empty_like(x), np.empty_like(x)
        for i in range(x.shape[0]):
            sine[i], cosine[i] = _sin_cos_float(x[i])
        return sine, cosine

#: (sin_cos, sign) for the two kinds of column: Python floats and numpy rows.
_Ops = tuple[Callable[[Any], tuple[Any, Any]], Callable[[Any], Any]]
_SCALAR: _Ops = (_sin_cos_float, _sign)
_NUMPY: _Ops = (_sin_cos_rows, np.sign)


def _derivs(s: Sequence[Any], f: Any, k: _Constants, ops: _Ops) -> list[Any]:
    """Derivative of the columns ``s = [x, x_dot, theta_i, theta_i_dot per pole]`` (floats or numpy rows)."""
    sin_cos_, sign = ops
    fsum = msum = 0.0
    terms = []
    for i in range(len(k.m)):
        th, w = s[2 + 2 * i], s[3 + 2 * i]
        sn, c = sin_cos_(th)
        gs, q = k.g * sn, k.q[i] * w
        fsum = fsum + (k.ml[i] * w * w * sn + 0.75 * k.m[i] * c * (q - gs))
        msum = msum + k.m[i] * (1.0 - 0.75 * c * c)
        terms.append((w, c, gs, q, k.l[i]))
    xacc = (f - k.muc * sign(s[1]) + fsum) / (k.M + msum)
    d = [s[1], xacc]
    for w, c, gs, q, l in terms:
        d += (w, -0.75 * (xacc * c - gs + q) / l)
    return d


def _rk4(s: Sequence[Any], f: Any, k: _Constants, ops: _Ops) -> list[Any]:
    """One Runge-Kutta step of ``k.h`` seconds."""
    h, hh, h6 = k.h, 0.5 * k.h, k.h / 6.0
    a = _derivs(s, f, k, ops)
    b = _derivs([x + hh * y for x, y in zip(s, a)], f, k, ops)
    c = _derivs([x + hh * y for x, y in zip(s, b)], f, k, ops)
    d = _derivs([x + h * y for x, y in zip(s, c)], f, k, ops)
    return [x + h6 * (p + 2.0 * q + 2.0 * r + t) for x, p, q, r, t in zip(s, a, b, c, d)]


def _check(state: np.ndarray, force: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    state = np.asarray(state, dtype=np.float64)
    force = np.asarray(force, dtype=np.float64)
    if state.ndim != 2 or state.shape[1] != 6:
        raise ValueError(f"state must have shape [N, 6], got {list(state.shape)}")
    if force.shape != (state.shape[0],):
        raise ValueError(f"force must have shape [{state.shape[0]}], got {list(force.shape)}")
    return state, force
