"""The equations of motion, derived once, symbolically, by Euler–Lagrange (thesis ch. 3).

Conventions (docs/plant.md): generalized coordinates ``q = [θ1, θ2, φ1, φ2]``, state
``x = [θ1, θ2, θ̇1, θ̇2, φ̇1, φ̇2]``, input ``u = [i1, i2]`` (A). Orientation
``R = Ry(θ1) Rx(θ2)`` (active rotations), z up, gravity along −z, q = 0 upright.
Wheel n spins about ``a_n = Rz(±α/2) e_x`` and φ_n is its angle *relative to the
pendulum*, so the motor torque ``K i_n`` and the wheel friction act in the wheel rows
only and the reaction on the pendulum comes through the mass matrix.

Thesis errata handled here (docs/errata.md E2, E3): eq 3.5 with ḡ = [0, 0, −9.81] is the
potential of a hanging pendulum — we take ``V = m g z_com``, so gravity destabilises
the upright; eq 3.2 prints the passive rotation; eq 3.9 applies friction to angles and
the motor torque to the link rows — here friction acts on velocities and the torque
on the relative wheel angles.

Every consumer (OCP, simulator, twin, LQR) uses :func:`derivation`; nothing else in
rwip writes the dynamics down.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import casadi as ca

from rwip.plant.params import N_PARAMS, PARAM_NAMES

STATE_NAMES: tuple[str, ...] = ("theta1", "theta2", "theta1_dot", "theta2_dot", "phi1_dot", "phi2_dot")
STATE_UNITS: tuple[str, ...] = ("rad", "rad", "rad/s", "rad/s", "rad/s", "rad/s")
INPUT_NAMES: tuple[str, ...] = ("i1", "i2")
INPUT_UNITS: tuple[str, ...] = ("A", "A")
NX, NU, NQ = 6, 2, 4


def rot_x(a: ca.SX) -> ca.SX:
    """Active rotation about x by angle ``a``."""
    c, s = ca.cos(a), ca.sin(a)
    return ca.vertcat(ca.horzcat(1, 0, 0), ca.horzcat(0, c, -s), ca.horzcat(0, s, c))


def rot_y(a: ca.SX) -> ca.SX:
    """Active rotation about y by angle ``a``."""
    c, s = ca.cos(a), ca.sin(a)
    return ca.vertcat(ca.horzcat(c, 0, s), ca.horzcat(0, 1, 0), ca.horzcat(-s, 0, c))


def rot_z(a: ca.SX) -> ca.SX:
    """Active rotation about z by angle ``a``."""
    c, s = ca.cos(a), ca.sin(a)
    return ca.vertcat(ca.horzcat(c, -s, 0), ca.horzcat(s, c, 0), ca.horzcat(0, 0, 1))


@dataclass(frozen=True)
class Derivation:
    """Symbolic model: every expression is in terms of ``x``, ``u`` and ``p``.

    Attributes
    ----------
    x, u, p : casadi.SX
        State (6), input (2) and parameter vector (``N_PARAMS``, order
        :data:`rwip.plant.params.PARAM_NAMES`).
    M : casadi.SX
        Mass matrix M(q), (4, 4), kg m².
    C : casadi.SX
        Coriolis and centrifugal terms C(q, q̇), (4,), N m.
    G : casadi.SX
        Gravity and spring terms ∂V/∂q, (4,), N m.
    tau : casadi.SX
        Generalized forces τ(u, q̇) (motor torques, friction), (4,), N m.
    xdot : casadi.SX
        f(x, u, p), (6,).
    T, V : casadi.SX
        Kinetic and potential energy, J (scalars).
    r_com : casadi.SX
        Centre of mass in the base frame, (3,), m.
    """

    x: ca.SX
    u: ca.SX
    p: ca.SX
    M: ca.SX
    C: ca.SX
    G: ca.SX
    tau: ca.SX
    xdot: ca.SX
    T: ca.SX
    V: ca.SX
    r_com: ca.SX


@functools.lru_cache(maxsize=1)
def derivation() -> Derivation:
    """Derive the Lagrangian model symbolically (cached per process)."""
    p = ca.SX.sym("p", N_PARAMS)
    prm = {name: p[i] for i, name in enumerate(PARAM_NAMES)}
    th1, th2, ph1, ph2 = (ca.SX.sym(n) for n in ("theta1", "theta2", "phi1", "phi2"))
    dth1, dth2, dph1, dph2 = (ca.SX.sym(n) for n in ("theta1_dot", "theta2_dot", "phi1_dot", "phi2_dot"))
    i1, i2 = ca.SX.sym("i1"), ca.SX.sym("i2")
    q = ca.vertcat(th1, th2, ph1, ph2)
    dq = ca.vertcat(dth1, dth2, dph1, dph2)

    # Pendulum angular velocity in the body frame: R^T dR/dt = Rx^T (Ry^T dRy) Rx + Rx^T dRx.
    e_x = ca.DM([1, 0, 0])
    e_y = ca.DM([0, 1, 0])
    omega_b = rot_x(th2).T @ (e_y * dth1) + e_x * dth2

    i_p = ca.vertcat(
        ca.horzcat(prm["I_xx"], prm["I_xy"], prm["I_xz"]),
        ca.horzcat(prm["I_xy"], prm["I_yy"], prm["I_yz"]),
        ca.horzcat(prm["I_xz"], prm["I_yz"], prm["I_zz"]),
    )
    kinetic = 0.5 * omega_b.T @ i_p @ omega_b

    # Wheels: central inertia (spin + transverse) about axes a_n = Rz(±α/2) e_x; their
    # mass is part of m_p and I_p already.
    spin = prm["I_w"] + prm["I_rotor"]
    for sign, dphi in ((+1, dph1), (-1, dph2)):
        a = rot_z(sign * prm["alpha"] / 2) @ e_x
        j_w = spin * (a @ a.T) + prm["I_wt"] * (ca.DM.eye(3) - a @ a.T)
        omega_w = omega_b + a * dphi
        kinetic += 0.5 * omega_w.T @ j_w @ omega_w

    # Potential: gravity on the centre of mass (z up, so an upright pendulum sits at
    # the maximum) plus the base springs about their rest angles.
    r_com = rot_y(th1) @ rot_x(th2) @ ca.vertcat(0, 0, prm["l_p"])
    potential = (
        prm["m_p"] * prm["g"] * r_com[2]
        + 0.5 * prm["k1"] * (th1 - prm["theta1_0"]) ** 2
        + 0.5 * prm["k2"] * (th2 - prm["theta2_0"]) ** 2
    )

    mass = ca.hessian(kinetic, dq)[0]
    momentum = ca.gradient(kinetic, dq)
    coriolis = ca.jacobian(momentum, q) @ dq - ca.gradient(kinetic, q)
    gravity = ca.gradient(potential, q)
    tau = ca.vertcat(
        -prm["b1"] * dth1,
        -prm["b2"] * dth2,
        prm["K"] * i1 - prm["b_w1"] * dph1,
        prm["K"] * i2 - prm["b_w2"] * dph2,
    )
    ddq = ca.solve(mass, tau - coriolis - gravity)

    x = ca.vertcat(th1, th2, dth1, dth2, dph1, dph2)
    u = ca.vertcat(i1, i2)
    # φ1, φ2 are cyclic: nothing depends on them, so the state omits them.
    zero_phi = {ph1: 0, ph2: 0}
    sub = lambda e: ca.substitute(e, ca.vertcat(*zero_phi), ca.DM.zeros(2))  # noqa: E731
    xdot = ca.vertcat(dth1, dth2, ddq)
    return Derivation(
        x=x, u=u, p=p,
        M=sub(mass), C=sub(coriolis), G=sub(gravity), tau=tau,
        xdot=sub(xdot),
        T=sub(kinetic), V=sub(potential), r_com=r_com,
    )


def xdot_function() -> ca.Function:
    """CasADi ``Function('xdot', [x, u, p], [f])`` — the continuous dynamics for the OCP."""
    d = derivation()
    return ca.Function("rwip_xdot", [d.x, d.u, d.p], [d.xdot], ["x", "u", "p"], ["xdot"])


def rk4_function(substeps: int = 1) -> ca.Function:
    """CasADi ``Function('rk4', [x, u, p, dt], [x_next])``: explicit RK4, zero-order-hold input.

    Parameters
    ----------
    substeps : int
        RK4 steps of length ``dt / substeps`` inside one call.
    """
    d = derivation()
    f = xdot_function()
    dt = ca.SX.sym("dt")
    h = dt / substeps
    xk = d.x
    for _ in range(substeps):
        k1 = f(xk, d.u, d.p)
        k2 = f(xk + h / 2 * k1, d.u, d.p)
        k3 = f(xk + h / 2 * k2, d.u, d.p)
        k4 = f(xk + h * k3, d.u, d.p)
        xk = xk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function(f"rwip_rk4_{substeps}", [d.x, d.u, d.p, dt], [xk], ["x", "u", "p", "dt"], ["x_next"])


def terms_function() -> ca.Function:
    """``Function('terms', [x, u, p], [M, C, G, tau, T, V, r_com])`` for analysis and tests."""
    d = derivation()
    return ca.Function(
        "rwip_terms", [d.x, d.u, d.p], [ca.densify(e) for e in (d.M, d.C, d.G, d.tau, d.T, d.V, d.r_com)],
        ["x", "u", "p"], ["M", "C", "G", "tau", "T", "V", "r_com"],
    )


def linearization_function() -> ca.Function:
    """``Function('lin', [x, u, p], [A, B])``: Jacobians of f at (x, u), (6, 6) and (6, 2)."""
    d = derivation()
    return ca.Function(
        "rwip_lin", [d.x, d.u, d.p],
        [ca.densify(ca.jacobian(d.xdot, d.x)), ca.densify(ca.jacobian(d.xdot, d.u))], ["x", "u", "p"], ["A", "B"],
    )
