"""One JAX CPU device per core, so that work split over a batch runs on every core at once.

XLA runs a program on one CPU device as a sequence of operations, each spread over the cores as
well as it goes: the pixel encoder's row copies and narrow matrix products spread poorly (its
gradient runs 1.3x faster on 2 cores than on one). Split over one device per core, each device
running its share of the batch as its own program, the same gradient runs 1.5x faster than on one
device (`rcrl_backend.conv`; benchmarks/README.md, "DrQ-v2 update throughput"). Work written for
one device runs on the first, as before.

The count can only be chosen before JAX starts: `use_every_core` leaves it alone once JAX runs, or
when it was chosen already (`JAX_NUM_CPU_DEVICES`, `--xla_force_host_platform_device_count` in
`XLA_FLAGS`).
"""

from __future__ import annotations

import os

import jax


def cores() -> int:
    """The cores this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def use_every_core() -> None:
    """Give JAX one CPU device per core, unless it is running already or the count was chosen."""
    if jax.config.jax_num_cpu_devices >= 0 or "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", ""):
        return
    try:
        jax.config.update("jax_num_cpu_devices", cores())
    except RuntimeError:  # JAX has started: its devices stay as they are
        pass
