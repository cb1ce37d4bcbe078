"""The OCP and its solvers: known answers (second transcription, LQR, x0 = 0, bounds,
consistency with the plant's own RK4) and clear configuration errors."""

from __future__ import annotations

import dataclasses
import inspect
import typing

import casadi as ca
import numpy as np
import pytest

from rwip.config import compose
from rwip.criteria import trajectory_cost
from rwip.errors import ConfigError
from rwip.ocp import OcpProblem, build_solver
from rwip.ocp.problem import WindowBox
from rwip.ocp.solver import SOLVERS, IpoptSolver
from rwip.plant import Plant, PlantParams

# Horizon 1 s (N = 100) keeps every solve well under a second; one compiled library
# (cached in RWIP_CACHE / ~/.cache/rwip) serves all tests here and in test_generate.py.
# The thesis's problem (ocp=thesis_4s); the terminal weight has tests of its own below.
SHORT = ["ocp=thesis_4s", "ocp.horizon=1.0", "plant.source=config", "tracking.enabled=false"]
X0S = np.array([[0.3, -0.2, 1.0, -2.0, 100.0, -250.0], [-0.5, 0.4, 3.0, 2.0, -280.0, 50.0]])


@pytest.fixture(scope="module")
def cfg():
    return compose(SHORT)


@pytest.fixture(scope="module")
def problem(cfg):
    return OcpProblem.from_config(cfg.ocp)


@pytest.fixture(scope="module")
def solver(problem, cfg):
    return build_solver(problem, cfg.ocp)


@pytest.fixture(scope="module")
def nominal(cfg):
    return cfg.plant.params.to_params()


def _gauss_newton(problem, ocp, **change):
    """IpoptSolver with the Gauss-Newton Hessian and the settings of ``ocp``, ``change`` applied."""
    kwargs = dict(hessian="gauss-newton", compile=ocp.compile, tol=ocp.tol, max_iter=ocp.max_iter,
                  max_cpu_time=ocp.max_cpu_time, guess=ocp.guess, fallback=ocp.fallback)
    kwargs.update(change)
    return IpoptSolver(problem, **kwargs)


def test_problem_from_config_is_the_thesis_ocp():
    p = OcpProblem.from_config(compose(["ocp=thesis_4s"]).ocp)
    assert p.n_steps == 400 and p.dt == 0.01
    assert p.Q == (5e4, 5e4, 500.0, 100.0, 1e-2, 1e-2) and p.R == (1e-5, 1e-5)
    assert (p.u_max, p.phidot_max) == (3.0, 300.0) and p.terminal == "none"
    assert OcpProblem.from_config(compose([]).ocp, horizon=1.0).n_steps == 100
    assert p.expert_Q is None and p.objective_q == p.Q
    # The default expert is the same problem with the terminal Riccati weight and its own,
    # faster state weights (the angles and their rates x 20), nothing else.
    default = OcpProblem.from_config(compose([]).ocp)
    assert default.terminal == "lqr"
    assert default.expert_Q == tuple(20 * q for q in p.Q[:4]) + p.Q[4:]
    assert dataclasses.replace(default, terminal="none", expert_Q=None) == p


def test_the_stabilising_expert_settles_where_the_thesis_ocp_drifts_off(cfg, nominal):
    """Mass 0, springs 0.8 (an open-loop-stable, soft plant), random states of the sampling
    box: the 4 s optimum without a terminal weight lets the state drift out of the success
    window in its last half-second on some of them; with the plant's own Riccati weight
    every one settles (the measurement behind the default: docs/ocp.md)."""
    from rwip.criteria import is_success

    plant = nominal.perturbed(0.0, 0.8, 1.0, holder_height=cfg.plant.mass_holder_height)
    rng = np.random.default_rng(12)
    hi = np.array([cfg.sampling.theta_max] * 2 + [cfg.sampling.thetadot_max] * 2 + [cfg.sampling.phidot_max] * 2)
    x0s = rng.uniform(-hi, hi, size=(12, 6))
    settled = {}
    for name in ("thesis_4s", "stabilising"):
        c = compose([f"ocp={name}"])
        solver = build_solver(OcpProblem.from_config(c.ocp), c.ocp)
        xs = []
        for x0 in x0s:
            res = solver.solve(x0, plant.to_vector())
            assert res.success
            xs.append(res.x)
        settled[name] = is_success(np.stack(xs), c.ocp.dt, c.evaluate.success)
    assert settled["stabilising"].all(), settled
    assert (~settled["thesis_4s"]).sum() >= 2, settled


