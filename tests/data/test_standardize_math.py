"""The conventions of the spec's conversions, checked against independent constructions."""

import numpy as np
from scipy.spatial.transform import Rotation

from data_pipelines.rotations import relative_poses, to_euler
from data_pipelines.standardize import gripper


def _homogeneous(pose):
    m = np.eye(4)
    m[:3, :3] = Rotation.from_euler("xyz", pose[3:]).as_matrix()
    m[:3, 3] = pose[:3]
    return m


def _matrices(euler):
    return Rotation.from_euler("xyz", euler).as_matrix()


def test_local_delta_is_pose_b_in_the_frame_of_pose_a():
    rng = np.random.default_rng(0)
    a, b = rng.uniform(-1, 1, (5, 6)), rng.uniform(-1, 1, (5, 6))
    got = relative_poses(a[:, :3], _matrices(a[:, 3:]), b[:, :3], _matrices(b[:, 3:]), "local")
    for t in range(5):
        rel = np.linalg.inv(_homogeneous(a[t])) @ _homogeneous(b[t])
        np.testing.assert_allclose(got[t, :3], rel[:3, 3], atol=1e-9)
        np.testing.assert_allclose(Rotation.from_euler("xyz", got[t, 3:]).as_matrix(), rel[:3, :3], atol=1e-9)


def test_delta_known_cases():
    # Pose a at the origin turned 90 degrees about z; pose b 1 m along world x, turned the same:
    # in a's frame that is 1 m along -y with no rotation; in world axes 1 m along +x.
    a, b = np.array([[0, 0, 0, 0, 0, np.pi / 2]]), np.array([[1.0, 0, 0, 0, 0, np.pi / 2]])
    args = (a[:, :3], _matrices(a[:, 3:]), b[:, :3], _matrices(b[:, 3:]))
    np.testing.assert_allclose(relative_poses(*args, "local")[0], [0, -1, 0, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(relative_poses(*args, "world")[0], [1, 0, 0, 0, 0, 0], atol=1e-12)
    # a world-axes rotation change: R_b R_a^T
    a, b = np.array([[0, 0, 0, 0.3, 0, 0]]), np.array([[0, 0, 0, 0.3, 0, 0.5]])
    want = Rotation.from_euler("xyz", b[0, 3:]) * Rotation.from_euler("xyz", a[0, 3:]).inv()
    got = relative_poses(a[:, :3], _matrices(a[:, 3:]), b[:, :3], _matrices(b[:, 3:]), "world")[0, 3:]
    np.testing.assert_allclose(Rotation.from_euler("xyz", got).as_matrix(), want.as_matrix(), atol=1e-12)


def test_rotation_formats_give_the_same_euler():
    rot = Rotation.from_euler("xyz", np.random.default_rng(1).uniform(-1, 1, (4, 3)))
    want = rot.as_euler("xyz")
    xyzw = rot.as_quat()
    for values, fmt, kw in ((xyzw, "quat_xyzw", {}), (xyzw[:, [3, 0, 1, 2]], "quat_wxyz", {}),
                            (rot.as_matrix().reshape(4, 9), "matrix", {}), (rot.as_rotvec(), "rotvec", {}),
                            (rot.as_euler("ZYX"), "euler_ZYX", {}), (np.degrees(want), "euler_xyz", {"degrees": True})):
        np.testing.assert_allclose(to_euler(values, fmt, **kw), want, atol=1e-9, err_msg=fmt)
    raw = np.array([[4.0, 0.0, -4.0]])  # radian euler_xyz passes as logged, not mapped to the principal range
    assert (to_euler(raw, "euler_xyz") == raw).all()


def test_gripper_conversions():
    assert gripper.continuous(np.array([0.0, 0.25, 1.0, 1.2]), 0.0, 1.0).tolist() == [1, 0.5, -1, -1]
    assert gripper.continuous(np.array([-1.0, 1.0]), -1.0, 1.0).tolist() == [1, -1]  # LIBERO: -1 open
    assert gripper.binary(np.array([0.0, 0.05, 0.06, 1.0]), 0.0, 1.0, 13 / 255).tolist() == [1, 1, -1, -1]
    assert gripper.binary(np.array([1.0, 0.0, -1.0]), 1.0, -1.0, 0.0).tolist() == [1, -1, -1]  # at the threshold: closed
    assert gripper.previous_command(np.array([1, 1, -1, -1, 1])).tolist() == [1, 1, 1, -1, -1]
    # relative (fractal): +1 close, -1 open, 0 keep; before the first command the gripper is in the opposite state
    assert gripper.relative(np.array([0, 0, 1, 0, -1, 0]), -1.0, 1.0, 0.1).tolist() == [1, 1, -1, -1, 1, 1]
    assert gripper.relative(np.array([0, -1, 0]), -1.0, 1.0, 0.1).tolist() == [-1, 1, 1]
    assert gripper.relative(np.zeros(3), -1.0, 1.0, 0.1).tolist() == [1, 1, 1]
    assert gripper.relative(np.array([0, -1, 1]), 1.0, -1.0, 0.1).tolist() == [1, -1, 1]  # -1 closes here
    # observed changes (the reference's DROID gripper): rising = closing when closed > open
    observed = np.array([0.0, 0.0, 0.3, 0.6, 0.6, 0.2, 0.2])
    assert gripper.observed_changes(observed, 0.0, 1.0).tolist() == [1, 1, -1, -1, -1, 1, 1]
    assert gripper.observed_changes(-observed, 0.0, -1.0).tolist() == [1, 1, -1, -1, -1, 1, 1]
