"""`seer-jax eval calvin`: the 1000-chain CALVIN ABC->D protocol (reference section 6.2) on calvin_env.

Protocol: for each chain (an initial scene condition + 5 subtasks) the env is reset once to the chain's
scene state; the subtasks then run back to back with no env reset. Each subtask starts a new policy episode
(history reset), uses the first validation annotation of the subtask as instruction, and has at most 360
control steps; the task oracle compares the env info at the start of the subtask with the current one, and
the subtask succeeds as soon as the oracle reports it. The first failure ends the chain. The executed
action is the policy's (first chunk action, no temporal ensembling: the checkpoint's policy is built with
`temporal_ensembling=False`), cast to float16 as the reference does. Metrics: success at chain length
1..5 and Avg. Len with a 95 % CI (`seer_jax.evaluate.chains.summarize`).

The CALVIN API surface this module relies on (CALVIN's `calvin_env` and `calvin_agent` packages):

* `calvin_env.envs.play_table_env.get_env(Path(root) / "validation", show_gui=False) -> env` with
  `env.reset(robot_obs=..., scene_obs=...)`, `env.get_obs()`, `env.get_info()`,
  `env.step(action (7,)) -> (obs, reward, done, info)`; obs = {"rgb_obs": {"rgb_static": (200, 200, 3)
  uint8, "rgb_gripper": (84, 84, 3) uint8}, "robot_obs": (15,)}; a 7-D action is relative
  (xyz, Euler xyz, gripper +1 open / -1 close).
* `calvin_agent.evaluation.utils.get_env_state_for_initial_condition(initial_state) -> (robot_obs, scene_obs)`.
* `calvin_agent.evaluation.multistep_sequences.get_sequences(n) -> [(initial_state, (subtask, ...)), ...]`
  (the same fixed list as the reference's `eval_sequences.json`, which `--sequences` can read instead).
* the task oracle: `hydra.utils.instantiate(OmegaConf.load(<conf>/callbacks/rollout/tasks/new_playtable_tasks.yaml))`
  with `get_task_info_for_set(start_info, current_info, {subtask}) -> set of completed subtasks`;
  the annotations `OmegaConf.load(<conf>/annotations/new_playtable_validation.yaml)[subtask][0]`, where
  `<conf>` is calvin_models/conf (found next to the installed `calvin_agent`, or `--calvin-conf`).

Policy state: `robot_obs[:6]` (TCP xyz + Euler xyz) + `robot_obs[14]` (last gripper action, +1 open /
-1 close); CALVIN's gripper convention is ours, so actions go to the env unchanged.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np

MAX_STEPS = 360
CHAIN_LENGTH = 5


class CalvinUnavailable(RuntimeError):
    """calvin_env / calvin_agent (and their hydra + omegaconf) are not importable."""


def calvin_observation(obs: Mapping[str, Any], instruction: str) -> dict:
    """A calvin_env observation -> the policy's batch-of-one observation."""
    robot = np.asarray(obs["robot_obs"], np.float32)
    if robot.shape != (15,):
        raise ValueError(f"calvin robot_obs must have shape (15,), got {robot.shape}")
    return {"rgb_static": np.asarray(obs["rgb_obs"]["rgb_static"], np.uint8)[None],
            "rgb_gripper": np.asarray(obs["rgb_obs"]["rgb_gripper"], np.uint8)[None],
            "state": np.concatenate([robot[:6], robot[14:15]])[None],
            "instruction": [instruction]}


def run_subtask(env, policy, oracle, subtask: str, instruction: str, max_steps: int = MAX_STEPS) -> bool:
    """One subtask from the env's current state (no reset): True once the oracle reports `subtask`."""
    policy.reset(np.ones(1, bool))
    obs = env.get_obs()
    start_info = env.get_info()
    for _ in range(max_steps):
        action = np.asarray(policy.step(calvin_observation(obs, instruction)))
        if action.shape != (1, 7):
            raise ValueError(f"the policy returned actions of shape {action.shape}, expected (1, 7)")
        action = action[0].astype(np.float16).astype(np.float64)  # the reference's fp16 cast
        obs, _, _, info = env.step(action)
        if subtask in oracle.get_task_info_for_set(start_info, info, {subtask}):
            return True
    return False


