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
held fixed. Two code paths give the same numbers (the same floating-point
operations in the same order): plain Python floats for a handful of rows
(the long single-episode checks, where numpy's per-call overhead would
dominate) and numpy arrays for wider batches.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

#: At most this many rows are simulated with Python floats, more with numpy (the measured
#: break-even: ~12 us per row in Python against ~180 us + 1 us per row in numpy).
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
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if any(not m > 0 for m in self.pole_masses) or any(not l > 0 for l in self.half_lengths):
            raise ValueError("pole_masses and half_lengths must be > 0")
        if self.cart_friction < 0 or self.pole_friction < 0:
            raise ValueError("cart_friction and pole_friction must be >= 0")
        if self.substeps < 1:
            raise ValueError(f"substeps must be >= 1, got {self.substeps}")

    @property
    def n_poles(self) -> int:
        return len(self.pole_masses)


DOUBLE_POLE = CartPoleParams()
SINGLE_POLE = CartPoleParams(pole_masses=(0.1,), half_lengths=(0.5,))


def derivatives(state: np.ndarray, force: np.ndarray, params: CartPoleParams = DOUBLE_POLE) -> np.ndarray:
    """Time derivative of ``state [N, 6]`` under ``force [N]`` (newtons); columns of absent poles are 0."""
    state, force = _check(state, force)
    width = 2 + 2 * params.n_poles
    out = np.zeros_like(state)
    out[:, :width] = _derivs_array(np.ascontiguousarray(state[:, :width].T), force, _Constants.of(params)).T
    return out


def simulate(state: np.ndarray, force: np.ndarray, params: CartPoleParams = DOUBLE_POLE) -> np.ndarray:
    """The state after one action: ``params.substeps`` RK4 steps of ``params.tau`` with fixed force.

    ``state [N, 6]``, ``force [N]`` in newtons; returns a new float64 ``[N, 6]``
    array (the input is not modified).
    """
    state, force = _check(state, force)
    k = _Constants.of(params)
    out = state.copy()
    width = 2 + 2 * params.n_poles
    if len(state) <= SCALAR_ROWS:
        action = k.scalar
        out[:, :width] = [action(s, f) for s, f in zip(state[:, :width].tolist(), force.tolist())]
        return out
    s = np.ascontiguousarray(state[:, :width].T)
    for _ in range(params.substeps):
        s = _rk4_array(s, force, k)
    out[:, :width] = s.T
    return out


def failed(state: np.ndarray, *, n_poles: int, angle_limit: float, track_limit: float = 2.4) -> np.ndarray:
    """Rows with the cart off the track or a pole past ``angle_limit`` radians; NaN counts as failed."""
    state = np.asarray(state)
    inside = np.abs(state[:, 0]) <= track_limit
    for i in range(n_poles):
        inside &= np.abs(state[:, 2 + 2 * i]) <= angle_limit
    return ~inside


# ------------------------------------------------------------------ internals
@dataclass
class _Constants:
    """Pre-combined constants, so both code paths do the same arithmetic."""

    g: float
    M: float
    muc: float
    m: tuple[float, ...]  # pole masses
    l: tuple[float, ...]  # half lengths
    ml: tuple[float, ...]  # m * l
    q: tuple[float, ...]  # mu_p / (m * l)
    h: float
    m_col: np.ndarray  # [n_poles, 1] numpy copies for broadcasting
    l_col: np.ndarray
    ml_col: np.ndarray
    q_col: np.ndarray
    scalar: Callable[[list[float], float], list[float]] | None = None  # see _scalar_action

    @staticmethod
    def of(p: CartPoleParams) -> _Constants:
        entry = _CACHE.get(id(p))  # keyed by identity: hashing the dataclass costs more than a step
        if entry is not None and entry[0] is p:
            return entry[1]
        cached = _CACHE_BY_VALUE.get(p)
        if cached is None:
            ml = tuple(m * l for m, l in zip(p.pole_masses, p.half_lengths))
            q = tuple(p.pole_friction / v for v in ml)
            col = lambda v: np.array(v, dtype=np.float64)[:, None]  # noqa: E731
            cached = _Constants(
                g=p.gravity, M=p.cart_mass, muc=p.cart_friction, m=p.pole_masses, l=p.half_lengths,
                ml=ml, q=q, h=p.tau, m_col=col(p.pole_masses), l_col=col(p.half_lengths),
                ml_col=col(ml), q_col=col(q),
            )
            cached.scalar = _scalar_action(cached, p.n_poles, p.substeps)
            _CACHE_BY_VALUE[p] = cached
        if len(_CACHE) >= 64:
            _CACHE.clear()
        _CACHE[id(p)] = (p, cached)  # holds p, so its id is not reused while cached
        return cached


_CACHE: dict[int, tuple[CartPoleParams, _Constants]] = {}
_CACHE_BY_VALUE: dict[CartPoleParams, _Constants] = {}


