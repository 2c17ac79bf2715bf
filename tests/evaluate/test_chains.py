"""CALVIN-protocol chains: fixed seeded lists, abort at the first failed subtask, metrics, the expert and
no-op policies through the same loop, JSON/plot/GIF outputs, and the CLI."""

import json

import numpy as np
import pytest

from seer_jax.envs import symbolic
from seer_jax.envs.env import get_env
from seer_jax.envs.tasks import TASKS
from seer_jax.evaluate.chains import NOTHING, AttemptOutcomes, evaluate_chains, make_chains, summarize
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
    # success at k given k - 1: 3 of 4 reach 1, 2 of those 3 reach 2, both reach 3, 1 of 2 reaches 4 and 5
    assert m["success_given_previous"] == {"1": 0.75, "2": pytest.approx(2 / 3), "3": 1.0, "4": 0.5, "5": 1.0}
    none_past_one = summarize(np.array([0, 1]), chains[:2])["success_given_previous"]
    assert none_past_one["2"] == 0.0 and none_past_one["3"] is None  # no chain reached 2


def test_avg_len_interval_lies_in_0_to_5():
    chains = [["a", "b", "c", "d", "e"]] * 4
    lo, hi = summarize(np.array([5, 5, 5, 4]), chains)["avg_len_ci95"]  # 4.75 +- 0.49 unclamped
    assert hi == 5.0 and 4.2 < lo < 4.3
    lo, hi = summarize(np.array([0, 0, 0, 1]), chains)["avg_len_ci95"]  # 0.25 +- 0.49 unclamped
    assert lo == 0.0 and 0.7 < hi < 0.8


def _ids(*names):
    return np.array([TASKS.index(n) for n in names])


def _fired(n, **worlds):
    """(n, len(TASKS)) detectors: world i fires the tasks named in worlds[f"w{i}"]."""
    f = np.zeros((n, len(TASKS)), bool)
    for key, names in worlds.items():
        for name in names:
            f[int(key[1:]), TASKS.index(name)] = True
    return f


def test_attempt_outcomes_from_detectors():
    asked = _ids("open_drawer", "turn_on_led", "move_slider_left")
    out = AttemptOutcomes(3)
    active = np.ones(3, bool)
    # step 1: world 1 turns the lightbulb on instead; world 2 opens the drawer, then also its own task at step 2
    ok = out.observe(_fired(3, w1=["turn_on_lightbulb"], w2=["open_drawer"]), asked, active)
    assert ok.tolist() == [False, False, False]
    # step 2: world 0 succeeds; world 1 fires close_drawer too (the first other task is kept); world 2 succeeds
    ok = out.observe(_fired(3, w0=["open_drawer"], w1=["close_drawer"], w2=["move_slider_left"]), asked, active)
    assert ok.tolist() == [True, False, True]
    assert out.end(np.array([True, True, True]), ok, asked) == ["open_drawer", "turn_on_lightbulb",
                                                                 "move_slider_left"]
    # records are cleared at the end of an attempt; an inactive world's detectors are ignored
    ok = out.observe(_fired(3, w0=["close_drawer"], w1=["open_drawer"]), asked, np.array([True, False, True]))
    assert out.end(np.ones(3, bool), ok, asked) == ["close_drawer", NOTHING, NOTHING]


