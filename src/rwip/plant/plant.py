"""Numerical front end of the symbolic model: batched, per-row parameters.

All functions here evaluate the single derivation in :mod:`rwip.plant.model`; they are
compiled once to native code (:mod:`rwip.casadi_build`) and mapped over batches.
"""

from __future__ import annotations

import functools

import casadi as ca
import numpy as np

from rwip.casadi_build import BatchFunction
from rwip.plant import model
from rwip.plant.params import N_PARAMS, PlantParams, stack_params


@functools.lru_cache(maxsize=None)
def _batch(name: str) -> BatchFunction:
    makers = {
        "xdot": model.xdot_function,
        "rk4": model.rk4_function,
        "terms": model.terms_function,
        "lin": model.linearization_function,
    }
    return BatchFunction(makers[name]())


def _rows(x: np.ndarray, width: int, what: str) -> tuple[np.ndarray, bool]:
    arr = np.asarray(x, dtype=float)
    single = arr.ndim == 1
    arr = np.atleast_2d(arr)
    if arr.shape[1] != width:
        raise ValueError(f"{what} must have {width} columns, got shape {np.shape(x)}")
    return arr, single


class Plant:
    """The pendulum with two reaction wheels, evaluated on numpy batches.

    Parameters
    ----------
    params : PlantParams, optional
        Default parameters for every row (nominal Table 4.1 with errata if omitted).
        Each method also accepts ``params=`` as one set, a list of B sets, or a
        ``(B, N_PARAMS)`` array, so one batch can hold B different plants.

    Notes
    -----
    Shapes: states ``(B, 6)``, inputs ``(B, 2)``; a 1-D input gives a 1-D output.
    """

    nx = model.NX
    nu = model.NU

    def __init__(self, params: PlantParams | None = None) -> None:
        self.params = params if params is not None else PlantParams()

    # -------------------------------------------------------------- symbolic
    @staticmethod
    def casadi_xdot() -> ca.Function:
        """``f(x, u, p)`` as a CasADi Function (p: ``N_PARAMS`` vector), for the OCP."""
        return model.xdot_function()

    @staticmethod
    def casadi_rk4(substeps: int = 1) -> ca.Function:
        """RK4 integrator ``F(x, u, p, dt)`` as a CasADi Function, for the OCP."""
        return model.rk4_function(substeps)

    # ------------------------------------------------------------ numerical
    def param_matrix(self, batch: int, params=None) -> np.ndarray:
        """``(batch, N_PARAMS)`` parameter rows (``params`` or the plant's own)."""
        return stack_params(self.params if params is None else params, batch)

    def xdot(self, x: np.ndarray, u: np.ndarray, params=None) -> np.ndarray:
        """Continuous dynamics f(x, u): ``(B, 6), (B, 2) -> (B, 6)`` (rad/s, rad/s²)."""
        xs, single = _rows(x, 6, "x")
        us, _ = _rows(np.broadcast_to(u, (xs.shape[0], 2)) if np.ndim(u) == 1 else u, 2, "u")
        (out,) = _batch("xdot")(xs, us, self.param_matrix(xs.shape[0], params))
        return out[0] if single else out

    def step(self, x: np.ndarray, u: np.ndarray, dt: float, params=None) -> np.ndarray:
        """One RK4 step of length ``dt`` s with u held constant: ``(B, 6), (B, 2) -> (B, 6)``."""
        xs, single = _rows(x, 6, "x")
        us, _ = _rows(np.broadcast_to(u, (xs.shape[0], 2)) if np.ndim(u) == 1 else u, 2, "u")
        (out,) = _batch("rk4")(xs, us, self.param_matrix(xs.shape[0], params), np.array([dt]))
        return out[0] if single else out

    def terms(self, x: np.ndarray, u: np.ndarray | None = None, params=None) -> dict[str, np.ndarray]:
        """Model terms at the given states.

        Returns M (B, 4, 4), C (B, 4), G (B, 4), tau (B, 4) in SI units, T and V (B,)
        in J, and r_com (B, 3), the centre of mass in the base frame (m).
        """
        xs, single = _rows(x, 6, "x")
        us = np.zeros((xs.shape[0], 2)) if u is None else _rows(np.broadcast_to(u, (xs.shape[0], 2)), 2, "u")[0]
        m, c, g, tau, t, v, r = _batch("terms")(xs, us, self.param_matrix(xs.shape[0], params))
        out = {
            "M": m.reshape(-1, 4, 4).transpose(0, 2, 1), "C": c, "G": g, "tau": tau,
            "T": t[:, 0], "V": v[:, 0], "r_com": r,
        }
        return {k: v[0] for k, v in out.items()} if single else out

    def mass_matrix(self, x: np.ndarray, params=None) -> np.ndarray:
        """M(q) at the states' angles, ``(B, 4, 4)`` kg m²."""
        return self.terms(x, params=params)["M"]

    def energy(self, x: np.ndarray, params=None) -> np.ndarray:
        """Total mechanical energy T + V (gravity and springs), J, shape ``(B,)``."""
        t = self.terms(x, params=params)
        return t["T"] + t["V"]

    def power(self, x: np.ndarray, u: np.ndarray, params=None) -> np.ndarray:
        """Power of the generalized forces, q̇ᵀτ, W, shape ``(B,)`` (= dE/dt)."""
        xs, single = _rows(x, 6, "x")
        tau = self.terms(xs, u, params=params)["tau"]
        out = np.einsum("bi,bi->b", xs[:, 2:], tau)
        return out[0] if single else out

    def linearize(self, x0: np.ndarray | None = None, u0: np.ndarray | None = None, params=None) -> tuple[np.ndarray, np.ndarray]:
        """Jacobians ``A = ∂f/∂x`` (6, 6) and ``B = ∂f/∂u`` (6, 2) at (x0, u0).

        Defaults to the upright origin with zero current. With nonzero spring rest
        angles the origin is not an equilibrium; A and B are still the Jacobians there.
        """
        x0 = np.zeros(6) if x0 is None else np.asarray(x0, float)
        u0 = np.zeros(2) if u0 is None else np.asarray(u0, float)
        p = self.params.to_vector() if params is None else np.asarray(
            params.to_vector() if isinstance(params, PlantParams) else params, float)
        a, b = _batch("lin")(x0[None], u0[None], p.reshape(1, N_PARAMS))
        return a.reshape(6, 6, order="F"), b.reshape(6, 2, order="F")
