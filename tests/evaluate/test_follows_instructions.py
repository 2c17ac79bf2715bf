"""Closed loop on the CPU: a small Seer trained on the 8 articulated-object tasks does what it is asked.

The chains ask for the drawer, sliding door, switch and button tasks, whichever the state allows; the
asked-vs-done table counts, for every attempt, the task whose detector fired. A policy that reads its
instruction does the asked task more often than another (with the `small` text tower frozen at random
init, as before `train.train_encoders`, it did one task whatever it was asked).
"""

import pytest

from seer_jax.config import get_preset, override
from seer_jax.envs.build_data import build_dataset
from seer_jax.evaluate.chains import NOTHING, evaluate_chains
from seer_jax.policy import Policy
from seer_jax.train.loop import train

TASKS = ("open_drawer", "close_drawer", "move_slider_left", "move_slider_right", "turn_on_lightbulb",
         "turn_off_lightbulb", "turn_on_led", "turn_off_led")


@pytest.mark.slow
def test_trained_policy_does_the_task_it_is_asked(tmp_path):
    data = build_dataset(tmp_path / "data", variants=("A",), episodes_per_task=16, image_size=32, seed=0,
                         num_envs=32, tasks=list(TASKS), progress=False)
    cfg = override(get_preset("small"), [
        f"data.datasets={data['demos_dir']}", "model.image_size=32", "data.rgb_pad=2", "data.gripper_pad=1",
        "train.total_steps=400", "train.warmup_steps=20", "train.batch_size=16", "train.checkpoint_every=400",
        "train.log_every=50"])
    train(cfg, tmp_path / "run", progress=False, tensorboard=False)
    policy = Policy.from_checkpoint(tmp_path / "run", num_worlds=16)
    m = evaluate_chains(policy, "A", num_chains=32, num_envs=16, max_steps=120, seed=1, image_size=32,
                        tasks=TASKS, progress=False)
    t = m["asked_vs_done"]
    rows = {a: dict(zip(t["done"], counts)) for a, counts in zip(t["asked"], t["counts"])}
    asked = sum(r.get(a, 0) for a, r in rows.items())
    other = sum(n for a, r in rows.items() for d, n in r.items() if d not in (a, NOTHING))
    assert asked > other and asked >= 8, rows
