"""rcrl_backend: trains reward-conditioned agents from a compiled rewardlang spec.

`rcrl_backend.train(spec, ...) -> Run` is the Python API (see `rcrl_backend.api`). It is loaded on
first use, so that importing the package (as the command line does) loads no JAX.
"""

__all__ = ["Run", "RunGroup", "train"]


def __getattr__(name: str):
    if name in __all__:
        from rcrl_backend import api

        return getattr(api, name)
    raise AttributeError(f"module 'rcrl_backend' has no attribute {name!r}")