def test_the_window_box_expert_settles_where_the_terminal_weight_alone_is_too_slow(cfg, nominal):
    """Mass 0.3, springs 0.8 (the training box's softest, heaviest corner, on which the
    Q/R-optimal feedback is slowest): with ocp.window_box the data's optimum meets
    filter.final's window wherever the bounded problem is feasible, and it costs little
    more; without it some optima are still outside the window at 3.5 s."""
    from rwip.criteria import is_success
    from rwip.ocp.generate import expert_box, solve_expert

    plant = nominal.perturbed(0.3, 0.8, 1.0, holder_height=cfg.plant.mass_holder_height).to_vector()
    rng = np.random.default_rng(3)
    hi = np.array([cfg.sampling.theta_max] * 2 + [cfg.sampling.thetadot_max] * 2 + [cfg.sampling.phidot_max] * 2)
    x0s = rng.uniform(-hi, hi, size=(10, 6))
    c = compose(["ocp.window_box=true"])
    box = expert_box(c)
    # The default expert bounds its optimum; the thesis's OCP does not.
    assert box is not None and expert_box(compose([])) == box and expert_box(compose(["ocp=thesis_4s"])) is None
    solver = build_solver(OcpProblem.from_config(c.ocp), c.ocp)
    plain, boxed, used, costs = [], [], [], []
    for x0 in x0s:
        free = solver.solve(x0, plant)
        res, was_boxed = solve_expert(solver, x0, plant, box)
        plain.append(free.x)
        boxed.append(res.x)
        used.append(was_boxed)
        costs.append(res.cost / free.cost)
    crit = c.evaluate.success
    settled_plain, settled_boxed = is_success(np.stack(plain), 0.01, crit), is_success(np.stack(boxed), 0.01, crit)
    assert settled_boxed[np.array(used)].all() and np.mean(used) >= 0.9
    assert settled_boxed.sum() > settled_plain.sum()
    assert max(costs) < 1.1  # the cost is the same function; bounds cost a little more


def test_optimum_agrees_with_a_second_transcription(problem, cfg, nominal):
    # Fast path: interleaved multiple shooting, Gauss-Newton Hessian, compiled C, LQR
    # guess. Second: CasADi Opti (x0 a decision variable with an equality), exact
    # Hessian, CasADi VM, zero guess. Same optimum to 1e-6 relative cost.
    fast = build_solver(problem, cfg.ocp, tol=1e-8)
    naive = build_solver(problem, cfg.ocp, solver="opti_naive", tol=1e-8)
    for x0 in X0S:
        a, b = fast.solve(x0, nominal), naive.solve(x0, nominal)
        assert a.success and b.success, (a.status, b.status)
        assert abs(a.cost - b.cost) <= 1e-6 * b.cost
        assert np.max(np.abs(a.u - b.u)) < 1e-2  # same currents, not only the same cost