def _check(state: np.ndarray, force: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    state = np.asarray(state, dtype=np.float64)
    force = np.asarray(force, dtype=np.float64)
    if state.ndim != 2 or state.shape[1] != 6:
        raise ValueError(f"state must have shape [N, 6], got {list(state.shape)}")
    if force.shape != (state.shape[0],):
        raise ValueError(f"force must have shape [{state.shape[0]}], got {list(force.shape)}")
    return state, force


def _derivs_array(s: np.ndarray, f: np.ndarray, k: _Constants) -> np.ndarray:
    """Derivative of ``s [2 + 2n, N]`` (rows: x, x_dot, then theta_i, theta_i_dot per pole)."""
    th, w = s[2::2], s[3::2]
    c, sn = np.cos(th), np.sin(th)
    gs = k.g * sn
    q = k.q_col * w
    fi = k.ml_col * w * w * sn + 0.75 * k.m_col * c * (q - gs)
    mi = k.m_col * (1.0 - 0.75 * c * c)
    fsum, msum = (fi[0], mi[0]) if len(fi) == 1 else (fi[0] + fi[1], mi[0] + mi[1])
    xacc = (f - k.muc * np.sign(s[1]) + fsum) / (k.M + msum)
    d = np.empty_like(s)
    d[0::2] = s[1::2]
    d[1] = xacc
    d[3::2] = -0.75 * (xacc * c - gs + q) / k.l_col
    return d


def _rk4_array(s: np.ndarray, f: np.ndarray, k: _Constants) -> np.ndarray:
    h = k.h
    k1 = _derivs_array(s, f, k)
    k2 = _derivs_array(s + 0.5 * h * k1, f, k)
    k3 = _derivs_array(s + 0.5 * h * k2, f, k)
    k4 = _derivs_array(s + h * k3, f, k)
    return s + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def _scalar_action(k: _Constants, n_poles: int, substeps: int) -> Callable[[list[float], float], list[float]]:
    """A function ``(s: list, f: float) -> list`` doing one action on one row with Python floats.

    The constants are bound as closure variables (this path exists for speed);
    the operations mirror :func:`_derivs_array` one for one.
    """
    g, M, muc, h = k.g, k.M, k.muc, k.h
    hh, h6 = 0.5 * h, h / 6.0
    cos, sin = math.cos, math.sin
    m1, l1, ml1, q1c = k.m[0], k.l[0], k.ml[0], k.q[0]
    if n_poles == 2:
        m2, l2, ml2, q2c = k.m[1], k.l[1], k.ml[1], k.q[1]

        def derivs(x, v, t1, w1, t2, w2, f):
            c1, s1, c2, s2 = cos(t1), sin(t1), cos(t2), sin(t2)
            g1, g2 = g * s1, g * s2
            q1, q2 = q1c * w1, q2c * w2
            fi1 = ml1 * w1 * w1 * s1 + 0.75 * m1 * c1 * (q1 - g1)
            fi2 = ml2 * w2 * w2 * s2 + 0.75 * m2 * c2 * (q2 - g2)
            mi1 = m1 * (1.0 - 0.75 * c1 * c1)
            mi2 = m2 * (1.0 - 0.75 * c2 * c2)
            sg = 1.0 if v > 0 else (-1.0 if v < 0 else 0.0)
            xacc = (f - muc * sg + (fi1 + fi2)) / (M + (mi1 + mi2))
            return v, xacc, w1, -0.75 * (xacc * c1 - g1 + q1) / l1, w2, -0.75 * (xacc * c2 - g2 + q2) / l2

    else:

        def derivs(x, v, t1, w1, f):
            c1, s1 = cos(t1), sin(t1)
            g1 = g * s1
            q1 = q1c * w1
            fi1 = ml1 * w1 * w1 * s1 + 0.75 * m1 * c1 * (q1 - g1)
            mi1 = m1 * (1.0 - 0.75 * c1 * c1)
            sg = 1.0 if v > 0 else (-1.0 if v < 0 else 0.0)
            xacc = (f - muc * sg + fi1) / (M + mi1)
            return v, xacc, w1, -0.75 * (xacc * c1 - g1 + q1) / l1

    if n_poles == 2:

        def action(s: list[float], f: float) -> list[float]:
            x, v, t1, w1, t2, w2 = s
            for _ in range(substeps):
                a = derivs(x, v, t1, w1, t2, w2, f)
                b = derivs(x + hh * a[0], v + hh * a[1], t1 + hh * a[2], w1 + hh * a[3], t2 + hh * a[4], w2 + hh * a[5], f)
                c = derivs(x + hh * b[0], v + hh * b[1], t1 + hh * b[2], w1 + hh * b[3], t2 + hh * b[4], w2 + hh * b[5], f)
                d = derivs(x + h * c[0], v + h * c[1], t1 + h * c[2], w1 + h * c[3], t2 + h * c[4], w2 + h * c[5], f)
                x = x + h6 * (a[0] + 2.0 * b[0] + 2.0 * c[0] + d[0])
                v = v + h6 * (a[1] + 2.0 * b[1] + 2.0 * c[1] + d[1])
                t1 = t1 + h6 * (a[2] + 2.0 * b[2] + 2.0 * c[2] + d[2])
                w1 = w1 + h6 * (a[3] + 2.0 * b[3] + 2.0 * c[3] + d[3])
                t2 = t2 + h6 * (a[4] + 2.0 * b[4] + 2.0 * c[4] + d[4])
                w2 = w2 + h6 * (a[5] + 2.0 * b[5] + 2.0 * c[5] + d[5])
            return [x, v, t1, w1, t2, w2]

    else:

        def action(s: list[float], f: float) -> list[float]:
            x, v, t1, w1 = s
            for _ in range(substeps):
                a = derivs(x, v, t1, w1, f)
                b = derivs(x + hh * a[0], v + hh * a[1], t1 + hh * a[2], w1 + hh * a[3], f)
                c = derivs(x + hh * b[0], v + hh * b[1], t1 + hh * b[2], w1 + hh * b[3], f)
                d = derivs(x + h * c[0], v + h * c[1], t1 + h * c[2], w1 + h * c[3], f)
                x = x + h6 * (a[0] + 2.0 * b[0] + 2.0 * c[0] + d[0])
                v = v + h6 * (a[1] + 2.0 * b[1] + 2.0 * c[1] + d[1])
                t1 = t1 + h6 * (a[2] + 2.0 * b[2] + 2.0 * c[2] + d[2])
                w1 = w1 + h6 * (a[3] + 2.0 * b[3] + 2.0 * c[3] + d[3])
            return [x, v, t1, w1]

    return action
