"""Tiny datasets in the real schemas, written by the tests: DROID 1.0.1 (its exact FeaturesDict), bridge-,
fractal- and taco-like OXE sets, LIBERO HDF5 / CALVIN npz trees in their real layouts, and a set in a schema
none of our shipped specs reads (`write_foreign`: docs/data.md's "Your own data set" example).

Values are chosen so a test can recover where a window came from: the primary image of (episode e,
step t) is the constant colour `colour(e, t)`, and DROID's observed x position is e + t / 1000.
"""

from __future__ import annotations

import os

import numpy as np

from data_pipelines.images import encode_jpeg
from data_pipelines.tf_setup import tfds
from data_pipelines.writer import write_rlds

F = tfds.features


def colour(e: int, t: int) -> tuple[int, int, int]:
    return (20 + 37 * e) % 256, (10 + 9 * t) % 256, 128


def frame(e: int, t: int, h: int, w: int) -> np.ndarray:
    return np.broadcast_to(np.array(colour(e, t), np.uint8), (h, w, 3)).copy()


def _t(shape, dtype=np.float32):
    return F.Tensor(shape=shape, dtype=dtype)


# ------------------------------------------------------------------------------------------------ DROID
def droid_features():
    """The DROID 1.0.1 RLDS FeaturesDict."""
    img = F.Image(shape=(180, 320, 3), dtype=np.uint8, encoding_format="jpeg")
    return F.FeaturesDict({
        "episode_metadata": F.FeaturesDict({"file_path": F.Text(), "recording_folderpath": F.Text()}),
        "steps": F.Dataset({
            "action": _t((7,), np.float64),
            "action_dict": F.FeaturesDict({
                "cartesian_position": _t((6,), np.float64), "cartesian_velocity": _t((6,), np.float64),
                "gripper_position": _t((1,), np.float64), "gripper_velocity": _t((1,), np.float64),
                "joint_position": _t((7,), np.float64), "joint_velocity": _t((7,), np.float64)}),
            "discount": F.Scalar(dtype=np.float32),
            "is_first": F.Scalar(dtype=np.bool_), "is_last": F.Scalar(dtype=np.bool_),
            "is_terminal": F.Scalar(dtype=np.bool_),
            "language_instruction": F.Text(), "language_instruction_2": F.Text(),
            "language_instruction_3": F.Text(),
            "observation": F.FeaturesDict({
                "cartesian_position": _t((6,), np.float64), "exterior_image_1_left": img,
                "exterior_image_2_left": img, "gripper_position": _t((1,), np.float64),
                "joint_position": _t((7,), np.float64), "wrist_image_left": img}),
            "reward": F.Scalar(dtype=np.float32),
        }),
    })


