"""CALVIN-protocol chains: fixed seeded lists, abort at the first failed subtask, metrics, the expert and
no-op policies through the same loop, JSON/plot/GIF outputs, and the CLI."""

import json

import numpy as np
import pytest

from seer_jax.envs import symbolic
from seer_jax.envs.env import get_env
from seer_jax.evaluate.chains import evaluate_chains, make_chains, summarize
from seer_jax.evaluate.policies import ExpertPolicy, NoopPolicy, Policy, load_policy


def test_chains_are_fixed_and_valid():
    a, b = make_chains(20, seed=5), make_chains(20, seed=5)
    assert a == b and a != make_chains(20, seed=6)
    for s, chain in a:
        for t in chain:
            s = symbolic.apply(s, t)
            assert s is not None


def test_chains_from_a_task_subset():
    subset = ("open_drawer", "close_drawer", "move_slider_left", "move_slider_right", "turn_on_led", "turn_off_led")
    chains = make_chains(30, seed=1, tasks=subset)
    assert all(set(c) <= set(subset) and len(set(c)) == 5 for _, c in chains)
    for s0, c in chains:  # each task valid where the previous ones leave the scene
        s = s0
        for t in c:
            s = symbolic.apply(s, t)
            assert s is not None, (s0, c)
    assert make_chains(30, seed=1) != chains
    with pytest.raises(ValueError, match="unknown playtable task"):
        make_chains(2, tasks=("open_drawer", "fly"))
    with pytest.raises(ValueError, match="do not form chains of 5"):  # three tasks cannot make five distinct
        make_chains(2, tasks=("open_drawer", "close_drawer", "turn_on_led"))


def test_summarize_counts_lengths_and_tasks():
    chains = [["a", "b", "c", "d", "e"]] * 4
    m = summarize(np.array([0, 1, 5, 3]), chains)
    assert m["avg_len"] == pytest.approx(2.25)
    assert m["success_at_length"] == {"1": 0.75, "2": 0.5, "3": 0.5, "4": 0.25, "5": 0.25}
    assert m["per_task"]["a"] == {"attempts": 4, "successes": 3, "success_rate": 0.75}
    assert m["per_task"]["b"]["attempts"] == 3 and m["per_task"]["e"]["attempts"] == 1
    lo, hi = m["avg_len_ci95"]
    assert lo < 2.25 < hi


class FirstSubtaskOnly:
    """The expert for each chain's first subtask, then nothing: every chain must stop after one."""

    needs_images = False
    needs_privileged = True

    def __init__(self, env):
        self.expert, self.noop = ExpertPolicy(env), NoopPolicy()
        self.resets = None
        self.t = 0
        self.second_start = None

    def reset(self, mask):
        mask = np.asarray(mask)
        if self.resets is None or mask.all():
            self.resets = np.zeros(len(mask), int)
            self.second_start = np.full(len(mask), -1)
            self.t = 0
        self.resets += mask
        self.second_start[mask & (self.resets == 2)] = self.t
        self.expert.reset(mask)

    def step(self, obs):
        a = self.expert.step(obs)
        still = self.noop.step(obs)
        self.t += 1
        return np.where((self.resets >= 2)[:, None], still, a)


def test_chain_aborts_at_first_failure():
    env = get_env("A")
    p = FirstSubtaskOnly(env)
    assert isinstance(p, Policy)
    m = evaluate_chains(p, "A", num_chains=4, num_envs=4, max_steps=60, seed=1, env=env, progress=False)
    done = np.array(m["completed"])
    assert set(done) <= {0, 1}
    assert (p.resets <= 2).all(), "a chain went on after a failed subtask"
    for i in np.flatnonzero(done == 1):
        # the failed second subtask ran exactly max_steps, and nothing after it
        assert m["chain_steps"][i] == p.second_start[i] + 60
    for i in np.flatnonzero(done == 0):
        assert m["chain_steps"][i] == 60
    assert m["success_at_length"]["2"] == 0.0


class DivergingEnv:
    """The playtable, except that world 1's simulation turns to NaN at its 5th step."""

    def __init__(self, env):
        self.env, self.steps = env, 0

    def __getattr__(self, name):
        return getattr(self.env, name)

    def step(self, state, actions):
        import jax.numpy as jnp

        state = self.env.step(state, actions)
        self.steps += 1
        if self.steps == 5:
            state = state.replace(data=state.data.replace(qpos=state.data.qpos.at[1, 0].set(jnp.nan)))
        return state


class FiniteOnly(NoopPolicy):
    """A no-op policy that fails, as the model's input checks do, on a non-finite observation."""

    def step(self, obs):
        assert np.isfinite(obs["state"]).all(), "the policy was given a diverged world's state"
        return super().step(obs)


def test_diverged_world_fails_its_chain_and_is_counted():
    env = DivergingEnv(get_env("A"))
    m = evaluate_chains(FiniteOnly(), "A", num_chains=3, num_envs=3, max_steps=12, env=env, progress=False)
    assert m["diverged"] == 1 and m["diverged_chains"] == [1]
    # the diverged chain stops there; the others run their full subtask
    assert m["chain_steps"] == [12, 5, 12] and m["completed"] == [0, 0, 0]


def test_noop_is_the_floor(tmp_path):
    env = get_env("A")
    m = evaluate_chains(NoopPolicy(), "A", num_chains=4, num_envs=4, max_steps=30, env=env, progress=False,
                        json_path=str(tmp_path / "m.json"))
    assert m["avg_len"] == 0.0 and m["chain_steps"] == [30, 30, 30, 30]
    assert json.loads((tmp_path / "m.json").read_text())["avg_len"] == 0.0


def test_expert_completes_chains_with_outputs(tmp_path):
    env = get_env("A")
    m = evaluate_chains(ExpertPolicy(env), "A", num_chains=4, num_envs=4, seed=2, env=env, progress=False,
                        out_dir=tmp_path, num_gifs=1, image_size=32, render_backend="mujoco")
    # The expert reaches Avg. Len 4.36 over 64 chains (docs/playtable.md); 4 chains vary, noop gives 0.
    assert m["avg_len"] >= 2.5 and m["success_at_length"]["1"] >= 0.75, m["completed"]
    assert (tmp_path / "metrics.json").exists() and (tmp_path / "chains.png").stat().st_size > 1000
    assert len(m["gifs"]) == 1 and (tmp_path / m["gifs"][0].split("/")[-1]).exists()


def test_variant_mismatch_and_missing_policy_are_clear():
    with pytest.raises(ValueError, match="variant"):
        evaluate_chains(NoopPolicy(), "D", num_chains=1, num_envs=1, env=get_env("A"), progress=False)
    with pytest.raises(RuntimeError):
        load_policy("/nonexistent/checkpoint", num_worlds=1)


def test_cli_eval_sim_noop(tmp_path, capsys):
    from seer_jax.cli import main

    path = tmp_path / "noop.json"
    rc = main(["eval", "sim", "--policy", "noop", "--variant", "A", "--chains", "4", "--num-envs", "4",
               "--max-steps", "5", "--json", str(path)])
    assert rc == 0
    m = json.loads(path.read_text())
    assert m["avg_len"] == 0.0 and m["num_chains"] == 4 and m["policy"] == "NoopPolicy"
    assert '"avg_len": 0.0' in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["eval", "sim", "--variant", "A"])  # neither --checkpoint nor --policy
