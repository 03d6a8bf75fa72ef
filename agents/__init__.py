"""Learned agents for tocc_env: the SB3 adapter, training, shipped models, the ``tocc`` command."""

__all__ = ["load_policy"]


def __getattr__(name: str):
    # Lazy, so that `tocc --help` does not import the environment and its numba kernels.
    if name == "load_policy":
        from agents.policies import load_policy
        return load_policy
    raise AttributeError(f"module 'agents' has no attribute {name!r}")