def _finite_horizon_lqr_value(problem: OcpProblem, params: PlantParams, x0: np.ndarray) -> float:
    """x0' P_0 x0 of the Riccati recursion for J = dt (Σ x'Qx + u'Ru + x_N'Qx_N) on the
    RK4 step's Jacobians at the origin."""
    F = Plant.casadi_rk4(problem.substeps)
    x, u = ca.SX.sym("x", 6), ca.SX.sym("u", 2)
    xn = F(x, u, params.to_vector(), problem.dt)
    jac = ca.Function("rk4_jacobians", [x, u], [ca.jacobian(xn, x), ca.jacobian(xn, u)])
    a, b = (np.array(m) for m in jac(np.zeros(6), np.zeros(2)))
    q, r = problem.dt * np.diag(problem.Q), problem.dt * np.diag(problem.R)
    p = q.copy()
    for _ in range(problem.n_steps):
        k = np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)
        p = q + a.T @ p @ (a - b @ k)
    return float(x0 @ p @ x0)


def test_the_terminal_weight_removes_the_end_arcs_of_the_finite_horizon_feedback(nominal):
    """The reason for train.drop_final, on the plant's linearisation: the finite-horizon
    Riccati gain of the thesis's 4 s problem collapses over its last second (the end
    arcs the networks imitated); started from the stabilising expert's terminal P it is
    the stationary LQR gain at every step (to the RK4-vs-ZOH discretisation)."""
    from rwip.plant import Plant as NumericPlant
    from rwip.policies.base import lqr_gain

    c = compose(["plant.source=config"])
    problem = OcpProblem.from_config(c.ocp)
    F = Plant.casadi_rk4(problem.substeps)
    x, u = ca.SX.sym("x", 6), ca.SX.sym("u", 2)
    jac = ca.Function("j", [x, u], [ca.jacobian(F(x, u, nominal.to_vector(), problem.dt), v) for v in (x, u)])
    a, b = (np.array(m) for m in jac(np.zeros(6), np.zeros(2)))
    q, r = problem.dt * np.diag(problem.Q), problem.dt * np.diag(problem.R)
    k_inf, p_inf = lqr_gain(*NumericPlant(nominal).linearize(), q, r, problem.dt)

    def gains(p_terminal):
        p, out = p_terminal, []
        for _ in range(problem.n_steps):
            k = np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)
            p = q + a.T @ p @ (a - b @ k)
            out.append(k)
        return np.array(out[::-1])  # out[k]: the gain applied at step k

    dev = lambda ks: np.linalg.norm(ks - k_inf, axis=(1, 2)) / np.linalg.norm(k_inf)  # noqa: E731
    thesis, stabilising = dev(gains(q)), dev(gains(p_inf))
    last_second = slice(problem.n_steps - 100, problem.n_steps)
    assert thesis[:100].max() < 1e-3 and thesis[last_second].max() > 0.5  # end arcs
    assert np.linalg.norm(gains(q)[-1]) < 0.1 * np.linalg.norm(k_inf)  # the feedback collapses
    assert stabilising.max() < 1e-2  # no end arcs: the stationary law throughout


def test_tiny_initial_state_cost_is_the_finite_horizon_lqr_cost(problem, cfg, nominal):
    x0 = 1e-4 * np.array([1.0, -1.0, 2.0, 1.0, 50.0, -50.0])
    # The cost is ~1e-4 here: scale the objective up so tol acts on it as on the thesis's.
    res = _gauss_newton(problem, cfg.ocp, tol=1e-10, obj_scale=1e3, fallback="none").solve(x0, nominal)
    assert res.success
    assert np.abs(res.u).max() < 0.5 * problem.u_max  # bounds inactive: a linear problem
    lqr = _finite_horizon_lqr_value(problem, nominal, x0)
    assert res.cost == pytest.approx(lqr, rel=1e-5)


def test_zero_initial_state_gives_zero_current(solver, nominal):
    res = solver.solve(np.zeros(6), nominal)
    assert res.success
    assert np.abs(res.u).max() < 1e-8 and np.abs(res.x).max() < 1e-8 and res.cost < 1e-10


