"""Code generation from lowered expressions: NumPy `store`, JAX `reward` and its NumPy twin."""
