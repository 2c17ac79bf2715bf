"""The standardize functions' conventions, checked against independent constructions."""

import numpy as np
from scipy.spatial.transform import Rotation

from data_pipelines.standardize.base import previous_command_state, relative_to_absolute_gripper
from data_pipelines.standardize.droid import delta_actions, reference_gripper


def _homogeneous(pose):
    m = np.eye(4)
    m[:3, :3] = Rotation.from_euler("xyz", pose[3:]).as_matrix()
    m[:3, 3] = pose[:3]
    return m


def test_droid_delta_is_the_next_target_in_the_previous_targets_frame():
    rng = np.random.default_rng(0)
    obs = rng.uniform(-1, 1, (5, 6))
    tgt = rng.uniform(-1, 1, (5, 6))
    got = delta_actions(obs, tgt)
    for t in range(5):
        prev = obs[0] if t == 0 else tgt[t - 1]
        rel = np.linalg.inv(_homogeneous(prev)) @ _homogeneous(tgt[t])
        np.testing.assert_allclose(got[t, :3], rel[:3, 3], atol=1e-9)
        np.testing.assert_allclose(Rotation.from_euler("xyz", got[t, 3:]).as_matrix(), rel[:3, :3], atol=1e-9)


def test_droid_delta_known_case():
    # Previous target at the origin turned 90 degrees about z; next target 1 m along world x:
    # in the previous frame that is 1 m along -y, with no rotation.
    obs = np.array([[0, 0, 0, 0, 0, np.pi / 2]])
    tgt = np.array([[1.0, 0, 0, 0, 0, np.pi / 2]])
    np.testing.assert_allclose(delta_actions(obs, tgt)[0], [0, -1, 0, 0, 0, 0], atol=1e-12)


def test_reference_gripper_from_observed_changes():
    observed = np.array([0.0, 0.0, 0.3, 0.6, 0.6, 0.2, 0.2])
    assert reference_gripper(observed).tolist() == [1, 1, -1, -1, -1, 1, 1]


def test_previous_command_state_and_relative_gripper():
    assert previous_command_state(np.array([1, 1, -1, -1, 1])).tolist() == [1, 1, 1, -1, -1]
    # fractal: +1 close, -1 open, 0 keep; before the first command the gripper is in the opposite state
    assert relative_to_absolute_gripper(np.array([0, 0, 1, 0, -1, 0])).tolist() == [1, 1, -1, -1, 1, 1]
    assert relative_to_absolute_gripper(np.array([0, -1, 0])).tolist() == [-1, 1, 1]
    assert relative_to_absolute_gripper(np.zeros(3)).tolist() == [1, 1, 1]