def test_bounds_hold_and_the_wheel_limit_is_active(solver, problem, nominal):
    for x0 in X0S:
        res = solver.solve(x0, nominal)
        assert res.success
        assert np.abs(res.u).max() <= problem.u_max + 1e-7
        assert np.abs(res.x[1:, 4:6]).max() <= problem.phidot_max + 1e-6
        assert res.constraint_violation < 1e-5  # the projection onto the bounds leaves gaps ~1e-8·300
    # From -280 rad/s the optimum runs a wheel on its limit: the bound is binding.
    assert np.abs(res.x[1:, 4:6]).max() > problem.phidot_max - 1e-3


@pytest.mark.parametrize("perturbed", [False, True])
def test_trajectory_is_the_plants_rk4_rollout_of_its_currents(solver, problem, nominal, perturbed):
    params = nominal.perturbed(0.3, 0.8, 1.2, holder_height=0.31) if perturbed else nominal
    x0 = X0S[0]
    res = solver.solve(x0, params)
    assert res.success
    plant = Plant(params)
    x = x0.copy()
    sim = [x]
    for k in range(problem.n_steps):
        x = plant.step(x, res.u[k], problem.dt)
        sim.append(x)
    sim = np.array(sim)
    scale = np.maximum(np.abs(res.x).max(axis=0), 1.0)
    assert np.max(np.abs(sim - res.x) / scale) < 1e-6
    assert res.x.shape == (problem.n_steps + 1, 6) and res.u.shape == (problem.n_steps, 2)
    assert res.cost == trajectory_cost(res.x, res.u, problem.Q, problem.R, problem.dt)


def test_plant_parameters_are_solver_parameters(solver, nominal):
    # One solver: a heavier, softer plant gives a different (here larger) optimum.
    x0 = X0S[1]
    heavy = nominal.perturbed(0.3, 0.8, 1.0, holder_height=0.31)
    a, b = solver.solve(x0, nominal), solver.solve(x0, heavy)
    assert a.success and b.success and b.cost > a.cost * 1.01


def test_failed_solve_is_returned_not_raised(problem, cfg, nominal):
    res = build_solver(problem, cfg.ocp, max_iter=2, fallback="none").solve(X0S[0], nominal)
    assert not res.success and res.status == "Maximum_Iterations_Exceeded" and res.iterations == 2
    assert res.x.shape == (problem.n_steps + 1, 6) and np.isfinite(res.cost) and not res.fallback


def test_exact_hessian_fallback_finishes_an_unconverged_gauss_newton_solve(solver, problem, cfg, nominal):
    # Stop Gauss-Newton after 3 iterations: the structured exact Hessian must take over
    # from that iterate and reach the same optimum.
    cut = _gauss_newton(problem, cfg.ocp, fallback="exact", gn_max_iter=3)
    ref = solver.solve(X0S[1], nominal)
    res = cut.solve(X0S[1], nominal)
    assert res.fallback and res.success and res.iterations > 3
    assert res.cost == pytest.approx(ref.cost, rel=1e-6)
    exact = build_solver(problem, cfg.ocp, solver="ipopt_exact").solve(X0S[1], nominal)
    assert exact.success and exact.cost == pytest.approx(ref.cost, rel=1e-6)


def test_explicit_guess_is_accepted_and_checked(solver, problem, nominal):
    # (Warm starts from an optimum without its multipliers save no IPOPT iterations:
    # the barrier pushes the point off its active bounds; see docs/ocp.md.)
    cold = solver.solve(X0S[0], nominal)
    warm = solver.solve(X0S[0], nominal, guess=(cold.x, cold.u))
    assert warm.success and warm.cost == pytest.approx(cold.cost, rel=1e-6)
    with pytest.raises(ValueError, match="guess"):
        solver.solve(X0S[0], nominal, guess=(cold.x[:-1], cold.u))