def test_asked_vs_done_table():
    chains = [["open_drawer", "turn_on_led", "close_drawer"], ["turn_on_led", "open_drawer", "close_drawer"],
              ["open_drawer", "close_drawer", "turn_on_led"]]
    done = [["open_drawer", "turn_on_lightbulb"], [NOTHING], ["open_drawer", "close_drawer", "turn_on_led"]]
    m = summarize(np.array([1, 0, 3]), chains, length=3, done=done)
    t = m["asked_vs_done"]
    assert t["asked"] == ["open_drawer", "close_drawer", "turn_on_led"]  # playtable task order
    assert t["done"] == ["open_drawer", "close_drawer", "turn_on_led", "turn_on_lightbulb", NOTHING]
    assert t["counts"] == [[2, 0, 0, 0, 0],   # open_drawer asked twice, done twice
                           [0, 1, 0, 0, 0],
                           [0, 0, 1, 1, 1]]  # turn_on_led: once done, once the lightbulb instead, once nothing
    assert (t["attempts"], t["other_task"], t["nothing"]) == (6, 1, 1)
    with pytest.raises(ValueError, match="do not match"):  # a success that is not the asked task
        summarize(np.array([1, 0, 3]), chains, length=3, done=[["close_drawer", NOTHING]] + done[1:])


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
    for c, rec in zip(done, m["chains"]):  # one outcome per attempted subtask, the asked task when it succeeded
        assert len(rec["done"]) == c + 1 and rec["done"][:c] == rec["tasks"][:c]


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
                        json_path=str(tmp_path / "m.json"), out_dir=tmp_path, num_gifs=0)
    assert m["avg_len"] == 0.0 and m["chain_steps"] == [30, 30, 30, 30]
    assert json.loads((tmp_path / "m.json").read_text())["avg_len"] == 0.0
    t = m["asked_vs_done"]  # no detector fires for a policy that does nothing
    assert t["attempts"] == 4 and t["nothing"] == 4 and t["other_task"] == 0
    assert (tmp_path / "chains.png").stat().st_size > 1000 and (tmp_path / "asked_vs_done.png").stat().st_size > 1000


def test_expert_completes_chains_with_outputs(tmp_path):
    env = get_env("A")
    m = evaluate_chains(ExpertPolicy(env), "A", num_chains=4, num_envs=4, seed=2, env=env, progress=False,
                        out_dir=tmp_path, num_gifs=1, image_size=32, render_backend="auto")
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
    rc = main(["eval", "sim", "--policy", "noop", "--variants", "A,B", "--chains", "4", "--num-envs", "4",
               "--max-steps", "5", "--json", str(path)])
    assert rc == 0
    m = json.loads(path.read_text())
    assert m["avg_len"] == 0.0 and m["num_chains"] == 4 and m["policy"] == "NoopPolicy" and m["variant"] == "A"
    assert list(m["other_variants"]) == ["B"] and m["other_variants"]["B"]["variant"] == "B"
    assert m["asked_vs_done"]["nothing"] == 4 and m["settings"]["source"]["variants"] == "--variants"
    out = capsys.readouterr().out
    assert '"avg_len": 0.0' in out and "success at k given k - 1" in out and "variant B: Avg. Len 0.000" in out
    with pytest.raises(SystemExit):
        main(["eval", "sim", "--variant", "A"])  # neither --checkpoint nor --policy
    with pytest.raises(SystemExit, match="unknown playtable variant .E.; expected one of"):
        main(["eval", "sim", "--policy", "noop", "--variants", "A,E"])


EIGHT = ["open_drawer", "close_drawer", "move_slider_left", "move_slider_right", "turn_on_lightbulb",
         "turn_off_lightbulb", "turn_on_led", "turn_off_led"]


@pytest.fixture(scope="module")
def small_checkpoint(tmp_path_factory):
    """A `tiny` checkpoint at 32 px whose data metadata names a build-sim data set of 8 tasks on B, A, C."""
    import jax

    from seer_jax.checkpoint import save_checkpoint
    from seer_jax.config import get_preset
    from seer_jax.model.seer import param_shapes

    root = tmp_path_factory.mktemp("ckpt")
    builder = root / "data" / "playtable_demos" / "1.0.0"
    builder.mkdir(parents=True)
    (root / "data" / "build_sim.json").write_text(json.dumps({"variants": ["B", "A", "C"], "tasks": EIGHT,
                                                              "image_size": 32}))
    cfg = get_preset("tiny")
    assert cfg.model.image_size == 32
    meta = {"datasets": [{"name": "playtable_demos", "builder_dir": str(builder), "split": "train", "stats": None,
                          "normalization": {"mode": "none", "fixed_scale": [1.0] * 6, "action_stats": {}}}]}
    rng = np.random.default_rng(0)  # random weights of the tiny shapes (nothing compiled)
    params = jax.tree.map(lambda x: rng.standard_normal(x.shape).astype(x.dtype), param_shapes(cfg.model))
    save_checkpoint(root / "run", 3, params, cfg, norm_stats=meta)
    return root


