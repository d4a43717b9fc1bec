"""Data-parallel training over a device mesh (`train.num_devices` D > 1).

The learner is replicated and the experience is split. Device d holds env
slots d * E/D ... (d + 1) * E/D - 1 and its own replay buffer of capacity / D
transitions. Every update, each device samples batch_size / D of its
transitions. The gradients are averaged over the devices
(`jax.lax.pmean`, see `DDPG.gradient_axis`), so each device applies the same
step and the replicas never drift apart.

The whole chunk of iterations is one `jax.shard_map` over the mesh's `data`
axis: one program, no per-device Python loop. The state is held in the
*device layout*: every field of `TrainState` in `SHARDED_FIELDS` gains a
leading axis of D (behind the member axis of a vmapped sweep or seed batch),
sharded over the mesh; the agent and the iteration counter are replicated.

What depends on D, with the same seed. The PRNG key is replicated: each
device takes its slots' share of the very draws (env keys, exploration noise)
that one device would make, so the experience collected with given networks
is the same whatever D (a run without learning is identical). The replay
samples (and the staging filter and TD3's target noise) use the key folded
with the device index, from that device's share of the buffer, so the
updates see other batches than on one device; the math of an update (the
mean loss over the global batch, clipping by the global gradient norm, Adam)
is otherwise the same. Runs with different D that learn are therefore
statistically equivalent, not identical (docs/scaling.md).
"""

from __future__ import annotations

import contextlib
import os
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

DATA_AXIS = "data"
# TrainState fields split over the devices; the others (agent, iteration) are replicated.
SHARDED_FIELDS = ("replay", "env_state", "obs", "episode_return", "noise", "window")
ENV_AXIS_OF_WINDOW = 1  # the n-step window's leaves are [n_step, num_envs, ...]


# The standard variables of a `jax.distributed` launch (cluster schedulers such as SLURM
# or Open MPI are detected by JAX itself when they are unset).
COORDINATOR_VARIABLE = "JAX_COORDINATOR_ADDRESS"  # host:port of process 0
NUM_PROCESSES_VARIABLE = "JAX_NUM_PROCESSES"
PROCESS_ID_VARIABLE = "JAX_PROCESS_ID"
CPU_DEVICES_VARIABLE = "JAX_NUM_CPU_DEVICES"  # JAX's own: XLA CPU devices of a process


class DeviceError(RuntimeError):
    """The devices or processes a run asks for are not there."""


def start_devices(distributed: bool = False) -> None:
    """Set up JAX's devices; call it before JAX's first operation.

    Alone, it exposes one XLA CPU device per core (unless `JAX_NUM_CPU_DEVICES`
    or `XLA_FLAGS` choose), so that `train.num_devices` up to the core count
    works on a CPU; a one-device program still runs on one device, and on a GPU
    machine nothing changes. If JAX has already started (an in-process call),
    the devices stay as they are.

    With `distributed`, it joins a multi-process run through
    `jax.distributed.initialize`: from `JAX_COORDINATOR_ADDRESS`,
    `JAX_NUM_PROCESSES` and `JAX_PROCESS_ID` when the coordinator is set (all
    three are then required), else from what JAX detects of the cluster
    (SLURM, Open MPI, ...). Each process keeps its own devices (one CPU device
    unless `JAX_NUM_CPU_DEVICES` says more), and `jax.devices()` lists all of them.
    """
    if distributed:
        _initialize_distributed()
        return
    forced = "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", "")
    if forced or CPU_DEVICES_VARIABLE in os.environ:
        return
    with contextlib.suppress(RuntimeError):  # JAX has started already: keep its devices
        jax.config.update("jax_num_cpu_devices", os.cpu_count() or 1)


