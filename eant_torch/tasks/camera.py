"""Eye-in-hand pinhole camera geometry: rigid moves, projection, badness, Image Jacobian.

Frames and units (``docs/servo.md``): the camera frame has x right, y down and
z along the optical axis; lengths are mm, angles rad. The sensor is
``8/3 mm x 2 mm`` with its origin at the centre. A pose change of the camera
is ``(t, R)``: the new camera origin is ``t`` and its axes are the columns of
``R``, both expressed in the old camera frame, so a point ``P`` seen by the
old camera is ``R^T (P - t)`` for the new one. ``R = R_y(yaw) R_x(pitch)
R_z(roll)`` (yaw about the camera's y axis, then pitch about the new x axis,
then roll about the new z axis).

Every function here is batched over leading dimensions and stays finite for
finite input: depths are clamped before dividing and image coordinates are
clamped to a box twice the sensor's size.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

SENSOR_WIDTH = 8.0 / 3.0  # mm
SENSOR_HEIGHT = 2.0  # mm
HALF_WIDTH = SENSOR_WIDTH / 2.0
HALF_HEIGHT = SENSOR_HEIGHT / 2.0
FOCAL_LENGTH = 4.0  # mm: horizontal field of view 2 atan(4/3 / 4) = 36.9 deg

MIN_DEPTH = 1.0  # mm: a marker with z below this is behind the camera
FEATURE_LIMIT_X = 2.0 * HALF_WIDTH  # reported image coordinates are clamped to +-this
FEATURE_LIMIT_Y = 2.0 * HALF_HEIGHT
SAFETY_DISTANCE = 50.0  # mm: the camera must stay this far from every marker

# Badness (mm^2, added to the mean squared marker error of a task; docs/servo.md).
OFF_SENSOR_PENALTY = 0.25  # per marker outside the sensor, plus its distance outside (mm)
BEHIND_PENALTY = 1.0  # per marker behind the camera, plus depth behind / BADNESS_DEPTH_UNIT
CLOSE_PENALTY = 1.0  # camera too close, plus (SAFETY_DISTANCE - distance) / BADNESS_DEPTH_UNIT
BADNESS_DEPTH_UNIT = 25.0  # mm per mm^2 of graded badness

_HALF_SENSOR = torch.tensor([HALF_WIDTH, HALF_HEIGHT], dtype=torch.float64)
_FEATURE_LIMIT = torch.tensor([FEATURE_LIMIT_X, FEATURE_LIMIT_Y], dtype=torch.float64)


def rotation_matrix(yaw: Tensor, pitch: Tensor, roll: Tensor) -> Tensor:
    """``R_y(yaw) @ R_x(pitch) @ R_z(roll)``, shape ``[..., 3, 3]``."""
    cy, sy = torch.cos(yaw), torch.sin(yaw)
    cp, sp = torch.cos(pitch), torch.sin(pitch)
    cr, sr = torch.cos(roll), torch.sin(roll)
    rows = (
        (cy * cr + sy * sp * sr, -cy * sr + sy * sp * cr, sy * cp),
        (cp * sr, cp * cr, -sp),
        (-sy * cr + cy * sp * sr, sy * sr + cy * sp * cr, cy * cp),
    )
    return torch.stack([torch.stack(row, dim=-1) for row in rows], dim=-2)


def euler_angles(rotation: Tensor) -> Tensor:
    """Inverse of :func:`rotation_matrix`: ``[..., 3]`` = (yaw, pitch, roll), pitch in [-pi/2, pi/2]."""
    yaw = torch.atan2(rotation[..., 0, 2], rotation[..., 2, 2])
    pitch = torch.asin((-rotation[..., 1, 2]).clamp(-1.0, 1.0))
    roll = torch.atan2(rotation[..., 1, 0], rotation[..., 1, 1])
    return torch.stack((yaw, pitch, roll), dim=-1)


def wrap_angle(angle: Tensor) -> Tensor:
    """Angles mapped into ``[-pi, pi)`` (finite for every finite input)."""
    return torch.remainder(angle + math.pi, 2.0 * math.pi) - math.pi


def move_points(points: Tensor, motion: Tensor) -> Tensor:
    """Points ``[..., M, 3]`` seen from the camera after the relative move ``motion``.

    ``motion [..., 3]`` is a translation ``(dx, dy, dz)``; ``[..., 6]`` adds
    ``(dyaw, dpitch, droll)``. Leading dimensions broadcast.
    """
    moved = points - motion[..., None, :3]
    if motion.shape[-1] == 3:
        return moved
    if motion.shape[-1] != 6:
        raise ValueError(f"motion must have 3 or 6 components, got {motion.shape[-1]}")
    rotation = rotation_matrix(motion[..., 3], motion[..., 4], motion[..., 5])
    return moved @ rotation  # row vectors: (R^T p)^T = p^T R


def project(points: Tensor, focal_length: float = FOCAL_LENGTH) -> Tensor:
    """Image features ``[..., 2M]`` (x1, y1, x2, ...) in mm of points ``[..., M, 3]``.

    Depths below :data:`MIN_DEPTH` are clamped to it and the result to
    ``+-FEATURE_LIMIT``, so the output is finite and continuous everywhere.
    """
    image = points[..., :2] * (focal_length / points[..., 2:3].clamp_min(MIN_DEPTH))
    limit = _FEATURE_LIMIT.to(points.dtype)
    return torch.clamp(image, -limit, limit).flatten(-2)


def badness(points: Tensor, features: Tensor) -> Tensor:
    """The graded badness ``b >= 0`` (mm^2) of each camera pose, shape ``[...]``.

    Sums, over markers: off the sensor (in front of the camera) ``0.25 + o``
    with ``o`` the distance outside in mm (from the clamped features); behind
    the camera ``1 + (MIN_DEPTH - z) / 25 mm``; and once per pose, closer than
    :data:`SAFETY_DISTANCE` to the nearest marker ``1 + (50 mm - d) / 25 mm``.
    Exactly 0 when every marker is on the sensor, in front, and far enough.
    """
    z = points[..., 2]
    excess = features.unflatten(-1, (-1, 2)).abs() - _HALF_SENSOR.to(features.dtype)
    outside = torch.linalg.vector_norm(excess.clamp_min(0.0), dim=-1)
    per_marker = torch.where(outside > 0.0, OFF_SENSOR_PENALTY + outside, 0.0)
    per_marker = torch.where(z >= MIN_DEPTH, per_marker, BEHIND_PENALTY + (MIN_DEPTH - z) / BADNESS_DEPTH_UNIT)
    distance = torch.linalg.vector_norm(points, dim=-1).amin(dim=-1)
    close = torch.where(
        distance < SAFETY_DISTANCE, CLOSE_PENALTY + (SAFETY_DISTANCE - distance) / BADNESS_DEPTH_UNIT, 0.0
    )
    return per_marker.sum(dim=-1) + close


def image_jacobian(points: Tensor, dof: int, focal_length: float = FOCAL_LENGTH) -> Tensor:
    """``d features / d motion`` at motion 0 with exact depths, shape ``[..., 2M, dof]``.

    Columns are (dx, dy, dz) mm for ``dof=3`` and additionally (dyaw, dpitch,
    droll) rad for ``dof=6``.
    """
    if dof not in (3, 6):
        raise ValueError(f"dof must be 3 or 6, got {dof}")
    x, y, z = points[..., 0], points[..., 1], points[..., 2]
    inv = 1.0 / z.clamp_min(MIN_DEPTH)
    return _jacobian(x * inv, y * inv, inv, dof, focal_length)


def _jacobian(u: Tensor, v: Tensor, inv: Tensor, dof: int, focal_length: float) -> Tensor:
    """The interaction matrix ``[..., 2M, dof]`` at normalised image coordinates ``u, v`` and inverse depths ``inv``."""
    zero = torch.zeros_like(u)
    # Translation t moves a point by -t: du/dt = (-1/z, 0, u/z), dv/dt = (0, -1/z, v/z).
    rows_u = [-inv, zero, u * inv]
    rows_v = [zero, -inv, v * inv]
    if dof == 6:
        # Small rotation w = (pitch, yaw, roll) about (x, y, z) moves a point by -w x P.
        # yaw (about y): dP = (-z, 0, x); pitch (about x): dP = (0, z, -y); roll (about z): dP = (y, -x, 0).
        rows_u += [-(1.0 + u * u), u * v, v]
        rows_v += [-u * v, 1.0 + v * v, -u]
    jac_u = torch.stack(rows_u, dim=-1)
    jac_v = torch.stack(rows_v, dim=-1)
    return focal_length * torch.stack((jac_u, jac_v), dim=-2).flatten(-3, -2)


def interaction_matrix(features: Tensor, depth: Tensor, dof: int, focal_length: float = FOCAL_LENGTH) -> Tensor:
    """The Image Jacobian ``[..., 2M, dof]`` a controller builds from measured features and depth estimates.

    ``features [..., 2M]`` (mm on the sensor) are turned into normalised
    coordinates with ``focal_length`` (the nominal one: a controller does not
    know the true one), ``depth [..., M]`` is whatever depth the controller
    assumes per marker (true, taught, constant). With exact features, focal
    length and depths it equals :func:`image_jacobian` at the true points.
    """
    if dof not in (3, 6):
        raise ValueError(f"dof must be 3 or 6, got {dof}")
    image = features.unflatten(-1, (-1, 2)) / focal_length
    return _jacobian(image[..., 0], image[..., 1], 1.0 / depth.clamp_min(MIN_DEPTH), dof, focal_length)