@pytest.mark.parametrize(
    "overrides, key",
    [
        (["ocp.horizon=1.005"], "ocp.horizon"),
        (["ocp.solver=snopt"], "ocp.solver"),
        (["ocp.u_max=-1"], "ocp.u_max"),
        (["sampling.perturbation.mass_frac=[0.3,0.1]"], "sampling.perturbation.mass_frac"),
        (["sampling.perturbation.spring_scale=[1.0,0.8]"], "sampling.perturbation.spring_scale"),
        (["filter.test_size=0"], "filter.test_size"),
        (["parallel.n_workers=0"], "parallel.n_workers"),
    ],
)
def test_bad_configuration_names_the_key(overrides, key):
    with pytest.raises(ConfigError) as err:
        compose(overrides)
    msg = str(err.value)
    assert "\n" not in msg and key in msg


def test_problem_and_builder_errors_name_the_key(cfg):
    with pytest.raises(ConfigError, match="ocp.horizon"):
        OcpProblem.from_config(cfg.ocp, horizon=1.005)
    short = OcpProblem.from_config(cfg.ocp, horizon=0.1)
    with pytest.raises(ConfigError, match="ocp.solver"):
        build_solver(short, cfg.ocp, solver="fatropp")
    with pytest.raises(ConfigError, match="ocp.guess"):
        build_solver(short, cfg.ocp, guess="random")
    # Without the ocp section every setting must be given: the library has no defaults.
    with pytest.raises(TypeError, match="fallback"):
        build_solver(short, None, **{k: getattr(cfg.ocp, k) for k in ("solver", "tol", "max_iter", "max_cpu_time",
                                                                      "compile", "guess")})


def test_no_code_default_shadows_the_ocp_configuration():
    """conf/ocp is the only place an OCP setting's default lives: a keyword of the
    problem, the window box, a solver or the builder that is an ``ocp`` key has no
    default, or exactly the composed default configuration's value."""
    from rwip.ocp.base import OcpSolver
    from rwip.ocp.naive import OptiNaiveSolver
    from rwip.ocp.solver import SqpHpipmSolver

    ocp = compose([]).ocp
    keys = set(type(ocp).model_fields)
    alias = {"substeps": "rk4_substeps", "tighten": "window_tighten"}
    checked = []
    for f in (OcpProblem, WindowBox, OcpSolver, IpoptSolver, SqpHpipmSolver, OptiNaiveSolver, build_solver):
        for name, par in inspect.signature(f).parameters.items():
            key = alias.get(name, name)
            if key in keys:
                checked.append((f.__name__, name))
                assert par.default is par.empty or par.default == getattr(ocp, key), (f.__name__, name, par.default)
    assert len(checked) >= 25, checked
    assert inspect.signature(build_solver).parameters["ocp"].default is inspect.Parameter.empty


def test_the_selectable_solvers_are_the_configurations():
    from rwip.config.schema import OcpSection

    assert set(SOLVERS) == set(typing.get_args(OcpSection.model_fields["solver"].annotation))


def test_the_compiled_librarys_recipe_covers_the_code_that_writes_it(problem, monkeypatch):
    """Every function that goes into a compiled library is defined in a module whose
    source is part of the library's recipe, so that an edit to it gives fresh C."""
    from rwip.ocp import compiled, transcription
    from rwip.ocp.solver import SqpHpipmSolver
    from rwip.plant import model

    for f in (transcription.stage_functions, transcription.build_nlp, transcription.structured_jacobian,
              transcription.structured_exact_hessian, transcription.gn_hessian, compiled.nlpsol, IpoptSolver,
              SqpHpipmSolver, model.rk4_function):  # Plant.casadi_rk4 is model.rk4_function
        assert f.__module__ in compiled.RECIPE_MODULES, f
    key = compiled._recipe_key(problem, "gn", ("-O3",))
    assert key is not None and compiled._recipe_key(problem, "gn", ("-O3",)) == key
    source = inspect.getsource
    monkeypatch.setattr(inspect, "getsource", lambda m: source(m) + ("\n# edit" if m is transcription else ""))
    assert compiled._recipe_key(problem, "gn", ("-O3",)) != key


