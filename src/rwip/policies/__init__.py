"""One Policy interface for every controller (see :mod:`rwip.policies.base`)."""

from rwip.policies.base import LinearPolicy, Policy, ZeroPolicy, lqr_gain, lqr_policy

__all__ = ["Policy", "ZeroPolicy", "LinearPolicy", "lqr_gain", "lqr_policy"]
