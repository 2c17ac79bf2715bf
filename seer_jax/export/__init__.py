"""The export: a self-contained policy artifact that runs with jax and numpy only.

  format   the directory layout, `FORMAT`, `ExportError`, the params.npz encoding
  writer   `export_policy(params, config, out_dir, ...)`
  reader   `load_export(dir) -> Export`, whose `.policy(num_worlds)` is a `seer_jax.policy.Policy`
  cli      the work of `seer-jax export`

This face imports nothing, so the command line can name `seer_jax.export.cli` without loading JAX.
"""
