"""rcrl_backend: trains reward-conditioned agents from a compiled rewardlang spec.

`rcrl_backend.train(spec, ...) -> Run` is the Python API (see `rcrl_backend.api`), and
`rcrl_backend.load_policy(path) -> Policy` the trained policy to act with (`rcrl_backend.deploy`).
`train(..., callbacks=[...])` takes `Callback`s (`EarlyStopping`; the loggers `WandB`, `MLflow`).
They are loaded on first use, so that importing the package (as the command line does) loads no JAX.
"""

__all__ = ["Run", "RunGroup", "train", "load_policy", "Policy", "Callback", "EarlyStopping", "WandB", "MLflow"]


def __getattr__(name: str):
    if name in ("Callback", "EarlyStopping"):
        from rcrl_backend import callbacks

        return getattr(callbacks, name)
    if name in ("WandB", "MLflow"):
        from rcrl_backend import loggers

        return getattr(loggers, name)
    if name in ("load_policy", "Policy"):
        from rcrl_backend import deploy

        return getattr(deploy, name)
    if name in __all__:
        from rcrl_backend import api

        return getattr(api, name)
    raise AttributeError(f"module 'rcrl_backend' has no attribute {name!r}")
