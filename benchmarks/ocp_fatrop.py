"""FATROP against the chosen solver (``ipopt_gn``) on the same states, in one run.

FATROP (CasADi's ``fatrop`` plugin) is a Riccati-based interior point for multi-stage
OCPs. It is measured here, not offered as ``ocp.solver``, because it is slower on this
problem (the numbers below say why). The problem is the default expert (conf/ocp, on the CAD plant of conf/plant); the
NLP is the project's transcription (:mod:`rwip.ocp.transcription`) with two changes
FATROP's interface requires:

* the shooting gaps written as ``x_{k+1} − F(x_k, u_k)`` (the negated gaps; the
  structured Jacobian negated with them);
* its Hessian callback also returns the Lagrangian's gradient, which needs the
  constraint Jacobian again (``J'λ``).

It uses the same Gauss–Newton Hessian as ``ipopt_gn``, passed as FATROP's "exact" one,
compiled into one shared library with the oracle and the Jacobian, and the same
LQR-rollout guess clipped into the bounds. Stages: ``nx = [0, 6, …, 6]`` and
``nu = [2, …, 2, 0]`` (x_0 is a parameter), as for HPIPM.

Usage: ``OMP_NUM_THREADS=1 python benchmarks/ocp_fatrop.py [--n 10]`` (updates the
``ocp_fatrop`` section of reports/benchmarks.md).
"""

from __future__ import annotations

import argparse
import os

for _k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_k, "1")

import dataclasses  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import casadi as ca  # noqa: E402
import numpy as np  # noqa: E402

from rwip.benchmarking import machine_line, update_section  # noqa: E402
from rwip.config import compose, load_plant_params  # noqa: E402
from rwip.criteria import trajectory_cost  # noqa: E402
from rwip.ocp import OcpProblem, build_solver  # noqa: E402
from rwip.ocp.compiled import _compiled_oracle  # noqa: E402
from rwip.ocp.generate import expert_box  # noqa: E402
from rwip.ocp.sampling import sample_trajectory  # noqa: E402
from rwip.ocp.transcription import (  # noqa: E402
    NU, NX, bounds, build_nlp, gn_hessian, start, structured_jacobian, unpack,
)


def fatrop_solver(problem: OcpProblem, tol: float, max_iter: int) -> tuple[ca.Function, Path]:
    """FATROP on the compiled, negated-gap NLP, and the compiled library."""
    n = problem.n_steps
    nlp = build_nlp(problem)
    g = -nlp.g
    gg, jj = structured_jacobian(problem, nlp)(nlp.w, nlp.p)
    jac = ca.Function("nlp_jac_g", [nlp.w, nlp.p], [-gg, -jj], ["x", "p"], ["g", "jac_g_x"])
    lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", g.shape[0])
    grad_l = lam_f * ca.gradient(nlp.f, nlp.w) + ca.mtimes((-jj).T, lam_g)
    hess = ca.Function("nlp_hess_l", [nlp.w, nlp.p, lam_f, lam_g],
                       [grad_l, gn_hessian(nlp, upper=False)(nlp.w, nlp.p, lam_f, lam_g)],
                       ["x", "p", "lam_f", "lam_g"], ["grad_gamma_x", "hess_gamma_x_x"])
    opts = {"structure_detection": "manual", "N": n, "nx": [0] + [NX] * n, "nu": [NU] * n + [0],
            "ng": [0] * (n + 1), "print_time": False, "error_on_fail": False,
            "fatrop": {"print_level": 0, "tol": tol, "max_iter": max_iter}}
    template = ca.nlpsol("rwip_fatrop", "fatrop", {"x": nlp.w, "p": nlp.p, "f": nlp.f, "g": g}, opts)
    # The project's code generator, on the negated-gap NLP, with these two callbacks.
    lib = _compiled_oracle("bench_ocp_fatrop", template, dataclasses.replace(nlp, g=g), [jac, hess], ("-O3",))
    return ca.nlpsol("rwip_fatrop", "fatrop", str(lib), opts), lib


def cpu_ms(fn: ca.Function, args: list, reps: int = 50) -> float:
    """CPU time of one call of ``fn``, ms (after a first call)."""
    fn(*args)
    c0 = time.process_time()
    for _ in range(reps):
        fn(*args)
    return (time.process_time() - c0) / reps * 1e3


