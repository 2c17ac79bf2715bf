"""Does the policy listen to its instruction? The decision-step losses of validation.

At the start of a demonstration the expert's first actions are near zero and its task-specific motion
begins a few steps in; a few steps later the motion history gives the direction away, so most of the
training loss can be fitted without reading the instruction at all. The decision steps are the supervised
window steps whose episode step (the data loader's `episode_step` of the window's first frame, plus the
window step) is below `DECISION_STEPS`. On them the arm loss is computed twice: with each sample's own
instruction ("right") and with another sample's instruction ("wrong": the next sample of the batch, in
batch order, whose instruction belongs to another task, or failing that is another text). The gap
wrong - right is the signal that the policy reads the instruction; near zero, it ignores it.

Samples without a different instruction in their batch (one task only, or language-free pretraining) are
left out of both losses. Validation logs `decision_arm_right`, `decision_arm_wrong`, `decision_arm_gap`
and `decision_targets` (how many action targets, window step x chunk step, they averaged over).
"""

from __future__ import annotations

from functools import lru_cache
from typing import Sequence

import jax.numpy as jnp
import numpy as np

from seer_jax.losses import arm_loss

EPISODE_STEP_KEY = "episode_step"
WRONG_TOKENS_KEY = "wrong_text_tokens"
DECISION_KEYS = (EPISODE_STEP_KEY, WRONG_TOKENS_KEY)
# Episode steps 0 .. DECISION_STEPS - 1: the playtable experts' motion starts at step 2 and its direction is
# visible in the history about three steps later.
DECISION_STEPS = 5
# The per-micro-batch sums the eval step returns, turned into means by `decision_metrics`.
SUMS = ("decision_right_sum", "decision_wrong_sum", "decision_count")


@lru_cache(maxsize=1)
def _playtable_tasks() -> dict[str, str]:
    """Playtable instruction -> task (empty without the simulation extra)."""
    try:
        from seer_jax.envs.tasks import PARAPHRASES
    except ImportError:
        return {}
    return {text: task for task, texts in PARAPHRASES.items() for text in texts}


def instruction_groups(instructions: Sequence[str]) -> list[str]:
    """The task of each instruction where it is a known playtable paraphrase, else the text itself."""
    task_of = _playtable_tasks()
    return [task_of.get(t, t) for t in instructions]


def wrong_partners(instructions: Sequence[str]) -> np.ndarray:
    """(B,) index of each sample's wrong instruction: the next sample (cyclically) of another task, else of
    another text, else the sample itself (no wrong instruction in this batch)."""
    texts = [str(t) for t in instructions]
    groups = instruction_groups(texts)
    n = len(texts)
    out = np.arange(n)
    for i in range(n):
        order = [(i + s) % n for s in range(1, n)]
        other_task = next((j for j in order if groups[j] != groups[i]), None)
        out[i] = other_task if other_task is not None else next((j for j in order if texts[j] != texts[i]), i)
    return out


def decision_inputs(batch: dict, local: dict) -> dict:
    """The extra validation arrays of a per-host batch: its episode steps and each sample's wrong-instruction
    tokens (from `local["text_tokens"]`); none when the source gives no episode steps."""
    if EPISODE_STEP_KEY not in batch:
        return {}
    tokens = local["text_tokens"]
    return {EPISODE_STEP_KEY: np.asarray(batch[EPISODE_STEP_KEY], np.int32),
            WRONG_TOKENS_KEY: tokens[wrong_partners(np.asarray(batch["instruction"]).reshape(-1))]}


def decision_mask(episode_step: jnp.ndarray, supervised: int, steps: int = DECISION_STEPS) -> jnp.ndarray:
    """(B, K') bool: window step t of a window starting at episode step s is a decision step when s + t < steps."""
    return (episode_step[:, None] + jnp.arange(supervised)[None, :]) < steps


def decision_sums(arm_right, arm_wrong, micro: dict, action_mask, steps: int = DECISION_STEPS) -> dict:
    """Sums of the arm loss at the decision steps with the right and the wrong instruction, and their count.

    arm_right/arm_wrong (B, K', A, 6) predictions, micro the batch (actions, episode steps, text tokens of
    both instructions), action_mask (B, K', A) the targets the loss counts.
    """
    kp = arm_right.shape[1]
    target = micro["actions"][:, :kp, :, :6].astype(jnp.float32)
    has_wrong = jnp.any(micro[WRONG_TOKENS_KEY] != micro["text_tokens"], axis=-1)  # (B,)
    mask = action_mask[:, :kp] & decision_mask(micro[EPISODE_STEP_KEY], kp, steps)[..., None] & has_wrong[:, None, None]
    count = mask.sum().astype(jnp.float32)
    return {"decision_right_sum": arm_loss(arm_right[:, :kp], target, mask) * count,
            "decision_wrong_sum": arm_loss(arm_wrong[:, :kp], target, mask) * count,
            "decision_count": count}


def decision_metrics(sums: dict) -> dict:
    """Means (right, wrong, gap) and the step count from summed `SUMS`; empty when no decision step was seen."""
    if not all(k in sums for k in SUMS) or sums["decision_count"] <= 0:
        return {}
    n = sums["decision_count"]
    right, wrong = sums["decision_right_sum"] / n, sums["decision_wrong_sum"] / n
    return {"decision_arm_right": right, "decision_arm_wrong": wrong, "decision_arm_gap": wrong - right,
            "decision_targets": n}


__all__ = ["DECISION_STEPS", "DECISION_KEYS", "decision_inputs", "decision_mask", "decision_sums",
           "decision_metrics", "wrong_partners", "instruction_groups"]