def _sim_args(*argv):
    import argparse

    from seer_jax.evaluate import cli

    parser = argparse.ArgumentParser()
    cli.register(parser.add_subparsers(), "eval", "")
    return parser.parse_args(["eval", "sim", *argv])


def test_eval_sim_defaults_come_from_the_checkpoint(small_checkpoint):
    from seer_jax.evaluate.cli import sim_settings

    s = sim_settings(_sim_args("--checkpoint", str(small_checkpoint / "run")))
    assert s["image_size"] == 32 and s["tasks"] == EIGHT and s["variants"] == ["D", "B"]
    assert s["trained_on"] == ["B", "A", "C"] and "build_sim.json" in s["source"]["tasks"]
    s = sim_settings(_sim_args("--checkpoint", str(small_checkpoint / "run"), "--image-size", "64", "--tasks", "all",
                               "--variant", "C"))  # explicit flags win
    assert s["image_size"] == 64 and s["tasks"] is None and s["variants"] == ["C"]
    builtin = sim_settings(_sim_args("--policy", "noop"))
    assert builtin["image_size"] == 128 and builtin["tasks"] is None and builtin["variants"] == ["D"]
    with pytest.raises(SystemExit, match="does not exist"):
        sim_settings(_sim_args("--checkpoint", str(small_checkpoint / "nowhere")))


def test_eval_sim_takes_its_protocol_from_the_checkpoints_eval_section(small_checkpoint):
    import jax

    from seer_jax.checkpoint import save_checkpoint
    from seer_jax.config import get_preset, override
    from seer_jax.evaluate.cli import sim_settings
    from seer_jax.model.seer import param_shapes

    cfg = override(get_preset("tiny"), ["eval.variant=C", "eval.chains=7", "eval.max_steps=90"])
    builder = small_checkpoint / "data" / "playtable_demos" / "1.0.0"
    meta = {"datasets": [{"name": "playtable_demos", "builder_dir": str(builder), "split": "train", "stats": None,
                          "normalization": {"mode": "none", "fixed_scale": [1.0] * 6, "action_stats": {}}}]}
    params = jax.tree.map(lambda x: np.zeros(x.shape, x.dtype), param_shapes(cfg.model))
    save_checkpoint(small_checkpoint / "protocol", 1, params, cfg, norm_stats=meta)
    s = sim_settings(_sim_args("--checkpoint", str(small_checkpoint / "protocol")))
    assert s["variants"] == ["C", "B"] and (s["chains"], s["num_envs"], s["max_steps"]) == (7, 256, 90)
    assert s["source"]["chains"] == "the checkpoint's eval.chains"
    assert s["source"]["variants"].startswith("the checkpoint's eval.variant and the first training variant")
    s = sim_settings(_sim_args("--checkpoint", str(small_checkpoint / "protocol"), "--chains", "2", "--variant", "A"))
    assert s["variants"] == ["A"] and s["chains"] == 2 and s["source"]["chains"] == "--chains"
    builtin = sim_settings(_sim_args("--policy", "noop"))
    assert (builtin["chains"], builtin["num_envs"], builtin["max_steps"]) == (1000, 256, 360)


