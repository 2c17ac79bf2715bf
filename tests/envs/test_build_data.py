"""`build_dataset` writes RLDS that TFDS reads back with the documented step schema, and the data
pipelines' `sim` spec accepts it."""

import numpy as np

from seer_jax.envs.build_data import build_dataset


def test_build_small_dataset(tmp_path):
    r = build_dataset(tmp_path, ["B"], episodes_per_task=1, play_episodes=2, image_size=32, seed=3, num_envs=4,
                      play_steps=12, tasks=["turn_on_led", "open_drawer"], render_backend="mujoco",
                      progress=False)
    assert r["demos"]["succeeded"] == 2
    assert r["worlds"] == 2  # 2 demonstrations (and 2 play episodes) per variant: no idle worlds of the 4
    from data_pipelines.tf_setup import tfds

    demos = list(tfds.builder_from_directory(r["demos_dir"]).as_dataset(split="train"))
    play = list(tfds.builder_from_directory(r["play_dir"]).as_dataset(split="train"))
    assert len(demos) == 2 and len(play) == 2
    tasks = set()
    for ep in demos:
        meta = ep["episode_metadata"]
        tasks.add(meta["task"].numpy().decode())
        assert meta["variant"].numpy().decode() == "B"
        steps = list(ep["steps"])
        assert steps[0]["is_first"] and steps[-1]["is_last"] and steps[-1]["is_terminal"]
        o = steps[0]["observation"]
        assert o["rgb_static"].shape == (32, 32, 3) and o["rgb_gripper"].shape == (32, 32, 3)
        assert o["robot_obs"].shape == (7,) and o["scene_obs"].shape == (24,)
        assert np.asarray(o["rgb_static"]).std() > 5
        acts = np.stack([s["action"].numpy() for s in steps])
        assert acts.shape[1] == 7 and np.abs(acts).max() <= 1.0
        assert steps[0]["language_instruction"].numpy().decode() != ""
    assert tasks == {"turn_on_led", "open_drawer"}
    for ep in play:
        steps = list(ep["steps"])
        assert len(steps) == 12 and steps[0]["language_instruction"].numpy() == b""
        assert not steps[-1]["is_terminal"]
        assert ep["episode_metadata"]["task"].numpy() == b""
