"""Serving: the export runtime (jax + numpy only), the openpi-protocol websocket server and its client."""
