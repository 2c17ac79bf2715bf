"""PyTorch -> seer-jax conversion: MAE, CLIP text and the reference's Seer checkpoints (docs/convert.md)."""