# ------------------------------------------------------- ocp.terminal = lqr
def test_terminal_weight_is_the_discrete_riccati_cost_to_go(problem, cfg, nominal):
    from scipy.signal import cont2discrete

    solver = build_solver(OcpProblem.from_config(cfg.ocp, terminal="lqr"), cfg.ocp)
    pvec = nominal.perturbed(0.2, 0.85, 1.1, 0.31).to_vector()
    p = solver.terminal_weight(pvec)
    a, b = Plant().linearize(params=pvec)
    ad, bd, *_ = cont2discrete((a, b, np.eye(6), np.zeros((6, 2))), problem.dt, method="zoh")
    q, r = problem.dt * np.diag(problem.Q), problem.dt * np.diag(problem.R)
    # P = Q + A'PA - A'PB (R + B'PB)^-1 B'PA, symmetric positive definite.
    rhs = q + ad.T @ p @ ad - ad.T @ p @ bd @ np.linalg.solve(r + bd.T @ p @ bd, bd.T @ p @ ad)
    np.testing.assert_allclose(p, rhs, rtol=1e-8, atol=1e-8 * np.abs(p).max())
    assert np.linalg.eigvalsh(p).min() > 0


def test_terminal_lqr_optimum_agrees_across_solvers_and_keeps_the_thesis_key(cfg, nominal):
    pr = OcpProblem.from_config(cfg.ocp, terminal="lqr")
    thesis = OcpProblem.from_config(cfg.ocp)
    assert thesis.key() == (1.0, 0.01, pr.Q, pr.R, 3.0, 300.0, 1)  # thesis shards stay valid
    assert pr.key() != thesis.key()
    plant = nominal.perturbed(0.2, 0.85, 1.0, 0.31)
    solvers = [build_solver(pr, cfg.ocp), build_solver(pr, cfg.ocp, solver="ipopt_exact"),
               build_solver(pr, cfg.ocp, solver="opti_naive", guess="lqr")]
    pt = solvers[0].terminal_weight(plant.to_vector())
    q = np.asarray(pr.Q)
    for x0 in X0S * 0.5:
        res = [s.solve(x0, plant) for s in solvers]
        assert all(r.success for r in res), [r.status for r in res]
        # The objective minimised: the thesis cost with x_N's dt·Q term replaced by x_N'P x_N.
        obj = [r.cost - pr.dt * r.x[-1] ** 2 @ q + r.x[-1] @ pt @ r.x[-1] for r in res]
        np.testing.assert_allclose(obj[1:], obj[0], rtol=1e-6)
        for r in res:
            assert r.constraint_violation <= 1e-6
            assert np.abs(r.u).max() <= 3.0 + 1e-9 and np.abs(r.x[1:, 4:]).max() <= 300.0 + 1e-9


def test_terminal_lqr_expert_settles_where_the_thesis_ocp_drifts_off(nominal):
    from types import SimpleNamespace

    from rwip.criteria import is_success

    # An open-loop-stable, soft plant (springs -20 %) and 12 states of the sampling box:
    # without a terminal weight the 4 s optimum lets the state drift in its last second.
    crit = SimpleNamespace(window=0.5, theta_max=0.035, thetadot_max=0.1, blowup=100.0)
    plant = nominal.perturbed(0.0, 0.8, 1.0, 0.31)
    hi = np.array([np.pi / 4] * 2 + [5.0] * 2 + [300.0] * 2)
    x0s = np.random.default_rng(2026).uniform(-hi, hi, (12, 6))
    settled = {}
    thesis = compose(["ocp=thesis_4s"]).ocp  # the 4 s problem
    for terminal in ("none", "lqr"):
        s = build_solver(OcpProblem.from_config(thesis, terminal=terminal), thesis)
        settled[terminal] = np.array([bool(is_success(s.solve(x, plant).x, 0.01, crit)) for x in x0s])
    # Measured when written: 6 of 12 without, 11 of 12 with the Riccati terminal weight.
    assert settled["none"].sum() <= 8
    assert settled["lqr"].sum() >= 11
    assert not (settled["none"] & ~settled["lqr"]).any()


