"""Rotation conversions used by the standardize functions (all vectorised over leading axes).

Euler angles are scipy's lower-case `'xyz'`: extrinsic rotations about x, then y, then z, i.e.
R = Rz(c) @ Ry(b) @ Rx(a). That is the convention of DROID's `cartesian_position`, CALVIN's `robot_obs`
and the reference's `as_euler('xyz')`. Quaternions are (x, y, z, w), scipy's order, unless named
`quat_wxyz`. A dataset spec names its rotations by one of `FORMATS` (`rotation_values`).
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


FORMATS = {"euler": 3, "quat_xyzw": 4, "quat_wxyz": 4, "matrix": 9, "rotvec": 3}
UNIT_TOLERANCE = 0.05  # how far from 1 a quaternion's norm, or from orthonormal a matrix, may be


def format_size(fmt: str) -> int:
    """Values per rotation of a format name: "euler_<seq>" (scipy's sequence: lower-case extrinsic,
    upper-case intrinsic), "quat_xyzw", "quat_wxyz", "matrix" (9, row-major) or "rotvec" (axis-angle);
    ValueError for another name."""
    base = "euler" if fmt.startswith("euler_") else fmt
    if base not in FORMATS or (base == "euler" and not _euler_sequence(fmt[6:])):
        raise ValueError(f"rotation format {fmt!r} is not one of euler_<seq> (e.g. euler_xyz, euler_ZYX), "
                         f"quat_xyzw, quat_wxyz, matrix, rotvec")
    return FORMATS[base]


def _euler_sequence(seq: str) -> bool:
    return len(seq) == 3 and (set(seq) <= set("xyz") or set(seq) <= set("XYZ")) and seq[0] != seq[1] != seq[2]


def rotation_values(values: np.ndarray, fmt: str, degrees: bool = False) -> Rotation:
    """(T, n) rotations in format `fmt` -> a scipy Rotation of T; ValueError names a value that is not a
    rotation (a quaternion far from unit norm, a matrix far from orthonormal)."""
    v = np.asarray(values, np.float64).reshape(len(values), format_size(fmt))
    if fmt.startswith("euler_"):
        return Rotation.from_euler(fmt[6:], v, degrees=degrees)
    if fmt == "rotvec":
        return Rotation.from_rotvec(v, degrees=degrees)
    if fmt == "matrix":
        m = v.reshape(-1, 3, 3)
        err = np.abs(m @ np.swapaxes(m, -1, -2) - np.eye(3)).max(axis=(1, 2))
        if len(err) and err.max() > UNIT_TOLERANCE:
            t = int(err.argmax())
            raise ValueError(f"the rotation matrix at step {t} is not orthonormal (|R R^T - I| = {err[t]:.3g})")
        return Rotation.from_matrix(m)
    q = v if fmt == "quat_xyzw" else v[:, [1, 2, 3, 0]]
    norm = np.linalg.norm(q, axis=1)
    bad = np.abs(norm - 1.0) > UNIT_TOLERANCE
    if bad.any():
        t = int(np.argmax(bad))
        raise ValueError(f"the quaternion at step {t} has norm {norm[t]:.3g}, not 1")
    return Rotation.from_quat(q)


def to_euler(values: np.ndarray, fmt: str, degrees: bool = False) -> np.ndarray:
    """(T, n) rotations in format `fmt` -> (T, 3) extrinsic xyz Euler in radians. Radian `euler_xyz` values
    are returned as they are (not mapped onto the principal range)."""
    if fmt == "euler_xyz" and not degrees:
        return np.asarray(values, np.float64)
    return rotation_values(values, fmt, degrees).as_euler("xyz")


def relative_poses(pos_a: np.ndarray, rot_a: np.ndarray, pos_b: np.ndarray, rot_b: np.ndarray,
                   frame: str = "local") -> np.ndarray:
    """(T, 6) pose b relative to pose a as (position, extrinsic xyz Euler); positions (T, 3), rotations (T, 3, 3).

    frame "local": inv(T_a) @ T_b, pose b in the frame of pose a: (R_a^T (p_b - p_a), R_a^T R_b).
    frame "world": the change in world axes: (p_b - p_a, R_b R_a^T).
    """
    rat = np.swapaxes(rot_a, -1, -2)
    dp = np.asarray(pos_b, np.float64) - np.asarray(pos_a, np.float64)
    if frame == "local":
        dpos, drot = np.einsum("...ij,...j->...i", rat, dp), rat @ rot_b
    elif frame == "world":
        dpos, drot = dp, rot_b @ rat
    else:
        raise ValueError(f"delta frame {frame!r} is not 'local' or 'world'")
    return np.concatenate([dpos, matrix_to_euler(drot)], axis=-1)
