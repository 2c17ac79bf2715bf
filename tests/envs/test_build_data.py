"""`build_dataset` writes RLDS that TFDS reads back with the documented step schema, and the data
pipelines' `sim` spec accepts it: the home-start demonstrations and play (the default mode), and the
chained play's hindsight-labelled windows, read through the training loader."""

import json

import numpy as np
import pytest

from seer_jax.envs.build_data import build_dataset
from seer_jax.envs.tasks import PARAPHRASES


def test_build_small_dataset(tmp_path):
    r = build_dataset(tmp_path, ["B"], episodes_per_task=1, play_episodes=2, image_size=32, seed=3, num_envs=4,
                      play_steps=12, tasks=["turn_on_led", "open_drawer"], render_backend="auto",
                      progress=False)
    assert r["demos"]["succeeded"] == 2
    assert r["worlds"] == 2  # 2 demonstrations (and 2 play episodes) per variant: no idle worlds of the 4
    assert r["mode"] == "demos" and "chained_dir" not in r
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


def test_bad_modes_are_refused(tmp_path):
    with pytest.raises(ValueError, match="mode must be one of"):
        build_dataset(tmp_path, ["A"], mode="chain")
    with pytest.raises(ValueError, match="chain_episodes must be >= 1"):
        build_dataset(tmp_path, ["A"], mode="chained", chain_episodes=0)
    with pytest.raises(ValueError, match="chain_length"):
        build_dataset(tmp_path, ["A"], mode="both", chain_length=0)


@pytest.mark.slow
def test_chained_windows_read_back_through_the_loader(tmp_path):
    """LED chains (on, off, on, ...): every written window carries one paraphrase of the task whose detector
    fired at its end, the windows of a chain follow each other, and the loader serves those instructions."""
    tasks = ["turn_on_led", "turn_off_led"]
    r = build_dataset(tmp_path, ["A"], image_size=32, seed=1, num_envs=2, tasks=tasks, render_backend="auto",
                      progress=False, mode="chained", chain_episodes=2, chain_length=3)
    c = r["chained"]
    assert "demos_dir" not in r and c["chains"] == 2 and c["chain_length"] == 3
    assert json.loads((tmp_path / "build_sim.json").read_text())["chained"] == c
    from data_pipelines.tf_setup import tfds

    eps = list(tfds.builder_from_directory(r["chained_dir"]).as_dataset(split="train"))
    assert len(eps) == c["windows"] >= 4
    by_chain: dict = {}
    for ep in eps:
        meta = {k: v.numpy() for k, v in ep["episode_metadata"].items()}
        task = meta["task"].decode()
        steps = list(ep["steps"])
        texts = {s["language_instruction"].numpy().decode() for s in steps}
        assert len(texts) == 1 and texts.pop() in PARAPHRASES[task]
        assert task in meta["fired"].decode().split(",")
        assert steps[0]["is_first"] and steps[-1]["is_last"] and steps[-1]["is_terminal"]
        led = np.array([s["observation"]["scene_obs"].numpy()[5] for s in steps])
        assert (led == (task == "turn_off_led")).all()  # the LED flips only with the last step's action
        by_chain.setdefault(int(meta["chain"]), []).append((int(meta["start_step"]), len(steps), task))
    for windows in by_chain.values():
        windows.sort()
        for (s0, n0, t0), (s1, _, t1) in zip(windows, windows[1:]):
            assert s1 >= s0 + n0 and t1 != t0  # on and off alternate along the play
    from data_pipelines.loader import make_iterator
    from seer_jax.config import get_preset, override
    from seer_jax.data_specs import loader_spec

    cfg = override(get_preset("tiny"), [f"data.datasets={r['chained_dir']}", "model.image_size=32"])
    it = make_iterator(loader_spec(cfg), batch_size=8, process_index=0, process_count=1, seed=0)
    try:
        seen = set(np.concatenate([next(it)["instruction"] for _ in range(3)]))
    finally:
        it.close()
    assert seen and seen <= set(PARAPHRASES["turn_on_led"]) | set(PARAPHRASES["turn_off_led"])


def test_variants_are_built_one_at_a_time(tmp_path, monkeypatch):
    """Each variant's builder (environment, expert, renderer and their compiled code) is made when its turn
    comes and released before the next one is made, in every mode; play skips variants with no episodes."""
    import gc
    import weakref

    from seer_jax.envs import build_data
    from seer_jax.envs.synthetic import synthetic_episode

    alive, events = weakref.WeakSet(), []

    class Builder:
        def __init__(self, variant, image_size, num_envs, render_backend, expert):
            gc.collect()
            events.append(("made", variant, len(alive)))
            self.variant, self.size = variant, image_size
            alive.add(self)

        def _episodes(self, n, first_id):
            for i in range(n):
                ep = synthetic_episode(first_id + i, 3, self.size, scene_dim=build_data.SCENE_OBS_DIM)
                ep["episode_metadata"].update(task="turn_on_led", variant=self.variant)
                yield ep

        def demos(self, tasks, seed, first_id, stats, bar):
            return self._episodes(len(tasks), first_id)

        def play(self, episodes, steps, seed, first_id, bar):
            return self._episodes(episodes, first_id)

    monkeypatch.setattr(build_data, "_Builder", Builder)
    monkeypatch.setattr(build_data, "_release", lambda: events.append(("released",)))
    r = build_dataset(tmp_path, ["A", "B", "C"], episodes_per_task=1, play_episodes=2, image_size=32,
                      tasks=["turn_on_led"], progress=False)
    made = [e for e in events if e[0] == "made"]
    assert [v for _, v, _ in made] == ["A", "B", "C", "A", "B"]  # demos, then play (C has no play episode)
    assert all(n == 0 for _, _, n in made)  # no other builder alive when one is made
    assert [e[0] for e in events] == ["made", "released"] * 5
    assert r["renderer"] == build_data.select_backend("auto")