def main(n: int) -> str:
    cfg = compose(["plant.source=config"])
    nominal = load_plant_params(cfg)
    problem = OcpProblem.from_config(cfg.ocp)
    box = expert_box(cfg)
    chosen = build_solver(problem, cfg.ocp)
    t0 = time.perf_counter()
    fatrop, lib = fatrop_solver(problem, cfg.ocp.tol, cfg.ocp.max_iter)
    build_s = time.perf_counter() - t0
    rows = {}
    for set_name in ("nominal", "perturbed"):
        res = []
        for i in range(n):
            s = sample_trajectory(cfg.sampling, set_name, i, nominal, cfg.plant.mass_holder_height)
            c0 = time.process_time()
            ref = chosen.solve(s.x0, s.params, box=box)
            c_ref = time.process_time() - c0
            gx, gu = chosen.initial_guess(s.x0, s.params)
            lbw, ubw, w0 = start(problem, *bounds(problem), gx, gu, box)
            c0 = time.process_time()
            sol = fatrop(x0=w0, p=chosen.parameter(s.x0, s.params), lbx=lbw, ubx=ubw, lbg=0.0, ubg=0.0)
            c_fat = time.process_time() - c0
            st = fatrop.stats()
            x, u = unpack(np.asarray(sol["x"]).ravel(), s.x0, problem.n_steps)
            cost = float(trajectory_cost(x, u, problem.Q, problem.R, problem.dt))
            res.append({"ref_s": c_ref, "ref_it": ref.iterations, "ref_ok": ref.success, "fat_s": c_fat,
                        "fat_it": int(st.get("iter_count", 0)), "fat_ok": bool(st.get("success", False)),
                        "rel": abs(cost - ref.cost) / abs(ref.cost),
                        "gap": float(np.max(np.abs(np.asarray(sol["g"])))), "viol": problem.bound_violation(x, u)})
        rows[set_name] = res
    # FATROP's two compiled derivative callbacks alone: the floor of one of its iterations.
    w = np.zeros(8 * problem.n_steps)
    p = chosen.parameter(np.zeros(6), nominal.to_vector())
    jac_ms = cpu_ms(ca.external("nlp_jac_g", str(lib)), [w, p])
    hess_ms = cpu_ms(ca.external("nlp_hess_l", str(lib)), [w, p, 1.0, np.zeros(6 * problem.n_steps)])

    def med(r, k):
        return float(np.median([v[k] for v in r]))

    lines = []
    for set_name, r in rows.items():
        ok = [v for v in r if v["fat_ok"]]
        rel = max((v["rel"] for v in ok), default=float("nan"))
        lines.append(
            f"| {set_name} | {len(r)} | {med(r, 'ref_s'):.3f} | {med(r, 'ref_it'):.0f} | "
            f"{sum(v['ref_ok'] for v in r)}/{len(r)} | {med(r, 'fat_s'):.3f} | {med(r, 'fat_it'):.0f} | "
            f"{len(ok)}/{len(r)} | {med(r, 'fat_s') / med(r, 'ref_s'):.2f}× | {rel:.1e} | "
            f"{max(v['gap'] for v in r):.0e} |")
    per_it_ref = np.median([v["ref_s"] / max(1, v["ref_it"]) for r in rows.values() for v in r]) * 1e3
    per_it_fat = np.median([v["fat_s"] / max(1, v["fat_it"]) for r in rows.values() for v in r]) * 1e3
    md = f"""## OCP solver: FATROP against the chosen solver (`python benchmarks/ocp_fatrop.py --n {n}`)

{machine_line()}

The default expert (conf/ocp: N = 400, terminal LQR weight, window box), the first {n} states of each set as the
generate stage draws them; CPU time per solve of this process, guess included; both with the Gauss–Newton
Hessian, compiled. FATROP built and compiled in {build_s:.0f} s.

| set | states | `ipopt_gn` CPU median (s) | iterations | converged | FATROP CPU median (s) | iterations | converged | FATROP / `ipopt_gn` | max rel. cost diff (converged) | max shooting gap |
|---|---|---|---|---|---|---|---|---|---|---|
{chr(10).join(lines)}

Per iteration: `ipopt_gn` {per_it_ref:.1f} ms, FATROP {per_it_fat:.1f} ms (medians). FATROP's callbacks alone
(compiled): the constraint Jacobian {jac_ms:.2f} ms, the Hessian callback {hess_ms:.2f} ms (it returns the
Lagrangian's gradient too, `J'λ`, so it evaluates the Jacobian again); the rest of its iteration, its Riccati
recursion and line search, {per_it_fat - jac_ms - hess_ms:.1f} ms. FATROP needs more iterations than IPOPT from the same
guess, each costing about the same, so it is slower. Any interior point on this transcription needs about
25 iterations × at least one Jacobian ({jac_ms:.2f} ms) ≈ {25 * jac_ms:.0f} ms per solve on this core before its own
linear algebra: that bounds issue 14's 0.03 s goal, whatever the linear solver.
"""
    update_section("ocp_fatrop", md)
    return md


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=10, help="states per set")
    print(main(ap.parse_args().n))
