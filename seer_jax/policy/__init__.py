"""Seer as a per-episode policy over N worlds, one concern a module (what a step takes is
`seer_contract.observation`):

  instructions   instruction strings -> CLIP text features (`InstructionEncoder`)
  images         camera frames -> the model's image input (`preprocess_images`)
  normalization  de-normalisation from a checkpoint's stats (`norm_arrays`)
  execution      first action or temporal ensembling, the gripper command (`ensemble`, `ACTION_NAMES`)
  cache          the history cache of the step (`init_cache`)
  step           the pure jitted control step and text encoder (`make_step_fn`, `jitted_step`)
  episode        `Policy`, the stateful episode wrapper that eval, export and the server drive
"""

from seer_jax.policy.cache import init_cache, push
from seer_jax.policy.episode import Policy
from seer_jax.policy.execution import ACTION_NAMES, ensemble, gripper_command, to_command
from seer_jax.policy.images import preprocess_images
from seer_jax.policy.instructions import InstructionEncoder, default_tokenizer
from seer_jax.policy.normalization import denormalize_arm, norm_arrays, warn_if_no_stats
from seer_contract.observation import OBS_KEYS, ObservationError, check_observation
from seer_jax.policy.step import jitted_step, jitted_text, make_step_fn, make_text_fn

__all__ = ["ACTION_NAMES", "OBS_KEYS", "InstructionEncoder", "ObservationError", "Policy", "check_observation",
           "default_tokenizer", "denormalize_arm", "ensemble", "gripper_command", "init_cache",
           "jitted_step", "jitted_text", "make_step_fn", "make_text_fn", "norm_arrays",
           "preprocess_images", "push", "to_command", "warn_if_no_stats"]