def run_chain(env, policy, oracle, annotations: Mapping[str, Sequence[str]], env_state: Callable,
              initial_state, subtasks: Sequence[str], max_steps: int = MAX_STEPS) -> int:
    """Reset to the chain's scene, run its subtasks until the first failure; the number completed."""
    robot_obs, scene_obs = env_state(initial_state)
    env.reset(robot_obs=robot_obs, scene_obs=scene_obs)
    done = 0
    for subtask in subtasks:
        if not run_subtask(env, policy, oracle, subtask, annotations[subtask][0], max_steps):
            break
        done += 1
    return done


def evaluate_calvin(policy, env, oracle, annotations, env_state: Callable,
                    sequences: Iterable[tuple[Any, Sequence[str]]], max_steps: int = MAX_STEPS,
                    json_path: str | None = None, progress: bool = True) -> dict:
    """Run every chain; metrics as `chains.summarize` plus per-chain results (and `wall_s`)."""
    # imported here: chains pulls in the MJX playtable (mujoco), which this module does not otherwise need
    from seer_jax.evaluate.chains import summarize

    sequences = [(init, list(tasks)) for init, tasks in sequences]
    if not sequences:
        raise ValueError("no evaluation sequences")
    t0 = time.time()
    completed = []
    for i, (init, tasks) in enumerate(sequences):
        completed.append(run_chain(env, policy, oracle, annotations, env_state, init, tasks, max_steps))
        if progress:
            done = np.asarray(completed)
            print(f"chain {i + 1}/{len(sequences)}: {completed[-1]}/{len(tasks)}  avg len {done.mean():.3f}  "
                  + " ".join(f"{k}:{(done >= k).mean():.1%}" for k in range(1, CHAIN_LENGTH + 1)), flush=True)
    chains = [tasks for _, tasks in sequences]
    metrics = summarize(np.asarray(completed), chains, CHAIN_LENGTH)
    metrics.update(max_steps=max_steps, wall_s=time.time() - t0,
                   chains=[{"subtasks": tasks, "completed": int(c)} for tasks, c in zip(chains, completed)])
    if json_path:
        Path(json_path).parent.mkdir(parents=True, exist_ok=True)
        Path(json_path).write_text(json.dumps(metrics, indent=2))
    return metrics


# ---- the real CALVIN installation -------------------------------------------------------------------------
def load_calvin(calvin_root: str, num_chains: int, sequences_path: str | None = None,
                conf_dir: str | None = None) -> dict:
    """{"env", "oracle", "annotations", "env_state", "sequences"} from an installed CALVIN."""
    try:
        import calvin_agent
        import hydra
        from calvin_agent.evaluation.multistep_sequences import get_sequences
        from calvin_agent.evaluation.utils import get_env_state_for_initial_condition
        from calvin_env.envs.play_table_env import get_env
        from omegaconf import OmegaConf
    except ImportError as e:
        raise CalvinUnavailable(
            f"eval calvin needs CALVIN's calvin_env and calvin_agent packages ({e}). They are not on PyPI: "
            "clone https://github.com/mees/calvin with --recurse-submodules and run its install.sh "
            "(see docs/benchmarks.md)") from e
    validation = Path(calvin_root) / "validation"
    if not validation.is_dir():
        raise FileNotFoundError(f"{validation} does not exist: --calvin-root is the CALVIN dataset directory "
                                f"(e.g. task_ABC_D) that holds validation/")
    conf = Path(conf_dir) if conf_dir else Path(calvin_agent.__file__).absolute().parents[2] / "conf"
    tasks_yaml = conf / "callbacks/rollout/tasks/new_playtable_tasks.yaml"
    ann_yaml = conf / "annotations/new_playtable_validation.yaml"
    for f in (tasks_yaml, ann_yaml):
        if not f.is_file():
            raise FileNotFoundError(f"{f} not found; pass --calvin-conf <calvin>/calvin_models/conf")
    if sequences_path:
        sequences = [(init, list(tasks)) for init, tasks in json.loads(Path(sequences_path).read_text())]
        if len(sequences) < num_chains:
            raise ValueError(f"{sequences_path} holds {len(sequences)} sequences, {num_chains} were asked for")
        sequences = sequences[:num_chains]
    else:
        sequences = get_sequences(num_chains)
    return {"env": get_env(validation, show_gui=False),
            "oracle": hydra.utils.instantiate(OmegaConf.load(tasks_yaml)),
            "annotations": OmegaConf.load(ann_yaml),
            "env_state": get_env_state_for_initial_condition,
            "sequences": sequences}