def droid_episode(e: int, num_steps: int, success: bool = True, rng=None) -> dict:
    rng = rng or np.random.default_rng(e)
    obs = np.zeros((num_steps, 6))
    obs[:, 0] = e + np.arange(num_steps) / 1000.0  # the window's origin can be read back from the state
    obs[:, 1:3] = rng.normal(0, 0.1, (num_steps, 2))
    obs[:, 3:] = rng.uniform(-0.5, 0.5, (num_steps, 3))
    target = obs + np.concatenate([rng.normal(0, 0.01, (num_steps, 3)), rng.normal(0, 0.03, (num_steps, 3))], 1)
    grip_cmd = (np.arange(num_steps) >= num_steps // 2).astype(np.float64)  # open, then closed
    grip_obs = np.clip(grip_cmd * 0.8 + 0.001 * np.arange(num_steps), 0, 1)
    steps = []
    for t in range(num_steps):
        steps.append({
            "action": np.concatenate([target[t], grip_cmd[t:t + 1]]),
            "action_dict": {"cartesian_position": target[t], "cartesian_velocity": np.zeros(6),
                            "gripper_position": grip_cmd[t:t + 1], "gripper_velocity": np.zeros(1),
                            "joint_position": np.zeros(7), "joint_velocity": np.zeros(7)},
            "discount": 1.0, "reward": float(t == num_steps - 1),
            "is_first": t == 0, "is_last": t == num_steps - 1, "is_terminal": t == num_steps - 1,
            "language_instruction": f"task {e}" if e % 2 == 0 else "",
            "language_instruction_2": f"task {e} again", "language_instruction_3": "",
            "observation": {"cartesian_position": obs[t], "gripper_position": grip_obs[t:t + 1],
                            "joint_position": np.zeros(7),
                            "exterior_image_1_left": encode_jpeg(frame(e, t, 180, 320)),
                            "exterior_image_2_left": encode_jpeg(frame(e, t, 180, 320)),
                            "wrist_image_left": encode_jpeg(frame(e + 3, t, 180, 320))},
        })
    folder = "success" if success else "failure"
    return {"steps": steps, "episode_metadata": {
        "file_path": f"gs://droid/{folder}/2023-07-0{e}/trajectory.h5",
        "recording_folderpath": f"gs://droid/{folder}/2023-07-0{e}/recordings"}}


def write_droid(root: str, lengths=(12, 9, 15), failures=(1,), name: str = "droid") -> str:
    eps = [droid_episode(e, n, success=e not in failures) for e, n in enumerate(lengths)]
    return write_rlds(root, name, droid_features(), eps)


# ------------------------------------------------------------------------------------------------ OXE-like
def bridge_features(h=32, w=40):
    img = F.Image(shape=(h, w, 3), dtype=np.uint8, encoding_format="jpeg")
    return F.FeaturesDict({
        "episode_metadata": F.FeaturesDict({"episode_id": F.Scalar(dtype=np.int32), "file_path": F.Text()}),
        "steps": F.Dataset({
            "action": _t((7,)), "discount": F.Scalar(dtype=np.float32), "reward": F.Scalar(dtype=np.float32),
            "is_first": F.Scalar(dtype=np.bool_), "is_last": F.Scalar(dtype=np.bool_),
            "is_terminal": F.Scalar(dtype=np.bool_), "language_instruction": F.Text(),
            "language_embedding": _t((8,)),
            "observation": F.FeaturesDict({"image_0": img, "image_1": img, "image_2": img, "image_3": img,
                                           "state": _t((7,))}),
        }),
    })


def bridge_episode(e: int, n: int, h=32, w=40) -> dict:
    rng = np.random.default_rng(100 + e)
    act = rng.uniform(-0.02, 0.02, (n, 7)).astype(np.float32)
    act[:, 6] = (np.arange(n) < n // 2).astype(np.float32)  # 1 = open
    state = rng.normal(0, 0.1, (n, 7)).astype(np.float32)
    img = [encode_jpeg(frame(e, t, h, w)) for t in range(n)]
    steps = [{"action": act[t], "discount": 1.0, "reward": 0.0, "is_first": t == 0, "is_last": t == n - 1,
              "is_terminal": t == n - 1, "language_instruction": f"bridge task {e}",
              "language_embedding": np.zeros(8, np.float32),
              "observation": {"image_0": img[t], "image_1": img[t], "image_2": img[t], "image_3": img[t],
                              "state": state[t]}} for t in range(n)]
    return {"steps": steps, "episode_metadata": {"episode_id": e, "file_path": f"bridge/{e}"}}


def fractal_features(h=32, w=40):
    return F.FeaturesDict({
        "steps": F.Dataset({
            "action": F.FeaturesDict({
                "world_vector": _t((3,)), "rotation_delta": _t((3,)), "gripper_closedness_action": _t((1,)),
                "terminate_episode": _t((3,), np.int32), "base_displacement_vector": _t((2,)),
                "base_displacement_vertical_rotation": _t((1,))}),
            "is_first": F.Scalar(dtype=np.bool_), "is_last": F.Scalar(dtype=np.bool_),
            "is_terminal": F.Scalar(dtype=np.bool_), "reward": F.Scalar(dtype=np.float32),
            "observation": F.FeaturesDict({
                "image": F.Image(shape=(h, w, 3), dtype=np.uint8, encoding_format="jpeg"),
                "natural_language_instruction": F.Text(), "natural_language_embedding": _t((8,)),
                "base_pose_tool_reached": _t((7,)), "gripper_closed": _t((1,))}),
        }),
    })


def fractal_episode(e: int, n: int, gripper: np.ndarray, h=32, w=40) -> dict:
    rng = np.random.default_rng(200 + e)
    quat = rng.normal(0, 1, (n, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    pose = np.concatenate([rng.normal(0, 0.1, (n, 3)), quat], 1).astype(np.float32)
    steps = [{"action": {"world_vector": rng.normal(0, 0.1, 3).astype(np.float32),
                         "rotation_delta": rng.normal(0, 0.1, 3).astype(np.float32),
                         "gripper_closedness_action": np.array([gripper[t]], np.float32),
                         "terminate_episode": np.array([0, 1, 0], np.int32),
                         "base_displacement_vector": np.zeros(2, np.float32),
                         "base_displacement_vertical_rotation": np.zeros(1, np.float32)},
              "is_first": t == 0, "is_last": t == n - 1, "is_terminal": t == n - 1, "reward": 0.0,
              "observation": {"image": encode_jpeg(frame(e, t, h, w)), "natural_language_instruction": "pick coke",
                              "natural_language_embedding": np.zeros(8, np.float32),
                              "base_pose_tool_reached": pose[t],
                              "gripper_closed": np.array([float(t >= n // 2)], np.float32)}} for t in range(n)]
    return {"steps": steps}


def taco_features():
    return F.FeaturesDict({
        "steps": F.Dataset({
            "action": F.FeaturesDict({"actions": _t((7,)), "rel_actions_world": _t((7,)),
                                      "rel_actions_gripper": _t((7,)), "terminate_episode": F.Scalar(dtype=np.float32)}),
            "is_first": F.Scalar(dtype=np.bool_), "is_last": F.Scalar(dtype=np.bool_),
            "is_terminal": F.Scalar(dtype=np.bool_), "reward": F.Scalar(dtype=np.float32),
            "observation": F.FeaturesDict({
                "rgb_static": F.Image(shape=(30, 40, 3), dtype=np.uint8, encoding_format="jpeg"),
                "rgb_gripper": F.Image(shape=(21, 21, 3), dtype=np.uint8, encoding_format="jpeg"),
                "robot_obs": _t((15,)), "natural_language_instruction": F.Text(),
                "natural_language_embedding": _t((8,)), "structured_language_instruction": F.Text()}),
        }),
    })


def taco_episode(e: int, n: int) -> dict:
    rng = np.random.default_rng(300 + e)
    obs = rng.normal(0, 0.1, (n, 15)).astype(np.float32)
    obs[:, 14] = np.where(np.arange(n) < 3, 1.0, -1.0)
    rel = rng.uniform(-1, 1, (n, 7)).astype(np.float32)
    rel[:, 6] = np.where(np.arange(n) < 2, 1.0, -1.0)
    steps = [{"action": {"actions": obs[t, :7], "rel_actions_world": rel[t], "rel_actions_gripper": rel[t],
                         "terminate_episode": 0.0},
              "is_first": t == 0, "is_last": t == n - 1, "is_terminal": t == n - 1, "reward": 0.0,
              "observation": {"rgb_static": encode_jpeg(frame(e, t, 30, 40)),
                              "rgb_gripper": encode_jpeg(frame(e + 1, t, 21, 21)), "robot_obs": obs[t],
                              "natural_language_instruction": "open the drawer",
                              "natural_language_embedding": np.zeros(8, np.float32),
                              "structured_language_instruction": "open_drawer"}} for t in range(n)]
    return {"steps": steps}


# ------------------------------------------------------------------------------------------------ foreign
FOREIGN_RATE_HZ = 10.0


def foreign_features(h=24, w=32):
    """A robot none of the shipped specs knows: one camera, EEF position + (w, x, y, z) quaternion, a 0/1 gripper
    (0 = open), absolute EEF target actions, the instruction in the episode metadata."""
    return F.FeaturesDict({
        "episode_metadata": F.FeaturesDict({"instruction": F.Text(), "operator": F.Text()}),
        "steps": F.Dataset({
            "observation": F.FeaturesDict({
                "front_rgb": F.Image(shape=(h, w, 3), dtype=np.uint8, encoding_format="jpeg"),
                "eef_position": _t((3,)), "eef_orientation": _t((4,)), "gripper": F.Scalar(dtype=np.float32),
                "joint_positions": _t((7,))}),
            "action": F.FeaturesDict({"target_position": _t((3,)), "target_orientation": _t((4,)),
                                      "gripper": F.Scalar(dtype=np.float32)}),
            "is_first": F.Scalar(dtype=np.bool_), "is_last": F.Scalar(dtype=np.bool_),
            "is_terminal": F.Scalar(dtype=np.bool_), "reward": F.Scalar(dtype=np.float32),
        }),
    })


def foreign_poses(e: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(n + 1, 3) positions and (n + 1, 4) (w, x, y, z) quaternions: the arm's path; the target of step t is
    pose t + 1 (plus noise in the episode), the observation of step t pose t."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(400 + e)
    t = np.arange(n + 1)[:, None]
    pos = np.array([0.45, 0.0, 0.25]) + 0.01 * e + t * rng.normal(0, 0.01, 3) + 0.002 * rng.normal(size=(n + 1, 3))
    euler = np.array([np.pi, 0.0, 0.3 * e]) + t * rng.normal(0, 0.03, 3)
    xyzw = Rotation.from_euler("xyz", euler).as_quat()
    return pos, xyzw[:, [3, 0, 1, 2]]


def foreign_episode(e: int, n: int, h=24, w=32) -> dict:
    rng = np.random.default_rng(500 + e)
    pos, quat = foreign_poses(e, n)
    target_pos = pos[1:] + rng.normal(0, 0.001, (n, 3))
    command = (np.arange(n) >= n // 2).astype(np.float32)  # open (0), then closed (1)
    observed = np.concatenate([[0.0], command[:-1]]).astype(np.float32)
    steps = [{"observation": {"front_rgb": encode_jpeg(frame(e, t, h, w)), "eef_position": pos[t].astype(np.float32),
                              "eef_orientation": quat[t].astype(np.float32), "gripper": observed[t],
                              "joint_positions": rng.normal(0, 1, 7).astype(np.float32)},
              "action": {"target_position": target_pos[t].astype(np.float32),
                         "target_orientation": quat[t + 1].astype(np.float32), "gripper": command[t]},
              "is_first": t == 0, "is_last": t == n - 1, "is_terminal": t == n - 1, "reward": float(t == n - 1)}
             for t in range(n)]
    return {"steps": steps, "episode_metadata": {"instruction": f"put block {e} in the bowl", "operator": "ana"}}


def write_foreign(root: str, lengths=(12, 10, 14, 11), name: str = "my_robot") -> str:
    return write_rlds(root, name, foreign_features(), [foreign_episode(e, n) for e, n in enumerate(lengths)])


# ------------------------------------------------------------------------------------------------ LIBERO
def write_libero_hdf5(root: str, files=("KITCHEN_SCENE3_turn_on_the_stove_and_put_the_moka_pot_on_it",
                                         "pick_up_the_ketchup_and_place_it_in_the_basket"),
                      demos: int = 2, steps: int = 8, size: int = 16) -> list[str]:
    """LIBERO demo files in the real layout (data/demo_i/obs/..., data/demo_i/actions)."""
    import h5py

    os.makedirs(root, exist_ok=True)
    paths = []
    for f_i, stem in enumerate(files):
        path = os.path.join(root, f"{stem}_demo.hdf5")
        rng = np.random.default_rng(f_i)
        with h5py.File(path, "w") as f:
            data = f.create_group("data")
            for d in range(demos):
                g = data.create_group(f"demo_{d}")
                e = 10 * f_i + d
                obs = g.create_group("obs")
                obs["agentview_rgb"] = np.stack([frame(e, t, size, size) for t in range(steps)])
                obs["eye_in_hand_rgb"] = np.stack([frame(e + 1, t, size, size) for t in range(steps)])
                obs["joint_states"] = rng.normal(0, 1, (steps, 7))
                ee = np.concatenate([rng.normal(0, 0.1, (steps, 3)), rng.uniform(-2.5, 2.5, (steps, 3))], 1)
                obs["ee_states"] = ee
                obs["gripper_states"] = np.stack([np.linspace(0.04, 0.0, steps), -np.linspace(0.04, 0.0, steps)], 1)
                act = rng.uniform(-1, 1, (steps, 7))
                act[:, 6] = np.where(np.arange(steps) < steps // 2, -1.0, 1.0)  # LIBERO: -1 open, +1 close
                g["actions"] = act
        paths.append(path)
    return paths


# ------------------------------------------------------------------------------------------------ CALVIN
def write_calvin_tree(root: str, num_frames: int = 30, lang=((2, 9), (12, 20)),
                      recordings=((0, 29),)) -> str:
    """A CALVIN split folder: episode_XXXXXXX.npz per frame, ep_start_end_ids.npy, auto_lang_ann.npy."""
    os.makedirs(os.path.join(root, "lang_annotations"), exist_ok=True)
    rng = np.random.default_rng(7)
    for i in range(num_frames):
        robot = rng.normal(0, 0.1, 15).astype(np.float32)
        robot[14] = 1.0 if i % 10 < 5 else -1.0
        rel = rng.uniform(-1, 1, 7).astype(np.float32)
        rel[6] = robot[14]
        np.savez(os.path.join(root, f"episode_{i:07d}.npz"), rgb_static=frame(0, i, 20, 20),
                 rgb_gripper=frame(1, i, 12, 12), robot_obs=robot, scene_obs=rng.normal(0, 1, 24),
                 rel_actions=rel, actions=rng.normal(0, 1, 7), depth_static=np.zeros((20, 20), np.float32))
    np.save(os.path.join(root, "ep_start_end_ids.npy"), np.array(recordings))
    ann = {"info": {"indx": list(lang), "episodes": []},
           "language": {"ann": [f"instruction {k}" for k in range(len(lang))],
                        "task": [f"task_{k}" for k in range(len(lang))], "emb": np.zeros((len(lang), 1, 4))}}
    np.save(os.path.join(root, "lang_annotations", "auto_lang_ann.npy"), ann, allow_pickle=True)
    return root
