"""The tests run JAX as the command line does on a multi-core CPU: one device per core, and at
least two, so that the batch-split paths (`rcrl_backend.conv`) run on any machine."""

import jax

from rcrl_backend.conv import cores

jax.config.update("jax_num_cpu_devices", max(2, cores()))