def _run(args: argparse.Namespace) -> int:
    from seer_jax.config import EvalConfig
    from seer_jax.evaluate.settings import eval_settings, settings_line

    s, source = eval_settings(args, "eval calvin", ("calvin",), EvalConfig(suite="calvin", max_steps=MAX_STEPS),
                              {"chains": "--chains", "max_steps": "--max-steps"})
    if s["chains"] < 1:
        raise SystemExit(f"--chains must be >= 1, got {s['chains']}")
    print(settings_line("eval calvin", s, source), flush=True)
    try:
        calvin = load_calvin(args.calvin_root, s["chains"], args.sequences, args.calvin_conf)
    except (CalvinUnavailable, FileNotFoundError, ValueError) as e:
        raise SystemExit(f"error: {e}") from e
    from seer_jax.evaluate.policies import load_policy

    policy = load_policy(args.checkpoint, num_worlds=1, export=args.export,
                         **({} if args.export else {"temporal_ensembling": False}))
    m = evaluate_calvin(policy, calvin["env"], calvin["oracle"], calvin["annotations"], calvin["env_state"],
                        calvin["sequences"], max_steps=s["max_steps"], json_path=args.json)
    print(json.dumps({k: m[k] for k in ("avg_len", "avg_len_ci95", "success_at_length", "num_chains")}, indent=2))
    return 0


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add `calvin` to the `seer-jax eval` subparsers."""
    p = subparsers.add_parser(
        "calvin", help="CALVIN ABC->D: 1000 5-task chains on calvin_env (needs a CALVIN install)",
        description="CALVIN's long-horizon protocol (reference 6.2): env D from <calvin-root>/validation, "
                    "fixed chains, 360 steps per subtask, no reset between subtasks, abort at the first "
                    "failure; reports success per chain length and Avg. Len.")
    p.add_argument("--checkpoint", required=True, help="a Seer training checkpoint directory (or an export)")
    p.add_argument("--export", action="store_true", help="--checkpoint is an export directory")
    p.add_argument("--calvin-root", required=True, help="the CALVIN dataset directory holding validation/")
    p.add_argument("--calvin-conf", help="calvin_models/conf (default: next to the installed calvin_agent)")
    p.add_argument("--sequences", help="a JSON list of [initial_state, [subtasks]] (e.g. the reference's "
                                       "eval_sequences.json); default: calvin_agent's get_sequences")
    p.add_argument("--chains", type=int, help="number of 5-task chains (default: the checkpoint's eval.chains where "
                                              "its eval.suite is calvin, else the protocol's 1000)")
    p.add_argument("--max-steps", type=int, help=f"control steps per subtask (default: the checkpoint's "
                                                 f"eval.max_steps where its eval.suite is calvin, else {MAX_STEPS})")
    p.add_argument("--json", help="write the metrics and per-chain results here")
    p.set_defaults(func=_run)
    return p