@pytest.mark.parametrize("name", [s for s in SOLVERS if s != "ipopt_gn"])
@pytest.mark.parametrize("terminal", ["none", "lqr"])
def test_every_selectable_solver_reaches_the_default_solvers_optimum_within_the_bounds(name, terminal, cfg, nominal):
    pr = OcpProblem.from_config(cfg.ocp, terminal=terminal)
    ref = build_solver(pr, cfg.ocp, tol=1e-8)
    other = build_solver(pr, cfg.ocp, solver=name, tol=1e-8, **({"guess": "lqr"} if name == "opti_naive" else {}))
    for plant in (nominal, nominal.perturbed(0.3, 0.8, 1.2, 0.31)):
        for x0 in X0S:
            a, b = ref.solve(x0, plant), other.solve(x0, plant)
            assert a.success and b.success, (a.status, b.status)
            assert abs(b.cost - a.cost) <= 1e-6 * a.cost
            assert b.constraint_violation <= 1e-6  # shooting gaps and bounds
            assert np.abs(b.u).max() <= 3.0 + 1e-9 and np.abs(b.x[1:, 4:]).max() <= 300.0 + 1e-9


def test_the_sqp_solver_honours_the_window_box(cfg, nominal):
    from rwip.ocp.generate import BOX_GAP_TOL, expert_box

    c = compose(["ocp.window_box=true", "plant.source=config"])
    box = expert_box(c)
    pr = OcpProblem.from_config(c.ocp)
    plant = nominal.perturbed(0.3, 0.8, 1.0, holder_height=c.plant.mass_holder_height)
    ref, sqp = build_solver(pr, c.ocp), build_solver(pr, c.ocp, solver="sqp_hpipm")
    for x0 in (X0S[0] * 0.5, X0S[1] * 0.5):
        a, b = ref.solve(x0, plant, box=box), sqp.solve(x0, plant, box=box)
        assert a.success and b.success, (a.status, b.status)
        assert b.constraint_violation <= BOX_GAP_TOL  # the window's bounds included
        assert abs(b.cost - a.cost) <= 1e-6 * a.cost


