"""What this process may compute on: its CPU cores (the command line makes one JAX CPU device per
core, `rcrl_backend.cli.configure_jax`; the pixel encoder sizes its work by them)."""

from __future__ import annotations

import os


def cores() -> int:
    """The CPU cores this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
