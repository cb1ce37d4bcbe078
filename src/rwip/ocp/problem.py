"""The optimal control problem, described apart from any solver (thesis §4.2.1).

Discrete problem on the grid ``t_k = k·dt``, ``k = 0..N`` (``N = horizon / dt``)::

    min_{x_1..x_N, u_0..u_{N-1}}  J = dt · ( Σ_{k=0}^{N-1} (x_k'Qx_k + u_k'Ru_k) + x_N'Qx_N )
    s.t.  x_0 = x0                                  (solver parameter)
          x_{k+1} = F(x_k, u_k, p)                  (RK4 of the plant, ``substeps`` per dt)
          |u_k| ≤ u_max,  |φ̇_{n,k}| ≤ φ̇_max        (k ≥ 1 for the states)

With ``terminal="lqr"`` the last term ``dt·x_N'Qx_N`` becomes ``x_N'P x_N``, P the
plant's own discrete Riccati solution (a third solver parameter).

``J`` is :func:`rwip.criteria.trajectory_cost` (the same function scores every
policy), ``F`` is :meth:`rwip.plant.Plant.casadi_rk4` and ``p`` the plant parameter
vector (a second solver parameter), so one solver serves every plant.

Thesis erratum (docs/errata.md E3): eq 4.4 integrates ``l(x, u)``; the constraint is of
course the dynamics ``f(x, u)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rwip.errors import ConfigError


def _validated_grid(horizon: float, dt: float) -> int:
    if not dt > 0:
        raise ConfigError("ocp.dt", f"must be > 0 (got {dt!r})")
    if not horizon > 0:
        raise ConfigError("ocp.horizon", f"must be > 0 (got {horizon!r})")
    n = int(round(horizon / dt))
    if n < 1 or abs(n * dt - horizon) > 1e-9 * max(1.0, horizon):
        raise ConfigError("ocp.horizon", f"({horizon}) must be a multiple of ocp.dt ({dt})")
    return n


#: Terminal weights of :class:`OcpProblem` (``ocp.terminal``).
TERMINALS: tuple[str, ...] = ("none", "lqr")


@dataclass(frozen=True)
class WindowBox:
    """Bounds on the pendulum's angles and rates over the horizon's final window.

    Imposed as state bounds, they turn the OCP into the question "can the success
    criterion be met at all from this state on this plant?" (the achievable ceiling,
    :mod:`rwip.evaluation.ceiling`).

    Parameters
    ----------
    window : float
        Final window, s (the samples with ``t_k >= T - window``).
    theta_max : float
        Bound on |θ1|, |θ2|, rad.
    thetadot_max : float
        Bound on |θ̇1|, |θ̇2|, rad/s.
    tighten : float
        Factor (≤ 1) on both bounds, so that the solver's tolerances leave the
        returned trajectory strictly inside the criterion (``ocp.window_tighten``,
        ``robustness.ceiling.tighten``).
    key : str
        Configuration section named in errors (a label, not a setting).
    """

    window: float
    theta_max: float
    thetadot_max: float
    tighten: float
    key: str = "window_box"

    def __post_init__(self) -> None:
        for name in ("window", "theta_max", "thetadot_max"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{self.key}.{name}", f"must be > 0 (got {getattr(self, name)!r})")
        if not 0 < self.tighten <= 1:
            raise ConfigError(f"{self.key}.tighten", f"must lie in (0, 1] (got {self.tighten!r})")


@dataclass(frozen=True)
class OcpProblem:
    """The OCP: horizon, grid, weights and bounds.

    Every field is required: the values live in ``conf/ocp`` (build with
    :meth:`from_config`, changing fields by keyword where needed).

    Parameters
    ----------
    horizon : float
        Prediction horizon T, s (thesis: 4 s; an MPC uses a shorter one).
    dt : float
        Control interval and RK4 step, s (thesis: 10 ms).
    Q : sequence of float, (6,)
        Diagonal state weights, per state unit squared.
    R : sequence of float, (2,)
        Diagonal input weights, 1/A².
    u_max : float
        Current bound |i_n| ≤ u_max, A.
    phidot_max : float
        Wheel speed bound |φ̇_n| ≤ phidot_max, rad/s.
    substeps : int
        RK4 steps per control interval.
    terminal : {"none", "lqr"}
        ``none`` (the thesis): the final state is weighted by ``dt·Q`` like every other.
        ``lqr``: the final state is weighted by ``P``, the discrete Riccati solution of
        *each plant's own* linearisation with the stage weights ``dt·Q`` (``dt·expert_Q`` when set), ``dt·R``
        (the infinite-horizon cost-to-go), so the finite-horizon optimum stays a
        stabilising feedback up to its last step instead of letting the state drift.
        The reported cost (:func:`rwip.criteria.trajectory_cost`) is the thesis's in
        both cases.
    expert_Q : sequence of float, (6,), or None
        State weights the optimisation uses instead of ``Q`` (``ocp.expert_Q``), in the
        stage cost, the terminal Riccati design and the LQR guess; ``Q`` stays the
        weight of every reported cost. None (the thesis): the optimisation's weights
        are ``Q``.

    Attributes
    ----------
    n_steps : int
        N = horizon / dt.
    """

    horizon: float
    dt: float
    Q: tuple[float, ...]
    R: tuple[float, ...]
    u_max: float
    phidot_max: float
    substeps: int
    terminal: str
    expert_Q: tuple[float, ...] | None
    n_steps: int = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "Q", tuple(float(v) for v in self.Q))
        object.__setattr__(self, "R", tuple(float(v) for v in self.R))
        object.__setattr__(self, "n_steps", _validated_grid(float(self.horizon), float(self.dt)))
        if len(self.Q) != 6 or any(q < 0 for q in self.Q):
            raise ConfigError("ocp.Q", f"must be 6 weights >= 0 (got {list(self.Q)})")
        if self.expert_Q is not None:
            object.__setattr__(self, "expert_Q", tuple(float(v) for v in self.expert_Q))
            if len(self.expert_Q) != 6 or any(q < 0 for q in self.expert_Q):
                raise ConfigError("ocp.expert_Q", f"must be 6 weights >= 0 or null (got {list(self.expert_Q)})")
        if len(self.R) != 2 or any(r <= 0 for r in self.R):
            raise ConfigError("ocp.R", f"must be 2 weights > 0 (got {list(self.R)})")
        if not self.u_max > 0:
            raise ConfigError("ocp.u_max", f"must be > 0 (got {self.u_max!r})")
        if not self.phidot_max > 0:
            raise ConfigError("ocp.phidot_max", f"must be > 0 (got {self.phidot_max!r})")
        if self.terminal not in TERMINALS:
            raise ConfigError("ocp.terminal", f"must be one of {', '.join(TERMINALS)} (got {self.terminal!r})")
        if not (isinstance(self.substeps, (int, np.integer)) and self.substeps >= 1):
            raise ConfigError("ocp.rk4_substeps", f"must be an integer >= 1 (got {self.substeps!r})")

    @classmethod
    def from_config(cls, ocp: Any, **overrides: Any) -> "OcpProblem":
        """Build from the ``ocp`` section (:class:`rwip.config.schema.OcpSection`).

        ``overrides`` replace fields, e.g. ``horizon=1.0`` for an MPC.
        """
        kwargs = dict(
            horizon=ocp.horizon, dt=ocp.dt, Q=tuple(ocp.Q), R=tuple(ocp.R),
            u_max=ocp.u_max, phidot_max=ocp.phidot_max, substeps=ocp.rk4_substeps, terminal=ocp.terminal,
            expert_Q=None if ocp.expert_Q is None else tuple(ocp.expert_Q),
        )
        kwargs.update(overrides)
        return cls(**kwargs)

    # ------------------------------------------------------------------ helpers
    @property
    def objective_q(self) -> tuple[float, ...]:
        """The state weights the optimisation uses, (6,): ``expert_Q``, else ``Q``."""
        return self.Q if self.expert_Q is None else self.expert_Q

    @property
    def r_diag(self) -> np.ndarray:
        """R diagonal, (2,)."""
        return np.asarray(self.R)

    @property
    def t(self) -> np.ndarray:
        """Grid times t_0..t_N, (N + 1,), s."""
        return np.arange(self.n_steps + 1) * self.dt

    def x_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper state bounds, each (6,) (±inf where unbounded)."""
        ub = np.array([np.inf, np.inf, np.inf, np.inf, self.phidot_max, self.phidot_max])
        return -ub, ub

    def u_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper current bounds, each (2,), A."""
        ub = np.full(2, self.u_max)
        return -ub, ub

    def bound_violation(self, x: np.ndarray, u: np.ndarray) -> float:
        """Largest bound violation of a trajectory (≥ 0), in the bounds' units.

        ``x`` (N + 1, 6) — the initial state is excluded (it is given, not chosen) —
        and ``u`` (N, 2).
        """
        x = np.asarray(x, float)
        u = np.asarray(u, float)
        vx = np.abs(x[1:, 4:6]).max(initial=0.0) - self.phidot_max
        vu = np.abs(u).max(initial=0.0) - self.u_max
        return float(max(vx, vu, 0.0))

    def window_box(self, box: "WindowBox") -> tuple[np.ndarray, np.ndarray]:
        """State bounds of x_1..x_N with ``box`` imposed on its final window.

        Parameters
        ----------
        box : WindowBox
            The success criterion's final-window bounds.

        Returns
        -------
        lo, hi : ndarray, (N, 6)
            Bounds of x_1..x_N: the wheel-speed bound everywhere, and on the samples
            with ``t_k >= T - box.window`` also ``|θ| <= box.theta_max`` and
            ``|θ̇| <= box.thetadot_max`` (scaled by ``box.tighten``).
        """
        xl, xu = self.x_bounds()
        hi = np.tile(xu, (self.n_steps, 1))
        # Samples t_k >= T - window, k = 1..N: the last floor(window/dt) + 1 of them,
        # the same samples rwip.criteria counts.
        n_win = int(np.floor(box.window / self.dt + 1e-9)) + 1
        if not 1 <= n_win <= self.n_steps:
            raise ConfigError(f"{box.key}.window", f"{box.window} s does not fit the horizon "
                              f"({self.horizon} s) on dt = {self.dt} s")
        hi[-n_win:, 0:2] = np.minimum(hi[-n_win:, 0:2], box.tighten * box.theta_max)
        hi[-n_win:, 2:4] = np.minimum(hi[-n_win:, 2:4], box.tighten * box.thetadot_max)
        return -hi, hi

    def key(self) -> tuple:
        """Hashable identity of the problem (what a compiled solver depends on)."""
        key = (round(self.horizon, 12), round(self.dt, 12), self.Q, self.R, self.u_max, self.phidot_max, self.substeps)
        # The thesis problem keeps its earlier key: existing shard manifests stay valid.
        if self.terminal != "none":
            key = (*key, ("terminal", self.terminal))
        if self.objective_q != self.Q:
            key = (*key, ("expert_Q", self.objective_q))
        return key
