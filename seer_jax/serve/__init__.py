"""Serving: the openpi-protocol websocket server and its client, over an export (`seer_jax.export.reader`)."""
