"""The Seer I/O contract shared by the data pipelines, training, the policy and the server.

It sits below all of them and imports none of them (numpy only; jax where a function runs in a model graph):
`batch` (the train batch: keys, shapes, dtypes, the window rule, `check_batch`), `observation` (what a
policy step and the server take), `images` (the one image resize of training and inference),
`norm_stats` (the action normaliser of training and inference, and the stats saved with checkpoints and
exports: `NormStats`).
"""
