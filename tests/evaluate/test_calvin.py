"""The CALVIN chain logic against a fake calvin_env with the same API (env, oracle, annotations)."""

import argparse
import json

import numpy as np
import pytest

from seer_jax.evaluate import calvin


class FakeEnv:
    """calvin_env's surface: reset(robot_obs=, scene_obs=), get_obs, get_info, step -> 4-tuple.

    `plan[(chain_id, subtask)]` is the step (1-based, counted from the subtask's start) at which the
    subtask's effect appears in the info while it is the one attempted, or None (never). The chain id
    comes from scene_obs; the attempted subtask is told by the test policy (`mark_start`)."""

    def __init__(self, plan):
        self.plan, self.resets, self.steps, self.chain = plan, [], 0, None
        self.step_actions = []

    def reset(self, robot_obs=None, scene_obs=None):
        self.resets.append((self.steps, int(scene_obs[0])))
        self.chain, self.done_tasks, self.clock = int(scene_obs[0]), set(), 0

    def _obs(self):
        robot = np.arange(15, dtype=np.float64) / 10.0
        return {"rgb_obs": {"rgb_static": np.full((200, 200, 3), self.clock % 255, np.uint8),
                            "rgb_gripper": np.zeros((84, 84, 3), np.uint8)}, "robot_obs": robot}

    def get_obs(self):
        return self._obs()

    def get_info(self):
        return {"done": frozenset(self.done_tasks), "clock": self.clock}

    def step(self, action):
        self.steps += 1
        self.clock += 1
        self.step_actions.append(np.asarray(action))
        at = self.plan.get((self.chain, self.attempted))
        if at is not None and self.clock - self.start_clock == at:
            self.done_tasks.add(self.attempted)
        return self._obs(), 0.0, False, self.get_info()

    def mark_start(self, task):
        self.start_clock, self.attempted = self.clock, task


class FakeOracle:
    """get_task_info_for_set(start_info, end_info, task_filter): tasks newly done since start_info."""

    def __init__(self, env):
        self.env = env

    def get_task_info_for_set(self, start_info, end_info, task_filter):
        return (set(end_info["done"]) - set(start_info["done"])) & set(task_filter)


class RecordingPolicy:
    def __init__(self, env):
        self.env, self.resets, self.instructions, self.states = env, 0, [], []

    def reset(self, done_mask):
        assert np.asarray(done_mask).shape == (1,) and done_mask[0]
        self.resets += 1
        self.pending = True


    def step(self, obs):
        assert obs["rgb_static"].shape == (1, 200, 200, 3) and obs["rgb_gripper"].shape == (1, 84, 84, 3)
        if self.pending:  # the first step of a subtask: tell the fake env which one it is
            self.env.mark_start(next(t for t in TASKS if ANNOTATIONS[t][0] == obs["instruction"][0]))
            self.pending = False
        self.instructions.append(obs["instruction"][0])
        self.states.append(obs["state"][0])
        return np.array([[0.1, 0, 0, 0, 0, 0, -1.0]], np.float32)


TASKS = ["open_drawer", "lift_red_block_table", "push_into_drawer", "turn_on_led", "move_slider_left"]
ANNOTATIONS = {t: [f"please {t.replace('_', ' ')}", "other phrasing"] for t in TASKS}


def env_state(initial_state):
    return np.zeros(15), np.array([initial_state["chain"]], np.float64)


def run(plan, sequences, max_steps=360):
    env = FakeEnv(plan)
    policy = RecordingPolicy(env)
    m = calvin.evaluate_calvin(policy, env, FakeOracle(env), ANNOTATIONS, env_state, sequences,
                               max_steps=max_steps, progress=False)
    return m, env, policy


def test_chain_aborts_on_first_failure_without_env_reset_and_resets_history_per_subtask():
    # chain 0: subtasks 0, 1 succeed (after 3 and 7 steps), subtask 2 never does -> 2 completed
    plan = {(0, TASKS[0]): 3, (0, TASKS[1]): 7, (0, TASKS[2]): None, (0, TASKS[3]): 1, (0, TASKS[4]): 1}
    m, env, policy = run(plan, [({"chain": 0}, TASKS)], max_steps=20)
    assert m["chains"][0]["completed"] == 2
    assert env.resets == [(0, 0)]  # one env reset, before the first step of the chain
    assert policy.resets == 3  # a new policy episode per attempted subtask, none after the failure
    assert env.steps == 3 + 7 + 20  # success stops a subtask at once; the failed one used all its steps
    assert policy.instructions[:3] == [ANNOTATIONS[TASKS[0]][0]] * 3
    assert policy.instructions[3] == ANNOTATIONS[TASKS[1]][0] and policy.instructions[-1] == ANNOTATIONS[TASKS[2]][0]
    np.testing.assert_allclose(policy.states[0], np.r_[np.arange(6) / 10.0, 1.4], rtol=1e-6)
    np.testing.assert_array_equal(env.step_actions[0], np.array([0.1, 0, 0, 0, 0, 0, -1.0], np.float16))


def test_avg_len_and_success_per_length_on_known_outcomes():
    completed = [5, 0, 3, 1]
    plan = {}
    for c, k in enumerate(completed):
        for i, t in enumerate(TASKS):
            plan[(c, t)] = 2 if i < k else None
    m, env, _ = run(plan, [({"chain": c}, TASKS) for c in range(len(completed))], max_steps=4)
    assert [r["completed"] for r in m["chains"]] == completed
    assert m["avg_len"] == pytest.approx(np.mean(completed))
    assert m["success_at_length"] == {"1": 0.75, "2": 0.5, "3": 0.5, "4": 0.25, "5": 0.25}
    assert [r[1] for r in env.resets] == [0, 1, 2, 3]
    lo, hi = m["avg_len_ci95"]
    assert lo < m["avg_len"] < hi


def test_subtask_succeeds_on_the_last_allowed_step_but_not_after():
    m, _, _ = run({(0, TASKS[0]): 5}, [({"chain": 0}, TASKS[:1])], max_steps=5)
    assert m["chains"][0]["completed"] == 1
    m, _, _ = run({(0, TASKS[0]): 6}, [({"chain": 0}, TASKS[:1])], max_steps=5)
    assert m["chains"][0]["completed"] == 0


def test_json_output(tmp_path):
    path = tmp_path / "m" / "calvin.json"
    env = FakeEnv({(0, TASKS[0]): 1})
    calvin.evaluate_calvin(RecordingPolicy(env), env, FakeOracle(env), ANNOTATIONS, env_state,
                           [({"chain": 0}, TASKS[:2])], max_steps=3, json_path=str(path), progress=False)
    assert json.loads(path.read_text())["chains"] == [{"subtasks": TASKS[:2], "completed": 1}]


def test_cli_reports_missing_calvin_clearly(tmp_path, monkeypatch):
    import builtins

    real_import = builtins.__import__

    def no_calvin(name, *a, **k):
        if name.startswith(("calvin_env", "calvin_agent")):
            raise ImportError(f"No module named {name!r}")
        return real_import(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_calvin)
    parser = argparse.ArgumentParser()
    calvin.add_parser(parser.add_subparsers())
    args = parser.parse_args(["calvin", "--checkpoint", str(tmp_path), "--calvin-root", str(tmp_path),
                              "--chains", "1000", "--max-steps", "360"])  # flags given: no config is read
    with pytest.raises(SystemExit, match="calvin_env and calvin_agent"):
        args.func(args)
