"""Training tests share one persistent XLA compilation cache (also inherited by their subprocesses), so a
train step compiled once in the session is not compiled again by a resumed run. The cache is removed
when the session ends (unless JAX_COMPILATION_CACHE_DIR was given)."""

import os
import shutil
import tempfile

import jax

_OWN_CACHE = "JAX_COMPILATION_CACHE_DIR" not in os.environ
if _OWN_CACHE:
    os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="seer-train-xla-")
_CACHE = os.environ["JAX_COMPILATION_CACHE_DIR"]
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")
jax.config.update("jax_compilation_cache_dir", _CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


def pytest_sessionfinish(session, exitstatus):
    # Here rather than atexit: the root conftest leaves the interpreter with os._exit.
    if _OWN_CACHE:
        shutil.rmtree(_CACHE, ignore_errors=True)
