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

Processes: :func:`initialize_distributed` starts ``jax.distributed``; process p
computes the chunks i with i mod P = p (:func:`my_chunks`) and writes them;
:func:`barrier` lets process 0 merge. The barrier goes through the coordination
service's key-value store, not through a device collective: a gloo collective
(``multihost_utils.sync_global_devices``) gives up after 30 s when one process reaches
it later than the others (measured with JAX 0.10.2: ``Gloo context initialization
failed: DEADLINE_EXCEEDED``), and sweep processes routinely finish their shares
minutes apart. A process that fails calls :func:`fail` so that the others stop
waiting with its message; a process that dies without a word is detected by
``jax.distributed``'s heartbeat (100 s), which terminates the others.
"""

from __future__ import annotations

import collections
import os
import time
from collections.abc import Callable, Sequence

import jax
import numpy as np
from jax.sharding import Mesh

AXIS = "scenario"
# A cluster step with several tasks: jax.distributed detects the rest itself.
_CLUSTER_TASKS = ("SLURM_STEP_NUM_TASKS", "OMPI_COMM_WORLD_SIZE")
_FAILED = "failed: "
_uses: collections.Counter = collections.Counter()  # per barrier name


class DistributedError(RuntimeError):
    """Another process failed (``str`` names it and carries its message), or
    ``jax.distributed`` could not start."""


def distributed_settings(
    coordinator: str | None = None,
    num_processes: int | None = None,
    process_id: int | None = None,
) -> tuple[str | None, int | None, int | None, str]:
    """Resolve the multi-process settings: arguments > ``TTAVO_*`` variables.

    Returns:
        (coordinator, num_processes, process_id, mode) with mode ``"explicit"``
        (a coordinator was named), ``"jax"`` (``JAX_COORDINATOR_ADDRESS`` is set),
        ``"cluster"`` (a Slurm step or Open MPI job with several tasks:
        ``jax.distributed`` detects everything; ``TTAVO_DISTRIBUTED=0`` turns this
        detection off) or ``"none"`` (one process).

    Raises:
        ValueError: a malformed or inconsistent setting (the message names it).
    """
    env = os.environ

    def integer(name: str, value: int | None, minimum: int) -> int | None:
        if value is None and env.get(f"TTAVO_{name}"):
            try:
                value = int(env[f"TTAVO_{name}"])
            except ValueError:
                raise ValueError(
                    f"TTAVO_{name}: expected an integer, got {env[f'TTAVO_{name}']!r}"
                ) from None
        if value is not None and value < minimum:
            flag = "--" + name.lower().replace("_", "-")
            raise ValueError(f"{flag}: must be ≥ {minimum}, got {value}")
        return value

    coordinator = coordinator or env.get("TTAVO_COORDINATOR") or None
    num_processes = integer("NUM_PROCESSES", num_processes, 1)
    process_id = integer("PROCESS_ID", process_id, 0)
    if coordinator is not None:
        host, sep, port = coordinator.rpartition(":")
        if not sep or not host or not port.isdigit():
            raise ValueError(f"--coordinator: expected HOST:PORT, got {coordinator!r}")
    if num_processes is not None and process_id is not None:
        if process_id >= num_processes:
            raise ValueError(
                f"--process-id: must be < --num-processes ({num_processes}), "
                f"got {process_id}"
            )
    if coordinator is not None:
        mode = "explicit"
    elif env.get("JAX_COORDINATOR_ADDRESS"):
        mode = "jax"
    elif num_processes is not None or process_id is not None:
        raise ValueError(
            "--num-processes/--process-id need --coordinator HOST:PORT (or "
            "TTAVO_COORDINATOR / JAX_COORDINATOR_ADDRESS)"
        )
    elif env.get("TTAVO_DISTRIBUTED") != "0" and any(
        _int_env(name) > 1 for name in _CLUSTER_TASKS
    ):
        mode = "cluster"
    else:
        mode = "none"
    return coordinator, num_processes, process_id, mode


def _int_env(name: str) -> int:
    try:
        return int(os.environ.get(name, "0"))
    except ValueError:
        return 0


def initialize_distributed(
    coordinator: str | None = None,
    num_processes: int | None = None,
    process_id: int | None = None,
) -> bool:
    """Start JAX's multi-process runtime from arguments or environment variables.

    Arguments win over ``TTAVO_COORDINATOR`` (host:port), ``TTAVO_NUM_PROCESSES``,
    ``TTAVO_PROCESS_ID``; with none of them, JAX's own variables
    (``JAX_COORDINATOR_ADDRESS``, ``JAX_NUM_PROCESSES``, ``JAX_PROCESS_ID``) are used if
    ``JAX_COORDINATOR_ADDRESS`` is set, and inside a Slurm step or an Open MPI job with
    more than one task ``jax.distributed``'s own cluster detection. Call before any
    computation; a second call (same process) does nothing. Returns whether a
    multi-process run is active.

    Raises:
        ValueError: malformed settings (see :func:`distributed_settings`).
        DistributedError: ``jax.distributed.initialize`` failed (no coordinator
            reached in its timeout, a cluster it cannot detect, JAX already used).
    """
    coordinator, num_processes, process_id, mode = distributed_settings(
        coordinator, num_processes, process_id
    )
    if mode == "none":
        return jax.process_count() > 1
    if jax.distributed.is_initialized():
        return jax.process_count() > 1
    # Gloo, should a program of ours ever run a cross-process CPU collective (the
    # barrier below does not need one).
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    try:
        jax.distributed.initialize(
            coordinator_address=coordinator,
            num_processes=num_processes,
            process_id=process_id,
        )
    except (ValueError, RuntimeError) as err:  # undetected cluster, unreachable…
        text = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise DistributedError(f"jax.distributed.initialize ({mode}): {text}") from err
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
    *,
    per_chunk: bool = False,
    on_wave: Callable[[list[int], float], None] | None = None,
) -> None:
    """Run ``fn(*make_inputs(i))`` for every chunk i, one chunk per device at a time.

    Args:
        fn: a jitted function of host-built inputs (the same program on every device),
            called with the inputs committed to the chunk's device; with
            ``per_chunk``, a function (chunk index, device) → the function to call
            for that chunk there (e.g. ahead-of-time compiled executables of several
            programs, so that one wave can mix chunks of different programs).
        make_inputs: chunk index → tuple of host pytrees (NumPy arrays).
        chunk_ids: chunks to run, in order.
        mesh: the devices (:func:`device_mesh`).
        on_result: called in chunk order with (chunk index, host result) as soon as
            the chunk's wave is done (e.g. to write the chunk file atomically).
        on_wave: called after each wave with its chunk indices and wall time (s,
            from the first dispatch to the last result; with ``per_chunk``, the
            functions are resolved before that).
    """
    devices = list(mesh.devices.flat)
    ids = list(chunk_ids)
    for start in range(0, len(ids), len(devices)):
        wave = ids[start : start + len(devices)]
        # Resolve (e.g. compile) the wave's functions before dispatching any of its
        # chunks, so that a compilation never runs beside the chunks it would slow.
        fns = [
            fn(i, d) if per_chunk else fn
            for i, d in zip(wave, devices[: len(wave)], strict=True)
        ]
        t0 = time.perf_counter()
        pending = [
            f(*jax.device_put(make_inputs(i), device))
            for f, i, device in zip(fns, wave, devices, strict=False)
        ]
        for i, out in zip(wave, pending, strict=True):
            on_result(i, jax.device_get(out))
        if on_wave is not None:
            on_wave(wave, time.perf_counter() - t0)


def _client():
    from jax._src import distributed  # the coordination service's client

    client = distributed.global_state.client
    if client is None:
        raise RuntimeError("jax.distributed is not initialized")
    return client


def _key(name: str) -> str:
    use = _uses[name]
    _uses[name] += 1
    return f"ttavo/{name}/{use}/"


def barrier(name: str, value: str = "ok", poll_s: float = 0.2) -> list[str]:
    """Wait for every process at barrier ``name``; return each process's ``value``.

    Every process must pass the same barriers in the same order (each use of a name
    is a new barrier). Waits without a time limit (a dead process is caught by the
    heartbeat of ``jax.distributed``); single-process runs return at once.

    Raises:
        DistributedError: a process called :func:`fail` for this barrier.
    """
    if jax.process_count() == 1:
        return [value]
    client = _client()
    key = _key(name)
    client.key_value_set(key + str(jax.process_index()), value)
    while True:
        entries = dict(client.key_value_dir_get(key))
        for k, v in sorted(entries.items()):
            if v.startswith(_FAILED):
                raise DistributedError(
                    f"process {k.rsplit('/', 1)[1]} failed: {v[len(_FAILED) :]}"
                )
        if len(entries) == jax.process_count():
            return [entries[key + str(p)] for p in range(jax.process_count())]
        time.sleep(poll_s)


def fail(name: str, message: str) -> None:
    """Arrive at barrier ``name`` as failed: the others raise with ``message``."""
    if jax.process_count() > 1:
        key = _key(name)
        client = _client()
        client.key_value_set(key + str(jax.process_index()), _FAILED + message)
