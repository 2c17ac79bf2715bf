"""Training: optimizer, train state and step, the loop, checkpoints (`seer_jax.train.checkpoint`)."""
