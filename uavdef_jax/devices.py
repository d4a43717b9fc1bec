"""Which devices and processes JAX runs on: one XLA CPU device per core, `jax.distributed`.

`start_devices` must run before JAX's first operation (train.py, the evaluation
CLIs and the benchmarks call it first thing); `device_mesh` is the one-axis
(`data`) mesh that data-parallel training (`uavdef_jax.training.sharding`) and
sharded evaluation (`uavdef_jax.evaluation.run_episodes`) split their batch over.
"""

from __future__ import annotations

import contextlib
import os
import platform
from pathlib import Path

import jax
import numpy as np
from jax.sharding import Mesh

DATA_AXIS = "data"
# The standard variables of a `jax.distributed` launch (cluster schedulers such as SLURM
# or Open MPI are detected by JAX itself when they are unset).
COORDINATOR_VARIABLE = "JAX_COORDINATOR_ADDRESS"  # host:port of process 0
NUM_PROCESSES_VARIABLE = "JAX_NUM_PROCESSES"
PROCESS_ID_VARIABLE = "JAX_PROCESS_ID"
CPU_DEVICES_VARIABLE = "JAX_NUM_CPU_DEVICES"  # JAX's own: XLA CPU devices of a process


class DeviceError(RuntimeError):
    """The devices or processes a run asks for are not there."""


def cpu_model() -> str:
    """The CPU's model name (/proc/cpuinfo's first `model name` on Linux, else what
    `platform` knows), for the machine line of a measurement."""
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.partition(":")[2].strip()
    return platform.processor() or platform.machine()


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
