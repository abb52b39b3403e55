"""The manipulator's shape in space, from its joint angles (pure numpy): for drawing it.

:func:`chain_points` is the rigid-link chain of :func:`softpneu.model.chain_terms` (same joint axes
and order: ``Ry(q_i)`` then, spatial, ``Rx(-q_{n+i})``; links of length ``l_T/n``; the bending frame
turned about ``z`` by ``phi``; docs/model.md, "Geometry"); :func:`centreline` is a smooth curve of
length exactly ``l_T`` that hugs the chain (each joint's rotation spread over a short zone around
it, a drawing choice the paper does not make: its model is the chain); :func:`tube_mesh` sweeps a
circle along it; :func:`chamber_angles` places the chambers as the orientation (1) reads them.
The 3D view (``server/api/view3d.py``) draws these; ``tests/test_geometry.py`` pins them to the model.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

__all__ = ["BLEND", "Chain", "centreline", "chain_points", "chamber_angles", "joint_rotation", "polyline_length",
           "pose_from_sample", "tube_faces", "tube_mesh", "tube_vertices"]

#: Length of each joint's smoothing zone, as a fraction of the link length (each side of the joint).
BLEND = 0.2


def _rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rot_minus_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, s], [0.0, -s, c]])


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def joint_rotation(q_in: float, q_out: float = 0.0) -> np.ndarray:
    """The local rotation of one joint pair, ``Ry(q_in) Rx(-q_out)``, as ``chain_terms`` applies it.

    Parameters
    ----------
    q_in : float
        In-plane joint angle (rad): turns the link towards ``+x``.
    q_out : float
        Out-of-plane joint angle (rad, spatial plant): turns the link towards ``+y``.

    Returns
    -------
    ndarray (3, 3)
        The rotation matrix.
    """
    return _rot_y(float(q_in)) @ _rot_minus_x(float(q_out))


def _joint_rotations(q: np.ndarray, n: int) -> list[np.ndarray]:
    """Local rotation of each joint pair, as ``chain_terms`` applies them (in-plane first)."""
    spatial = q.shape[0] == 2 * n
    return [joint_rotation(q[i], q[n + i] if spatial else 0.0) for i in range(n)]


@dataclass(frozen=True)
class Chain:
    """The rigid-link chain in the base frame: ``joints[i]`` starts link ``i``, ``joints[n]`` is the tip."""

    joints: np.ndarray  # (n + 1, 3)
    frames: np.ndarray  # (n, 3, 3): link i's frame, column 2 along the link
    phi: float

    @property
    def tip(self) -> np.ndarray:
        return self.joints[-1]


def chain_points(q: np.ndarray, n: int, l_T: float, phi: float = 0.0) -> Chain:
    """Joint and tip positions of the chain for joint angles ``q`` (``n`` planar, ``2n`` spatial).

    The conventions of ``softpneu.model.chain_terms`` (docs/model.md, "Geometry"): the chain
    rests along ``+z``; joint ``i`` sits at the start of link ``i`` and turns it by ``Ry(q_i)``
    (towards ``+x``) and, spatial, ``Rx(-q_{n+i})`` (towards ``+y``); the bending frame is turned
    about ``z`` by ``phi`` (0 on the planar plant).

    Parameters
    ----------
    q : ndarray
        Joint angles (``n`` planar, ``2n`` spatial, in-plane first).
    n : int
        Number of links.
    l_T : float
        Total length.
    phi : float
        Turn of the bending frame about ``z`` (rad).

    Returns
    -------
    Chain
        Joint positions ``(n + 1, 3)`` (the last is the tip) and link frames ``(n, 3, 3)``.
    """
    q = np.asarray(q, dtype=float)
    if q.shape not in ((n,), (2 * n,)):
        raise ValueError(f"q must have {n} or {2 * n} angles, got shape {q.shape}")
    lk = l_T / n
    Rz = _rot_z(phi)
    R = np.eye(3)
    joints = np.zeros((n + 1, 3))
    frames = np.zeros((n, 3, 3))
    for i, J in enumerate(_joint_rotations(q, n)):
        R = R @ J
        frames[i] = Rz @ R @ Rz.T
        joints[i + 1] = joints[i] + lk * (Rz @ R[:, 2])
    return Chain(joints=joints, frames=frames, phi=phi)


def pose_from_sample(theta: float, gamma: float, n: int, spatial: bool) -> tuple[np.ndarray, float]:
    """Joint angles and ``phi`` for a measured ``(theta, gamma)``: what a rig measures is the sum.

    The bend is split equally over the ``n`` joints (``q_i = theta/n``); on the spatial plant the
    out-of-plane joints are taken at 0 and the bending plane at ``phi = gamma`` (docs/model.md:
    ``gamma = phi + sum q_{n+i}``, and ``gamma = phi`` when nothing pushes out of plane).

    Parameters
    ----------
    theta : float
        Measured bending (rad); not finite counts as 0.
    gamma : float
        Measured bending-plane angle (rad); not finite counts as 0.
    n : int
        Number of links.
    spatial : bool
        The spatial plant (two chambers, bending plane free) instead of the planar one.

    Returns
    -------
    (ndarray, float)
        The joint angles and ``phi``.
    """
    theta = float(theta) if math.isfinite(theta) else 0.0
    gamma = float(gamma) if math.isfinite(gamma) else 0.0
    q = np.full(2 * n if spatial else n, 0.0)
    q[:n] = theta / n
    return q, (gamma if spatial else 0.0)


def _rotvec(R: np.ndarray) -> np.ndarray:
    """Axis times angle of a rotation matrix (angles below pi, which joint pairs are)."""
    c = max(-1.0, min(1.0, (np.trace(R) - 1.0) / 2.0))
    a = math.acos(c)
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if a < 1e-9:
        return 0.5 * v
    return v * (a / (2.0 * math.sin(a)))


def _exp(w: np.ndarray) -> np.ndarray:
    """Rotation matrices of rotation vectors ``w`` (m, 3), Rodrigues' formula."""
    a = np.linalg.norm(w, axis=1)
    small = a < 1e-12
    k = np.where(small[:, None], 0.0, w / np.where(small, 1.0, a)[:, None])
    K = np.zeros((w.shape[0], 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    s, c = np.sin(a)[:, None, None], np.cos(a)[:, None, None]
    return np.eye(3)[None] + s * K + (1.0 - c) * (K @ K)


def centreline(q: np.ndarray, n: int, l_T: float, phi: float = 0.0,
               per_link: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """A smooth centreline along the chain: points ``(m + 1, 3)`` and cross-section frames ``(m + 1, 3, 3)``.

    Joint ``i`` (at arc length ``i l_T/n``) turns the tangent gradually over ``[s_i - w, s_i + w]``
    (``w = BLEND l_T/n``; the base joint over ``[0, w]``) instead of at a point, so the tube is
    smooth (C1) and the links stay straight in between. The curve is built from ``m = n per_link``
    straight pieces of equal length, each along the tangent at its midpoint, so its length is
    exactly ``l_T``; the tip frame equals the chain's last link frame; the tip lies within about
    ``w q / 3`` of the chain's tip. The frames carry no twist: the cross-section turns with the bend
    only, so the chambers stay on their side of the body whatever ``phi``.

    Parameters
    ----------
    q : ndarray
        Joint angles (``n`` planar, ``2n`` spatial, in-plane first).
    n : int
        Number of links.
    l_T : float
        Total length.
    phi : float
        Turn of the bending frame about ``z`` (rad).
    per_link : int
        Straight pieces per link.
    """
    q = np.asarray(q, dtype=float)
    lk = l_T / n
    w = BLEND * lk
    m = n * per_link
    ds = l_T / m
    logs = [_rotvec(J) for J in _joint_rotations(q, n)]
    zones = [(0.0, w)] + [(i * lk - w, i * lk + w) for i in range(1, n)]

    def frames_at(s: np.ndarray) -> np.ndarray:
        R = np.broadcast_to(np.eye(3), (s.shape[0], 3, 3)).copy()
        for (a, b), v in zip(zones, logs, strict=True):
            f = np.clip((s - a) / (b - a), 0.0, 1.0)
            R = R @ _exp(f[:, None] * v[None, :])
        return R

    s_nodes = np.arange(m + 1) * ds
    s_mid = (np.arange(m) + 0.5) * ds
    tangents = frames_at(s_mid)[:, :, 2]
    pts = np.zeros((m + 1, 3))
    pts[1:] = np.cumsum(tangents * ds, axis=0)
    Rz = _rot_z(phi)
    frames = Rz[None] @ frames_at(s_nodes) @ Rz.T[None]
    return pts @ Rz.T, frames


def polyline_length(points: np.ndarray) -> float:
    """Length of a polyline ``(m, 3)``.

    Parameters
    ----------
    points : ndarray (m, 3)
        The polyline's vertices, in order.

    Returns
    -------
    float
        The sum of its segments' lengths.
    """
    return float(np.sum(np.linalg.norm(np.diff(points, axis=0), axis=1)))


def tube_vertices(points: np.ndarray, frames: np.ndarray, radius: float, sides: int = 20,
                  offset: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """The vertices of :func:`tube_mesh` alone (float32): what changes from one sample to the next.

    Parameters
    ----------
    points : ndarray (rings, 3)
        The tube's axis (a centre line).
    frames : ndarray (rings, 3, 3)
        Cross-section frames: columns 0 and 1 span each ring.
    radius : float
        Tube radius.
    sides : int
        Vertices per ring.
    offset : (float, float)
        Shift of the axis along the frames' x and y.

    Returns
    -------
    ndarray (rings * sides + 2, 3)
        The rings' vertices, then the two end-cap centres.
    """
    a = np.linspace(0.0, 2.0 * math.pi, sides, endpoint=False)
    ex, ey = frames[:, :, 0], frames[:, :, 1]
    centre = points + offset[0] * ex + offset[1] * ey
    ring = np.einsum("a,md->mad", np.cos(a) * radius, ex) + np.einsum("a,md->mad", np.sin(a) * radius, ey)
    verts = np.empty((points.shape[0] * sides + 2, 3), np.float32)
    verts[:-2] = (centre[:, None, :] + ring).reshape(-1, 3)
    verts[-2], verts[-1] = centre[0], centre[-1]
    return verts


@functools.lru_cache(maxsize=32)
def tube_faces(rings: int, sides: int) -> np.ndarray:
    """Triangles (uint32) of a tube of ``rings`` cross-sections of ``sides`` vertices, end caps included."""
    m = rings
    i = np.arange(m - 1)[:, None] * sides
    j = np.arange(sides)[None, :]
    j1 = (j + 1) % sides
    a0, a1, b0, b1 = i + j, i + j1, i + sides + j, i + sides + j1
    side = np.stack([np.stack([a0, a1, b1], -1), np.stack([a0, b1, b0], -1)], axis=2).reshape(-1, 3)
    c0, c1 = m * sides, m * sides + 1
    ring0 = np.arange(sides)
    ringN = (m - 1) * sides + np.arange(sides)
    cap0 = np.stack([np.full(sides, c0), (ring0 + 1) % sides, ring0], -1)
    capN = np.stack([np.full(sides, c1), ringN, (m - 1) * sides + (np.arange(sides) + 1) % sides], -1)
    faces = np.vstack([side, cap0, capN]).astype(np.uint32)
    faces.flags.writeable = False  # shared by every caller
    return faces


def tube_mesh(points: np.ndarray, frames: np.ndarray, radius: float, sides: int = 20,
              offset: tuple[float, float] = (0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """A closed tube of ``radius`` swept along ``points`` with cross-sections in ``frames``' x-y planes.

    ``offset`` moves the tube's axis within the cross-section (a chamber beside the centre line).
    Returns float32 vertices ``(rings * sides + 2, 3)`` and uint32 triangles (end caps included).

    Parameters
    ----------
    points : ndarray (rings, 3)
        The tube's axis (a centre line).
    frames : ndarray (rings, 3, 3)
        Cross-section frames: columns 0 and 1 span each ring.
    radius : float
        Tube radius.
    sides : int
        Vertices per ring.
    offset : (float, float)
        Shift of the axis along the frames' x and y.
    """
    return tube_vertices(points, frames, radius, sides, offset), tube_faces(points.shape[0], sides)


def chamber_angles(spatial: bool) -> list[float]:
    """Where each chamber sits in the cross-section (angle from ``+x``, rad).

    A pressurised chamber lengthens and bends the body away from itself. On the planar plant its one
    chamber bends towards ``+x``, so it sits at ``pi``. On the spatial plant the orientation (1), as
    ``softpneu.model.orientation`` reads it, bends towards -60 deg with chamber 1 alone, +60 deg with
    chamber 2 alone and 180 deg with chamber 3: the chambers sit at 120, 240 and 0 deg.

    Parameters
    ----------
    spatial : bool
        The spatial plant (two chambers, bending plane free) instead of the planar one.

    Returns
    -------
    list of float
        One angle per chamber (rad).
    """
    return [math.pi] if not spatial else [2.0 * math.pi / 3.0, 4.0 * math.pi / 3.0, 0.0]
