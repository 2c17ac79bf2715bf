"""Training: optimizer, train state and step, the loop; the loop saves and resumes through `seer_jax.checkpoint`."""
