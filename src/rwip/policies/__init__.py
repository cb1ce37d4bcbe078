"""One Policy interface for every controller (see :mod:`rwip.policies.base`)."""

from rwip.policies.base import LinearPolicy, Policy, ZeroPolicy, lqr_gain, lqr_policy

__all__ = ["Policy", "ZeroPolicy", "LinearPolicy", "lqr_gain", "lqr_policy", "load_policy", "WindowPolicy",
           "StatefulPolicy"]

# The neural policies import torch (seconds): load them only when asked for, so the
# model-based policies stay light for OCP workers.
_LAZY = {"load_policy": "rwip.policies.exported", "WindowPolicy": "rwip.policies.neural",
         "StatefulPolicy": "rwip.policies.neural"}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'rwip.policies' has no attribute {name!r}")
