"""Test setup: an 8-device CPU platform (mesh tests), CPU-only TensorFlow, and the gpu/slow markers."""

import os
import re
import shutil

os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=8")
os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("CUDA_VISIBLE_DEVICES", "")
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

import pytest  # noqa: E402

# TensorFlow imported after MuJoCo's OSMesa backend segfaults in one process; load it first when installed
# (the same CPU-only set-up the data pipelines use), whatever order the test files are collected in.
try:
    import data_pipelines.tf_setup  # noqa: E402,F401
except ModuleNotFoundError:
    pass


def pytest_collection_modifyitems(config, items):
    import jax

    has_gpu = any(d.platform == "gpu" for d in jax.devices()) if os.environ.get("JAX_PLATFORMS") != "cpu" else False
    skip_gpu = pytest.mark.skip(reason="needs a GPU")
    for item in items:
        if "gpu" in item.keywords and not has_gpu:
            item.add_marker(skip_gpu)


# TensorFlow and MuJoCo's OSMesa context both register teardown code that crashes the interpreter at exit
# once both have been loaded in one process (free(): invalid pointer, exit 134), after every test has
# passed. Leave with pytest's own status once its report is written, skipping those finalizers.
_EXIT_STATUS = {}


def pytest_sessionfinish(session, exitstatus):
    _EXIT_STATUS["status"] = int(exitstatus)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass
    return True


def _remove_stale_basetemps(config) -> None:
    """What pytest's own exit handlers do, which os._exit skips: release this run's lock on its temporary
    folder, and remove older runs' folders beyond `tmp_path_retention_count` whose process has ended. Kept
    folders once filled the CI machine's disk (2 GB a run)."""
    factory = getattr(config, "_tmp_path_factory", None)  # pytest internals: skip quietly if renamed
    current = getattr(factory, "_basetemp", None)
    if current is None or getattr(factory, "_given_basetemp", None) is not None:
        return
    (current / ".lock").unlink(missing_ok=True)
    number = lambda d: int(re.fullmatch(r"pytest-(\d+)", d.name).group(1))  # noqa: E731
    older = sorted((d for d in current.parent.glob("pytest-*") if re.fullmatch(r"pytest-\d+", d.name)
                    and d.is_dir() and not d.is_symlink() and d != current), key=number, reverse=True)
    keep = max(int(config.getini("tmp_path_retention_count")) - 1, 0)
    for d in older[keep:]:
        try:
            owner = int((d / ".lock").read_text())
        except (OSError, ValueError):
            owner = None
        if owner is None or not _alive(owner):
            shutil.rmtree(d, ignore_errors=True)


@pytest.hookimpl(trylast=True)
def pytest_unconfigure(config):
    if "status" in _EXIT_STATUS:
        import sys

        _remove_stale_basetemps(config)
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(_EXIT_STATUS["status"])
