"""Robot-state encoder: arm pose and gripper to one [STATE] token (linear layers only, as the reference).

State is `[x, y, z, euler_x, euler_y, euler_z, g]` (g: >= 1 open, else closed; becomes a 2-class one-hot)
or, with `gripper_width`, `[x, y, z, euler(3), finger_1, finger_2]` (the widths go in raw).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import linen as nn

from seer_jax.model.layers import xavier


class StateEncoder(nn.Module):
    hidden_dim: int
    gripper_width: bool = False

    @nn.compact
    def __call__(self, state):
        """state (..., 7) or (..., 8) -> (..., D)."""
        want = 8 if self.gripper_width else 7
        if state.shape[-1] != want:
            raise ValueError(f"state must have {want} values (gripper_width={self.gripper_width}), got {state.shape}")
        arm = nn.Dense(self.hidden_dim, kernel_init=xavier, name="arm")(state[..., :6])
        if self.gripper_width:
            gripper_in = state[..., 6:8]
        else:
            gripper_in = jax.nn.one_hot((state[..., 6] >= 1).astype(jnp.int32), 2, dtype=state.dtype)
        gripper = nn.Dense(self.hidden_dim, kernel_init=xavier, name="gripper")(gripper_in)
        return nn.Dense(self.hidden_dim, kernel_init=xavier, name="projector")(jnp.concatenate([arm, gripper], -1))
