"""The tests run JAX as the command line does on a multi-core CPU: one device per core, and at
least two, so that the batch-split paths (`rcrl_backend.agents.drqv2.conv`) run on any machine."""

import jax

from rcrl_backend.devices import cores

jax.config.update("jax_num_cpu_devices", max(2, cores()))
