"""The mean-matrix IBVS command of many images at once, compiled (numba).

``u = L^+ (y* - y)`` with Malis' mean matrix ``L = (L(y, Z*) + L*) / 2``
(:meth:`ServoTask.mean_matrix`) needs a least-squares solve per image. In
torch, batches of many 8 x 6 systems go through tiny matmuls and LAPACK
calls (``torch.linalg.lstsq``: 4.1 us per 6 DOF image); :func:`mean_matrix_commands`
builds each image's normal equations and solves them by Cholesky in one
compiled loop, 0.4 us (``python -m bench ibvs``). An image whose normal matrix is (nearly) singular, a pivot
below :data:`PIVOT`, is flagged: the caller solves it otherwise. Float64
throughout.
"""

from __future__ import annotations

import numba
import numpy as np
import torch
from torch import Tensor

from eant_torch.tasks.camera import MIN_DEPTH

# A Cholesky pivot below this share of its diagonal entry flags the image as singular: the normal
# matrices of the servo scenes have condition numbers below 1e7, so their pivots stay far above it.
PIVOT = 1e-10


@numba.njit(cache=True)
def _solve(seen, desired, depth, focal, scale, out, singular):  # noqa: ANN001, ANN202 - numba arrays
    """``out[i] = L_i^+ (desired[t] - seen[i])`` for every image ``i`` of task ``t = i % s``; ``singular[i]``
    where Cholesky fails."""
    n, n_tasks, dof = seen.shape[0], desired.shape[0], out.shape[1]
    rows = np.empty((2, 6))
    normal = np.empty((6, 6))
    rhs = np.empty(6)
    for i in range(n):
        t = i % n_tasks
        normal[:] = 0.0
        rhs[:] = 0.0
        for m in range(seen.shape[1] // 2):
            inv = 1.0 / max(depth[t, m], MIN_DEPTH)
            u, v = seen[i, 2 * m] / focal, seen[i, 2 * m + 1] / focal
            us, vs = desired[t, 2 * m] / focal, desired[t, 2 * m + 1] / focal
            # the rows of camera._jacobian at (u, v) and (u*, v*), averaged, per unit of u
            rows[0, 0], rows[0, 1], rows[0, 2] = -inv, 0.0, 0.5 * (u + us) * inv
            rows[1, 0], rows[1, 1], rows[1, 2] = 0.0, -inv, 0.5 * (v + vs) * inv
            if dof == 6:
                rows[0, 3] = -(1.0 + 0.5 * (u * u + us * us))
                rows[0, 4] = 0.5 * (u * v + us * vs)
                rows[0, 5] = 0.5 * (v + vs)
                rows[1, 3] = -0.5 * (u * v + us * vs)
                rows[1, 4] = 1.0 + 0.5 * (v * v + vs * vs)
                rows[1, 5] = -0.5 * (u + us)
            for r in range(2):
                error = desired[t, 2 * m + r] - seen[i, 2 * m + r]
                for j in range(dof):
                    rows[r, j] *= focal * scale[j]  # per unit of the command
                for j in range(dof):
                    rhs[j] += rows[r, j] * error
                    for k in range(j + 1):
                        normal[j, k] += rows[r, j] * rows[r, k]
        ok = True
        for j in range(dof):  # Cholesky, lower triangle in place
            total = normal[j, j]
            for k in range(j):
                total -= normal[j, k] * normal[j, k]
            if not total > PIVOT * normal[j, j]:  # (near) rank-deficient, or NaN
                ok = False
                break
            diagonal = np.sqrt(total)
            normal[j, j] = diagonal
            for r in range(j + 1, dof):
                total = normal[r, j]
                for k in range(j):
                    total -= normal[r, k] * normal[j, k]
                normal[r, j] = total / diagonal
        singular[i] = not ok
        if not ok:
            continue
        for j in range(dof):  # forward, then back substitution
            total = rhs[j]
            for k in range(j):
                total -= normal[j, k] * rhs[k]
            rhs[j] = total / normal[j, j]
        for j in range(dof - 1, -1, -1):
            total = rhs[j]
            for k in range(j + 1, dof):
                total -= normal[k, j] * rhs[k]
            rhs[j] = total / normal[j, j]
        for j in range(dof):
            out[i, j] = rhs[j]


def mean_matrix_commands(seen: Tensor, desired: Tensor, depth: Tensor, *, focal: float, scale: Tensor
                         ) -> tuple[Tensor, Tensor]:
    """The IBVS commands ``[..., dof]`` (float64) of seen features ``seen [..., 8]``, and which are singular.

    ``seen [..., s, 8]``; ``desired [s, 8]`` the taught features and ``depth
    [s, 4]`` the taught depths of the ``s`` tasks, read in place for every
    leading index; ``focal`` the nominal focal length, ``scale [dof]`` physical units per unit of ``u``. The mask
    ``[...]`` flags the images whose normal matrix is not positive definite
    (their commands are 0).
    """
    shape = seen.shape[:-1]
    if desired.shape[0] != shape[-1] or depth.shape[0] != shape[-1]:
        raise ValueError(f"desired and depth must have one row per task ({shape[-1]}), "
                         f"got {tuple(desired.shape)} and {tuple(depth.shape)}")
    images = seen.to(torch.float64).reshape(-1, seen.shape[-1]).contiguous()
    out = np.zeros((images.shape[0], scale.shape[0]))
    singular = np.zeros(images.shape[0], dtype=np.bool_)
    _solve(images.numpy(), desired.to(torch.float64).contiguous().numpy(), depth.to(torch.float64).contiguous().numpy(),
           float(focal), scale.to(torch.float64).numpy(), out, singular)
    return torch.from_numpy(out).reshape(*shape, -1), torch.from_numpy(singular).reshape(shape)
