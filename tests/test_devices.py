"""The command line gives JAX one CPU device per core (`rcrl_backend.cli.configure_jax`); each
count here is taken in a fresh process, since it is fixed when JAX starts."""

import os
import subprocess
import sys

from rcrl_backend.devices import cores


def _cpu_devices(before: str = "", **env) -> int:
    """The CPU devices of a fresh process that runs `before`, then `configure_jax()`."""
    clean = {k: v for k, v in os.environ.items() if k not in ("JAX_NUM_CPU_DEVICES", "XLA_FLAGS")}
    code = f"{before}\nfrom rcrl_backend.cli import configure_jax\nconfigure_jax()\n" \
           "import jax\nprint(len(jax.devices('cpu')))"
    done = subprocess.run([sys.executable, "-c", code], env={**clean, "JAX_PLATFORMS": "cpu", **env},
                          capture_output=True, text=True, check=True)
    return int(done.stdout.split()[-1])


def test_jax_gets_one_cpu_device_per_core():
    assert _cpu_devices() == cores()


def test_a_count_chosen_by_the_user_is_kept():
    assert _cpu_devices(JAX_NUM_CPU_DEVICES="1") == 1
    assert _cpu_devices(XLA_FLAGS="--xla_force_host_platform_device_count=3") == 3


def test_a_running_jax_keeps_its_devices():
    assert _cpu_devices("import jax; jax.numpy.zeros(1).block_until_ready()") == 1
