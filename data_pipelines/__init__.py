"""RLDS/TFDS data pipelines for Seer: read, standardize, window, augment, normalize, mix, convert."""
