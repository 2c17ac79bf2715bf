"""Where a result came from: the code's git commit and the machine it ran on.

Every results JSON (`seer-jax bench`, `seer-jax bench data`, the demo, evaluation records) and every
export carries these, so a figure can be traced to the code and the card that produced it.
"""

from __future__ import annotations

import importlib.metadata
import os
import platform
import subprocess
import time
from pathlib import Path


def source_commit() -> tuple[str, bool]:
    """(commit, dirty) of the code that runs. A copy of the tree made elsewhere (the GPU machine's) may carry
    no .git, or a stale one: the commit it was made from, passed in as SEER_JAX_COMMIT, wins."""
    commit = os.environ.get("SEER_JAX_COMMIT")
    if commit:
        return commit, False
    here = Path(__file__).resolve().parent
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True,
                                cwd=here, timeout=10).stdout.strip()
        dirty = bool(subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                                    capture_output=True, text=True, cwd=here, timeout=10).stdout.strip())
    except (OSError, subprocess.SubprocessError):
        return "unknown", False
    return commit, dirty


def commit_label() -> str:
    """The commit as one string, "+dirty" appended when the tree has uncommitted changes."""
    commit, dirty = source_commit()
    return commit + ("+dirty" if dirty else "")


def package_version(pkg: str) -> str | None:
    """The installed version of distribution `pkg`, or None when it is not installed."""
    try:
        return importlib.metadata.version(pkg)
    except importlib.metadata.PackageNotFoundError:
        return None


def cpu_model() -> str:
    """The CPU's model name (from /proc/cpuinfo where there is one)."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def environment() -> dict:
    """Device, versions and commit for a results JSON."""
    import flax
    import jax
    import optax

    dev = jax.devices()[0]
    commit, dirty = source_commit()
    return {
        "device": getattr(dev, "device_kind", dev.platform), "platform": dev.platform,
        "num_devices": jax.device_count(), "num_processes": jax.process_count(),
        "jax": jax.__version__, "flax": flax.__version__, "optax": optax.__version__,
        "python": platform.python_version(), "commit": commit, "dirty": dirty,
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
