"""Meshes, the one FSDP sharding rule, global batches, and multi-host start-up.

Mesh: axes ("data", "fsdp") over every device of every process (`jax.devices()`), "fsdp" innermost so an
FSDP group sits on neighbouring devices (one host where it fits). Axis types are Auto, so XLA propagates
shardings and `with_sharding_constraint` works on jax 0.10 and 0.11 alike.

The rule (`spec_for`): an array with at least `min_size` elements is sharded over "fsdp" along its largest
axis whose length the fsdp size divides (the first such axis on ties); every other array is replicated.
It applies to any tree, so the optimizer moments (same shapes as the params) get the params' layout and
scalars (step counts) are replicated. Batches are sharded on their batch axis over ("data", "fsdp").

Multi-host: `initialize_distributed()` calls `jax.distributed.initialize()` when launched that way (before
anything touches a device); each process then loads its own share of the global batch, and
`global_batch` assembles the shares into global arrays with `jax.make_array_from_process_local_data`.
"""

from __future__ import annotations

import os
from typing import Any, Mapping

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

AXES = ("data", "fsdp")
BATCH_AXES = AXES  # the batch axis is split over both mesh axes
MIN_SHARD_SIZE = 2**14  # elements; smaller arrays are replicated (their all-gathers cost more than they save)


# ---- multi-host ---------------------------------------------------------------------------------------------

def launched_distributed() -> bool:
    """Whether the environment says this process is one of several (explicit JAX env, SLURM, Open MPI, TPU pod)."""
    env = os.environ
    if env.get("JAX_COORDINATOR_ADDRESS"):
        return True
    if int(env.get("SLURM_NTASKS", "1")) > 1 and "SLURM_PROCID" in env:
        return True
    if int(env.get("OMPI_COMM_WORLD_SIZE", "1")) > 1:
        return True
    return "," in env.get("TPU_WORKER_HOSTNAMES", "")


def initialize_distributed(mode: str = "auto") -> bool:
    """Start `jax.distributed` for "on", or for "auto" when `launched_distributed()`; returns whether it did.

    With `JAX_COORDINATOR_ADDRESS` set, `JAX_NUM_PROCESSES` and `JAX_PROCESS_ID` give the process count and
    id; on SLURM, Open MPI and Cloud TPU, JAX detects them itself.
    """
    if mode not in ("auto", "on", "off"):
        raise ValueError(f"distributed mode must be auto, on or off, got {mode!r}")
    if mode == "off" or (mode == "auto" and not launched_distributed()):
        return False
    kwargs: dict[str, Any] = {}
    if os.environ.get("JAX_COORDINATOR_ADDRESS"):
        missing = [v for v in ("JAX_NUM_PROCESSES", "JAX_PROCESS_ID") if v not in os.environ]
        if missing:
            raise RuntimeError(f"JAX_COORDINATOR_ADDRESS is set but {', '.join(missing)} is not: set all three "
                               f"on every process (or unset it to let JAX detect SLURM/Open MPI/TPU)")
        kwargs = dict(coordinator_address=os.environ["JAX_COORDINATOR_ADDRESS"],
                      num_processes=int(os.environ["JAX_NUM_PROCESSES"]),
                      process_id=int(os.environ["JAX_PROCESS_ID"]))
    jax.distributed.initialize(**kwargs)
    return True


# ---- mesh ---------------------------------------------------------------------------------------------------

def mesh_shape(num_devices: int, data: int = -1, fsdp: int = 1) -> tuple[int, int]:
    """(data, fsdp) with -1 filled in; their product must be `num_devices`."""
    if fsdp == -1 and data == -1:
        raise ValueError("at most one of mesh_data and mesh_fsdp may be -1")
    if data == -1:
        data = num_devices // fsdp if fsdp > 0 and num_devices % fsdp == 0 else 0
    if fsdp == -1:
        fsdp = num_devices // data if data > 0 and num_devices % data == 0 else 0
    if data <= 0 or fsdp <= 0 or data * fsdp != num_devices:
        raise ValueError(f"mesh (data={data}, fsdp={fsdp}) does not fit {num_devices} devices: "
                         f"data x fsdp must equal the device count")
    return data, fsdp


def make_mesh(data: int = -1, fsdp: int = 1, devices=None) -> Mesh:
    """A ("data", "fsdp") mesh over `devices` (default: all devices of all processes)."""
    devices = list(jax.devices() if devices is None else devices)
    shape = mesh_shape(len(devices), data, fsdp)
    auto = (jax.sharding.AxisType.Auto,) * 2
    return jax.make_mesh(shape, AXES, axis_types=auto, devices=devices)


def mesh_from_config(train_cfg, devices=None) -> Mesh:
    return make_mesh(train_cfg.mesh_data, train_cfg.mesh_fsdp, devices)


# ---- the FSDP rule -------------------------------------------------------------------------------------------

def spec_for(shape: tuple[int, ...], fsdp_size: int, min_size: int = MIN_SHARD_SIZE) -> P:
    """The partition spec of one array under the FSDP rule."""
    if fsdp_size <= 1 or int(np.prod(shape, dtype=np.int64)) < min_size:
        return P()
    best = None
    for axis, n in enumerate(shape):
        if n % fsdp_size == 0 and (best is None or n > shape[best]):
            best = axis
    if best is None:
        return P()
    return P(*[("fsdp" if a == best else None) for a in range(len(shape))])


def shardings_for(tree, mesh: Mesh, min_size: int = MIN_SHARD_SIZE):
    """NamedShardings for every array leaf of `tree` (arrays or ShapeDtypeStructs) under the FSDP rule."""
    fsdp = mesh.shape["fsdp"]
    return jax.tree.map(lambda x: NamedSharding(mesh, spec_for(tuple(np.shape(x)), fsdp, min_size)), tree)


def replicated(mesh: Mesh) -> NamedSharding:
    return NamedSharding(mesh, P())


# ---- batches -------------------------------------------------------------------------------------------------

def batch_sharding(mesh: Mesh, batch_axis: int = 0) -> NamedSharding:
    """Sharding of a batch array: its `batch_axis` over ("data", "fsdp"), the rest replicated."""
    return NamedSharding(mesh, P(*([None] * batch_axis), BATCH_AXES))


def num_batch_shards(mesh: Mesh) -> int:
    return int(np.prod([mesh.shape[a] for a in BATCH_AXES]))


def global_batch(local: Mapping[str, np.ndarray], mesh: Mesh, batch_axis: int = 0) -> dict[str, jax.Array]:
    """This process's share of a batch -> global arrays sharded over the batch axis.

    Every process passes arrays of the same shape; the global batch axis is `process_count` times longer.
    Only numeric and bool arrays travel (tokenize strings first).
    """
    sharding = batch_sharding(mesh, batch_axis)
    out = {}
    for key, value in local.items():
        value = np.asarray(value)
        if value.dtype.kind not in "biuf":
            raise TypeError(f"batch[{key!r}] has dtype {value.dtype}; only numeric/bool arrays can be sharded "
                            f"(tokenize text on the host first)")
        shape = list(value.shape)
        shape[batch_axis] *= jax.process_count()
        if shape[batch_axis] % num_batch_shards(mesh):
            raise ValueError(f"batch[{key!r}]: global batch {shape[batch_axis]} is not divisible by the "
                             f"{num_batch_shards(mesh)} batch shards of mesh {dict(mesh.shape)}")
        out[key] = jax.make_array_from_process_local_data(sharding, value, tuple(shape))
    return out
