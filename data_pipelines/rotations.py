"""Rotation conversions used by the standardize functions (all vectorised over leading axes).

Euler angles are scipy's lower-case `'xyz'`: extrinsic rotations about x, then y, then z, i.e.
R = Rz(c) @ Ry(b) @ Rx(a). That is the convention of DROID's `cartesian_position`, CALVIN's `robot_obs`
and the reference's `as_euler('xyz')`. Quaternions are (x, y, z, w), scipy's order.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def _flat(x: np.ndarray, n: int) -> tuple[np.ndarray, tuple]:
    x = np.asarray(x, np.float64)
    return x.reshape(-1, n), x.shape[:-1]


def euler_to_matrix(euler: np.ndarray) -> np.ndarray:
    """(..., 3) extrinsic xyz Euler -> (..., 3, 3)."""
    e, lead = _flat(euler, 3)
    return Rotation.from_euler("xyz", e).as_matrix().reshape(*lead, 3, 3)


def matrix_to_euler(m: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> (..., 3) extrinsic xyz Euler in (-pi, pi]."""
    m = np.asarray(m, np.float64)
    lead = m.shape[:-2]
    return Rotation.from_matrix(m.reshape(-1, 3, 3)).as_euler("xyz").reshape(*lead, 3)


def quat_to_euler(quat_xyzw: np.ndarray) -> np.ndarray:
    q, lead = _flat(quat_xyzw, 4)
    return Rotation.from_quat(q).as_euler("xyz").reshape(*lead, 3)


def axis_angle_to_euler(rotvec: np.ndarray) -> np.ndarray:
    """(..., 3) axis-angle (rotation vector, as LIBERO's `ee_states[3:6]`) -> (..., 3) Euler."""
    r, lead = _flat(rotvec, 3)
    return Rotation.from_rotvec(r).as_euler("xyz").reshape(*lead, 3)


def euler_round_trip(euler: np.ndarray) -> np.ndarray:
    """from_euler -> as_euler: maps any angle triple onto the principal range (the reference's LIBERO step)."""
    return matrix_to_euler(euler_to_matrix(euler))


def relative_pose(pos_a: np.ndarray, euler_a: np.ndarray, pos_b: np.ndarray, euler_b: np.ndarray):
    """inv(T_a) @ T_b as (position, Euler): pose b expressed in the frame of pose a.

    position = R_a^T (p_b - p_a); rotation = R_a^T R_b. Shapes (..., 3) each.
    """
    ra, rb = euler_to_matrix(euler_a), euler_to_matrix(euler_b)
    rat = np.swapaxes(ra, -1, -2)
    dpos = np.einsum("...ij,...j->...i", rat, np.asarray(pos_b, np.float64) - np.asarray(pos_a, np.float64))
    return dpos, matrix_to_euler(rat @ rb)