def test_the_expert_weights_change_the_optimum_but_never_the_reported_cost(problem, cfg, nominal):
    """``ocp.expert_Q``: each optimum is the better one for its own objective (so the
    optimisation used the expert's weights), the reported cost is the thesis's for both,
    a second method (Opti) reaches the expert's optimum, the terminal weight is designed
    with the expert's weights, and the thesis problem keeps its key (existing shards stay
    valid)."""
    from rwip.evaluation.ceiling import ceiling_spec
    from rwip.policies.base import lqr_gain

    thesis = problem  # no terminal weight: the objective is the reported cost
    q_expert = tuple(q * 20 for q in thesis.Q[:4]) + thesis.Q[4:]
    expert = dataclasses.replace(thesis, expert_Q=q_expert)
    assert expert.key() != thesis.key() and thesis.key() == (1.0, 0.01, thesis.Q, thesis.R, 3.0, 300.0, 1)
    assert dataclasses.replace(thesis, expert_Q=thesis.Q).key() == thesis.key()
    plant = nominal.perturbed(0.3, 0.8, 1.0, 0.31)
    a_s, b_s = build_solver(thesis, cfg.ocp, tol=1e-8), build_solver(expert, cfg.ocp, tol=1e-8)
    naive = build_solver(expert, cfg.ocp, solver="opti_naive", guess="lqr", tol=1e-8)
    # Small states: the currents stay inside their bounds, where each optimum is unique.
    for x0 in X0S * 0.05:
        a, b, c = a_s.solve(x0, plant), b_s.solve(x0, plant), naive.solve(x0, plant)
        assert a.success and b.success and c.success, (a.status, b.status, c.status)
        for r in (a, b, c):
            assert r.cost == pytest.approx(trajectory_cost(r.x, r.u, thesis.Q, thesis.R, thesis.dt), rel=1e-12)
        assert a.cost < b.cost * (1 - 1e-3)  # the thesis's optimum is cheaper in the thesis's cost ...
        j_expert = [trajectory_cost(r.x, r.u, q_expert, thesis.R, thesis.dt) for r in (a, b, c)]
        assert j_expert[1] < j_expert[0] * (1 - 1e-3)  # ... and the expert's in its own
        assert abs(j_expert[2] - j_expert[1]) <= 1e-6 * j_expert[1]
        assert np.abs(b.u).max() <= 3.0 + 1e-9 and np.abs(b.x[1:, 4:]).max() <= 300.0 + 1e-9
    lqr = build_solver(dataclasses.replace(expert, terminal="lqr"), cfg.ocp)
    a_mat, b_mat = Plant().linearize(params=plant.to_vector())
    _, p_ref = lqr_gain(a_mat, b_mat, thesis.dt * np.diag(q_expert), thesis.dt * np.diag(thesis.R), thesis.dt)
    np.testing.assert_allclose(lqr.terminal_weight(plant.to_vector()), 0.5 * (p_ref + p_ref.T), rtol=1e-9)
    with pytest.raises(ConfigError, match="ocp.expert_Q"):
        dataclasses.replace(thesis, expert_Q=(1.0, -1.0, 1.0, 1.0, 1.0, 1.0))
    # The ceiling asks what is achievable at the thesis's cost, whatever the expert optimises.
    c = compose(["plant.source=config", "ocp.expert_Q=[1e6,1e6,1e4,2e3,0.01,0.01]"])
    assert OcpProblem.from_config(c.ocp).expert_Q == (1e6, 1e6, 1e4, 2e3, 0.01, 0.01)
    assert ceiling_spec(c, []).problem.expert_Q is None


def test_faster_expert_weights_settle_without_the_window_box_where_the_thesis_weights_do_not(nominal):
    """Mass 0.3, springs 0.8 (the training box's corner), 10 states of the sampling box, the
    4 s problem with the terminal weight and no window bound (the stationary feedback a
    network can imitate): with the angles' and rates' weights x 20 the optimum settles
    where the thesis's weights leave it still converging at 3.5 s, for about the same
    thesis cost. Measured when written: 5 of 10 against 9 of 10, cost ratio <= 1.003."""
    from rwip.criteria import is_success

    c = compose(["plant.source=config"])
    plant = nominal.perturbed(0.3, 0.8, 1.0, holder_height=c.plant.mass_holder_height).to_vector()
    hi = np.array([c.sampling.theta_max] * 2 + [c.sampling.thetadot_max] * 2 + [c.sampling.phidot_max] * 2)
    x0s = np.random.default_rng(3).uniform(-hi, hi, size=(10, 6))
    q = c.ocp.Q
    fast = build_solver(OcpProblem.from_config(c.ocp, expert_Q=tuple([v * 20 for v in q[:4]] + list(q[4:]))), c.ocp)
    thesis = build_solver(OcpProblem.from_config(c.ocp, expert_Q=None), c.ocp)
    settled, ratio = {"thesis": [], "fast": []}, []
    for x0 in x0s:
        a, b = thesis.solve(x0, plant), fast.solve(x0, plant)
        assert a.success and b.success, (a.status, b.status)
        settled["thesis"].append(bool(is_success(a.x, c.ocp.dt, c.evaluate.success)))
        settled["fast"].append(bool(is_success(b.x, c.ocp.dt, c.evaluate.success)))
        ratio.append(b.cost / a.cost)
    s_t, s_f = np.array(settled["thesis"]), np.array(settled["fast"])
    assert s_t.sum() <= 7 and s_f.sum() >= 9
    assert not (s_t & ~s_f).any()
    assert max(ratio) < 1.03  # the reported cost is the thesis's: faster costs ~nothing
