"""Data-parallel training over a device mesh (`train.num_devices` D > 1).

The learner is replicated and the experience is split. Device d holds env
slots d * E/D ... (d + 1) * E/D - 1 and its own replay buffer of capacity / D
transitions. Every update, each device samples batch_size / D of its
transitions. The gradients are averaged over the devices
(`jax.lax.pmean`, see `DDPG.gradient_axis`), so each device applies the same
step and the replicas never drift apart.

The whole chunk of iterations is one `jax.shard_map` over the mesh's `data`
axis: one program, no per-device Python loop. The state is held in the
*device layout*: every field of `SHARDED_FIELDS` that the state has gains a
leading axis of D (behind the member axis of a vmapped sweep or seed batch),
sharded over the mesh; the agent, the key and the iteration counter are
replicated. PPO's `PPOTrainState` has no buffer: device d holds its env slots,
collects its share of each rollout and takes its minibatches from that share
(batch / D team steps each), the gradients and the advantages' moments averaged
over the devices (`PPO.gradient_axis`).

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

from typing import Any

import jax
import jax.numpy as jnp
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from uavdef_jax.devices import DATA_AXIS

# Train-state fields split over the devices (DDPG's `TrainState` has them all, PPO's
# `PPOTrainState` the env's three); the others (agent, key, iteration) are replicated.
SHARDED_FIELDS = ("replay", "env_state", "obs", "episode_return", "noise", "window")
ENV_AXIS_OF_WINDOW = 1  # the n-step window's leaves are [n_step, num_envs, ...]


def sharded_fields(state: Any) -> tuple[str, ...]:
    """The fields of `SHARDED_FIELDS` that `state`'s class has."""
    return tuple(name for name in SHARDED_FIELDS if hasattr(state, name))


def local_slice(per_env: jax.Array, num_devices: int) -> jax.Array:
    """This device's env slots [E / D, ...] of a per-env array [E, ...]: the identity on
    one device; inside `shard_map` device d takes slots d * E/D ... (d + 1) * E/D - 1."""
    if num_devices == 1:
        return per_env
    local = per_env.shape[0] // num_devices
    return jax.lax.dynamic_slice_in_dim(per_env, jax.lax.axis_index(DATA_AXIS) * local, local)


def device_key(key: jax.Array, num_devices: int) -> jax.Array:
    """`key` made this device's own (folded with its index) inside `shard_map`, for the
    draws that must differ between devices (replay samples, minibatch orders); `key`
    itself on one device."""
    if num_devices == 1:
        return key
    return jax.random.fold_in(key, jax.lax.axis_index(DATA_AXIS))


def _split_leading(leaf: jax.Array, num_devices: int, axis: int = 0) -> jax.Array:
    """[..., E, ...] (E at `axis`) -> [D, ..., E / D, ...]: device d gets the d-th block."""
    shape = leaf.shape[:axis] + (num_devices, leaf.shape[axis] // num_devices) + \
        leaf.shape[axis + 1:]
    return jnp.moveaxis(leaf.reshape(shape), axis, 0)


def device_layout(state: Any, num_devices: int) -> Any:
    """A one-device-shaped train state (env leaves [E, ...], a replay buffer of one
    device's capacity) in the device layout: env slots split in order, an empty copy
    of the buffer per device. The buffer must still be empty (it is copied, not split).
    The state itself on one device."""
    if num_devices == 1:
        return state

    def layout(name, tree):
        if name == "replay":
            return jax.tree.map(
                lambda leaf: jnp.broadcast_to(leaf, (num_devices,) + leaf.shape), tree)
        axis = ENV_AXIS_OF_WINDOW if name == "window" else 0
        return jax.tree.map(lambda leaf: _split_leading(leaf, num_devices, axis), tree)

    return state.replace(**{name: layout(name, getattr(state, name))
                            for name in sharded_fields(state)})


def _map_sharded_fields(state: Any, fn) -> Any:
    return state.replace(**{name: jax.tree.map(fn, getattr(state, name))
                            for name in sharded_fields(state)})


def local_view(state: Any) -> Any:
    """Inside `shard_map`: the device's own state (the size-1 device axis dropped)."""
    return _map_sharded_fields(state, lambda leaf: leaf[0])


def device_view(state: Any) -> Any:
    """The inverse of `local_view`, for the device's state leaving `shard_map`."""
    return _map_sharded_fields(state, lambda leaf: leaf[None])


def state_specs(state: Any, batched: bool) -> Any:
    """A `PartitionSpec` prefix tree of a device-layout train state: the device axis
    (after the member axis when `batched`) on the mesh's data axis, the rest replicated."""
    sharded = P(None, DATA_AXIS) if batched else P(DATA_AXIS)
    return state.replace(
        agent=P(), iteration=P(), key=P(),
        **{name: (None if getattr(state, name) is None else sharded)
           for name in sharded_fields(state)})


def state_shardings(state: Any, mesh: Mesh, batched: bool) -> Any:
    """`NamedSharding`s of every leaf of a device-layout train state."""
    def expand(spec, subtree):
        return jax.tree.map(lambda _: NamedSharding(mesh, spec), subtree)

    return jax.tree.map(expand, state_specs(state, batched), state,
                        is_leaf=lambda x: isinstance(x, P))
