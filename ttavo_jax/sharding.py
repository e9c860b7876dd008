"""Scale-out: sweep chunks spread over every device and every process, JAX-native.

Devices: a 1-D ``jax.sharding.Mesh`` over the local devices (CPU devices from
``--xla_force_host_platform_device_count``, or a GPU). Each chunk of the sweep is a
fixed-size batch; the chunks of one wave are committed to the mesh's devices
(``jax.device_put``) and the same jitted batch engine is called on each — JAX's
asynchronous dispatch runs them concurrently, one per device. We measured that an SPMD
program (``shard_map`` over the scenario axis) compiles to slightly different float32
code than the one-device program (d_bd differs by ~1e-5 m after a few hundred steps),
which breaks "same results on 1 or N devices"; dispatching the identical per-device
program keeps them byte-identical (tests/test_sharding.py).

Processes: :func:`initialize_distributed` starts ``jax.distributed`` (gloo on
CPU); process p computes the chunks i with i mod P = p (:func:`my_chunks`) and writes
them; :func:`barrier` (a ``multihost_utils`` collective) lets process 0 merge.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence

import jax
import numpy as np
from jax.sharding import Mesh

AXIS = "scenario"


def initialize_distributed(
    coordinator: str | None = None,
    num_processes: int | None = None,
    process_id: int | None = None,
) -> bool:
    """Start JAX's multi-process runtime from arguments or environment variables.

    Arguments win over ``TTAVO_COORDINATOR`` (host:port), ``TTAVO_NUM_PROCESSES``,
    ``TTAVO_PROCESS_ID``; with none of them, JAX's own variables and cluster
    detection are used if ``JAX_COORDINATOR_ADDRESS`` is set. Call before any
    computation. Returns whether a multi-process run was started.
    """
    env = os.environ
    coordinator = coordinator or env.get("TTAVO_COORDINATOR")
    if num_processes is None and env.get("TTAVO_NUM_PROCESSES"):
        num_processes = int(env["TTAVO_NUM_PROCESSES"])
    if process_id is None and env.get("TTAVO_PROCESS_ID"):
        process_id = int(env["TTAVO_PROCESS_ID"])
    if coordinator is None and not env.get("JAX_COORDINATOR_ADDRESS"):
        return False
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(
        coordinator_address=coordinator,
        num_processes=num_processes,
        process_id=process_id,
    )
    return jax.process_count() > 1


def device_mesh(n_devices: int | None = None) -> Mesh:
    """1-D mesh over this process's first ``n_devices`` devices (default: all)."""
    devices = jax.local_devices()
    if n_devices is not None:
        if not 1 <= n_devices <= len(devices):
            raise ValueError(f"must be in 1..{len(devices)}, got {n_devices}")
        devices = devices[:n_devices]
    return Mesh(np.asarray(devices), (AXIS,))


def my_chunks(n_chunks: int) -> list[int]:
    """Chunk indices this process computes: i ≡ process_index (mod process_count)."""
    return list(range(jax.process_index(), n_chunks, jax.process_count()))


def run_waves(
    fn: Callable,
    make_inputs: Callable[[int], tuple],
    chunk_ids: Sequence[int],
    mesh: Mesh,
    on_result: Callable[[int, object], None],
) -> None:
    """Run ``fn(*make_inputs(i))`` for every chunk i, one chunk per device at a time.

    Args:
        fn: a jitted function of host-built inputs (the same program on every device).
        make_inputs: chunk index → tuple of host pytrees (NumPy arrays).
        chunk_ids: chunks to run, in order.
        mesh: the devices (:func:`device_mesh`).
        on_result: called in chunk order with (chunk index, host result) as soon as
            the chunk's wave is done (e.g. to write the chunk file atomically).
    """
    devices = list(mesh.devices.flat)
    ids = list(chunk_ids)
    for start in range(0, len(ids), len(devices)):
        wave = ids[start : start + len(devices)]
        pending = [
            fn(*jax.device_put(make_inputs(i), device))
            for i, device in zip(wave, devices, strict=False)
        ]
        for i, out in zip(wave, pending, strict=True):
            on_result(i, jax.device_get(out))


def barrier(name: str) -> None:
    """Wait for every process (no-op in a single-process run)."""
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices(name)