def _initialize_distributed() -> None:
    coordinator = os.environ.get(COORDINATOR_VARIABLE)
    if coordinator is None:
        arguments = {}
    else:
        missing = [name for name in (NUM_PROCESSES_VARIABLE, PROCESS_ID_VARIABLE)
                   if name not in os.environ]
        if missing:
            raise DeviceError(f"--distributed: {COORDINATOR_VARIABLE}={coordinator} is set "
                              f"but {missing} are not; set all three")
        try:
            arguments = {"coordinator_address": coordinator,
                         "num_processes": int(os.environ[NUM_PROCESSES_VARIABLE]),
                         "process_id": int(os.environ[PROCESS_ID_VARIABLE])}
        except ValueError as error:
            raise DeviceError(f"--distributed: {NUM_PROCESSES_VARIABLE} and "
                              f"{PROCESS_ID_VARIABLE} must be integers ({error})") from None
    try:
        jax.distributed.initialize(**arguments)
    except (RuntimeError, ValueError) as error:
        raise DeviceError(f"--distributed: cannot join the run ({error}); launch one process "
                          f"per host with {COORDINATOR_VARIABLE}, {NUM_PROCESSES_VARIABLE} and "
                          f"{PROCESS_ID_VARIABLE} set, or under a cluster scheduler JAX "
                          f"detects (docs/scaling.md)") from None


def device_mesh(num_devices: int) -> Mesh:
    """A one-axis (`data`) mesh over the first `num_devices` of `jax.devices()`."""
    devices = jax.devices()
    if num_devices > len(devices):
        raise DeviceError(
            f"train.num_devices={num_devices} is invalid: JAX sees {len(devices)} "
            f"{devices[0].platform} device(s). On a CPU, train.py and the benchmarks "
            f"create one device per core; elsewhere set "
            f"XLA_FLAGS=--xla_force_host_platform_device_count={num_devices} before JAX "
            f"starts, or launch several processes with --distributed")
    return Mesh(np.array(devices[:num_devices]), (DATA_AXIS,))


def _split_leading(leaf: jax.Array, num_devices: int, axis: int = 0) -> jax.Array:
    """[..., E, ...] (E at `axis`) -> [D, ..., E / D, ...]: device d gets the d-th block."""
    shape = leaf.shape[:axis] + (num_devices, leaf.shape[axis] // num_devices) + \
        leaf.shape[axis + 1:]
    return jnp.moveaxis(leaf.reshape(shape), axis, 0)


def device_layout(state: Any, num_devices: int) -> Any:
    """A one-device-shaped `TrainState` (env leaves [E, ...], a replay buffer of one
    device's capacity) in the device layout: env slots split in order, an empty copy
    of the buffer per device. The buffer must still be empty (it is copied, not split)."""
    def split(tree, axis=0):
        return jax.tree.map(lambda leaf: _split_leading(leaf, num_devices, axis), tree)

    return state.replace(
        replay=jax.tree.map(lambda leaf: jnp.broadcast_to(leaf, (num_devices,) + leaf.shape),
                            state.replay),
        env_state=split(state.env_state),
        obs=split(state.obs),
        episode_return=split(state.episode_return),
        noise=split(state.noise),
        window=None if state.window is None else split(state.window, ENV_AXIS_OF_WINDOW),
    )


def _map_sharded_fields(state: Any, fn) -> Any:
    return state.replace(**{name: jax.tree.map(fn, getattr(state, name))
                            for name in SHARDED_FIELDS})


def local_view(state: Any) -> Any:
    """Inside `shard_map`: the device's own state (the size-1 device axis dropped)."""
    return _map_sharded_fields(state, lambda leaf: leaf[0])


def device_view(state: Any) -> Any:
    """The inverse of `local_view`, for the device's state leaving `shard_map`."""
    return _map_sharded_fields(state, lambda leaf: leaf[None])


def state_specs(state: Any, batched: bool) -> Any:
    """A `PartitionSpec` prefix tree of a device-layout `TrainState`: the device axis
    (after the member axis when `batched`) on the mesh's data axis, the rest replicated."""
    sharded = P(None, DATA_AXIS) if batched else P(DATA_AXIS)
    return state.replace(
        agent=P(), iteration=P(), key=P(),
        **{name: (None if getattr(state, name) is None else sharded)
           for name in SHARDED_FIELDS})


def state_shardings(state: Any, mesh: Mesh, batched: bool) -> Any:
    """`NamedSharding`s of every leaf of a device-layout `TrainState`."""
    def expand(spec, subtree):
        return jax.tree.map(lambda _: NamedSharding(mesh, spec), subtree)

    return jax.tree.map(expand, state_specs(state, batched), state,
                        is_leaf=lambda x: isinstance(x, P))
