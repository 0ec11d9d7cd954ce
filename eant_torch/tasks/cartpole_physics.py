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
give the same numbers.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np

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


#: (cos, sin, sign) for the two kinds of column: Python floats and numpy rows.
_Ops = tuple[Callable[[Any], Any], Callable[[Any], Any], Callable[[Any], Any]]
_SCALAR: _Ops = (math.cos, math.sin, _sign)
_NUMPY: _Ops = (np.cos, np.sin, np.sign)


def _derivs(s: Sequence[Any], f: Any, k: _Constants, ops: _Ops) -> list[Any]:
    """Derivative of the columns ``s = [x, x_dot, theta_i, theta_i_dot per pole]`` (floats or numpy rows)."""
    cos, sin, sign = ops
    fsum = msum = 0.0
    terms = []
    for i in range(len(k.m)):
        th, w = s[2 + 2 * i], s[3 + 2 * i]
        c, sn = cos(th), sin(th)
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