def test_each_eval_command_reads_only_its_own_suites_eval_section():
    import argparse

    from seer_jax.config import EvalConfig, get_preset, override
    from seer_jax.evaluate.settings import eval_settings
    from seer_jax.evaluate.libero import SUITES

    def libero(cfg, **flags):
        args = argparse.Namespace(checkpoint="ckpt", export=False, **{"suite": None, "max_steps": None, **flags})
        return eval_settings(args, "eval libero", SUITES, EvalConfig(suite="libero_10", max_steps=600),
                             {"suite": "--suite", "max_steps": "--max-steps"}, cfg)

    own = override(get_preset("libero_pretrain"), ["eval.max_steps=500"])
    assert libero(own) == ({"suite": "libero_90", "max_steps": 500},
                           {"suite": "the checkpoint's eval.suite", "max_steps": "the checkpoint's eval.max_steps"})
    values, source = libero(get_preset("tiny"))  # a playtable run: LIBERO's protocol, not its 360 steps
    assert values == {"suite": "libero_10", "max_steps": 600}
    assert source["max_steps"] == "the default (the checkpoint's eval.suite is 'playtable')"
    assert libero(own, max_steps=9)[0]["max_steps"] == 9
    calvin = override(get_preset("calvin_finetune"), ["eval.chains=10"])
    args = argparse.Namespace(checkpoint="ckpt", export=False, chains=None, max_steps=None)
    flags = {"chains": "--chains", "max_steps": "--max-steps"}
    assert eval_settings(args, "eval calvin", ("calvin",), EvalConfig(suite="calvin"), flags, calvin)[0] == {
        "chains": 10, "max_steps": 360}
    assert eval_settings(args, "eval sim", ("playtable",), EvalConfig(), flags, calvin)[0] == {
        "chains": 1000, "max_steps": 360}


def test_eval_sim_defaults_without_build_metadata(small_checkpoint, tmp_path):
    import shutil

    from seer_jax.evaluate.cli import sim_settings

    moved = tmp_path / "run"
    shutil.copytree(small_checkpoint / "run", moved)
    (small_checkpoint / "data" / "build_sim.json").rename(tmp_path / "away.json")
    try:
        s = sim_settings(_sim_args("--checkpoint", str(moved)))
    finally:
        (tmp_path / "away.json").rename(small_checkpoint / "data" / "build_sim.json")
    assert s["image_size"] == 32 and s["tasks"] is None and s["variants"] == ["D"]
    assert "no build_sim.json" in s["source"]["tasks"] and "pass --tasks" in s["source"]["tasks"]


def test_cli_eval_sim_runs_the_checkpoint_on_its_defaults(small_checkpoint, tmp_path, monkeypatch, capsys):
    """The CLI hands the checkpoint's defaults to the evaluation, D first and then the training variant."""
    from seer_jax.cli import main
    from seer_jax.evaluate import chains

    calls = []

    def fake_evaluate(policy, variant, num_chains, num_envs, **kw):
        calls.append({"variant": variant, "policy": type(policy).__name__, **kw})
        done = np.zeros(num_chains, np.int64)
        tasks = [c for _, c in make_chains(num_chains, kw["seed"], tasks=kw["tasks"])]
        return {**summarize(done, tasks, done=[[NOTHING]] * num_chains), "variant": variant, "policy": "Seer",
                "wall_s": 0.0, "diverged": 0}

    monkeypatch.setattr(chains, "evaluate_chains", fake_evaluate)
    path = tmp_path / "m.json"
    assert main(["eval", "sim", "--checkpoint", str(small_checkpoint / "run"), "--chains", "3", "--num-envs", "3",
                 "--json", str(path)]) == 0
    assert [c["variant"] for c in calls] == ["D", "B"]
    assert all(c["image_size"] == 32 and c["tasks"] == EIGHT and c["policy"] == "Policy" for c in calls)
    m = json.loads(path.read_text())
    assert m["variant"] == "D" and list(m["other_variants"]) == ["B"]
    assert "image_size 32 from the checkpoint's model.image_size" in capsys.readouterr().out
