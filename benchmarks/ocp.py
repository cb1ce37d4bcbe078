"""OCP solve speed: the chosen solver configuration against a naive baseline, same states.

The thesis OCP (N = 400, conf/ocp). States are the first ``--n`` trajectories of the
``nominal`` and ``perturbed`` sets exactly as the generate stage draws them
(rwip.ocp.sampling, conf/sampling), on the configured nominal plant (``plant.params``).

* chosen: ``build_solver(problem, cfg.ocp)`` (IPOPT, Gauss–Newton Hessian, compiled
  C, structured Jacobian, probing barrier, LQR-rollout guess), on all 2·n states;
* baseline: CasADi ``Opti``, multiple shooting, IPOPT defaults, exact Hessian, CasADi
  VM, zero initial guess, on the first ``--baseline-n`` nominal states (it takes
  seconds per solve, so fewer states; the ratio uses the chosen solver's times on the
  *same* states);
* candidates (``--candidates``): variants measured on the first ``--cand-n`` nominal
  states, to show why the chosen configuration is the default;
* throughput: ``--workers`` Dask workers (LocalCluster) on ``--tp-n`` nominal and
  ``--tp-n`` perturbed trajectories through the real generation code, extrapolated to
  the thesis's 8000 + 15000.

Times are wall clock per solve (guess included) and CPU time of this process; the
machine is shared with other jobs, so CPU time is the steadier figure.

Usage: ``OMP_NUM_THREADS=1 python benchmarks/ocp.py [--n 30] [--baseline-n 5]``
(updates the ``ocp`` section of reports/benchmarks.md).
"""

from __future__ import annotations

import argparse
import os

# One BLAS thread, as in the generation workers (rwip.parallel); must precede imports.
for _k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_k, "1")

import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from rwip.benchmarking import machine_line, update_section  # noqa: E402
from rwip.config import compose  # noqa: E402
from rwip.data.shards import ShardStore  # noqa: E402
from rwip.ocp import OcpProblem, build_solver  # noqa: E402
from rwip.ocp.generate import GenerateSpec, generate_set  # noqa: E402
from rwip.ocp.sampling import sample_trajectory  # noqa: E402
from rwip.ocp.solver import IpoptSolver, cached_solver  # noqa: E402
from rwip.parallel import dask_client  # noqa: E402
from rwip.ocp.solver import solver_settings  # noqa: E402


def _warm(problem, settings) -> None:
    """Build the worker's cached solver (runs on each Dask worker)."""
    cached_solver(problem, **settings)


def ipopt_candidate(problem, ocp, **change):
    """A Gauss–Newton IPOPT candidate: ``ocp``'s settings but without the exact-Hessian
    fallback (each candidate's own iterations and failures are measured), ``change`` applied."""
    kwargs = dict(hessian="gauss-newton", compile=ocp.compile, tol=ocp.tol, max_iter=ocp.max_iter,
                  max_cpu_time=ocp.max_cpu_time, guess=ocp.guess, fallback="none")
    kwargs.update(change)
    return IpoptSolver(problem, **kwargs)


def run_solver(solver, samples, after=None):
    """Solve each sample; per-solve wall, CPU, iterations, success, cost. ``after(result)``
    is called after each solve (e.g. to read the solver's own statistics)."""
    rows = []
    for s in samples:
        c0 = time.process_time()
        r = solver.solve(s.x0, s.params)
        rows.append((r.solve_time, time.process_time() - c0, r.iterations, r.success, r.cost, r.status))
        if after is not None:
            after(r)
    return rows


def summary(rows):
    wall = np.array([r[0] for r in rows])
    cpu = np.array([r[1] for r in rows])
    it = np.array([r[2] for r in rows])
    ok = np.array([r[3] for r in rows])
    return {"n": len(rows), "wall_med": np.median(wall), "wall_p90": np.percentile(wall, 90),
            "cpu_med": np.median(cpu), "cpu_p90": np.percentile(cpu, 90), "it_med": np.median(it),
            "it_max": it.max(), "ok": ok.mean()}


def fmt_row(name, s, extra=""):
    return (f"| {name} | {s['n']} | {s['wall_med']:.3f} | {s['wall_p90']:.3f} | {s['cpu_med']:.3f} | "
            f"{s['cpu_p90']:.3f} | {s['it_med']:.0f} / {s['it_max']} | {100 * s['ok']:.0f} % | {extra} |")


def sqp_rows(problem, cfg, nom, per, rows_nom, rows_per) -> list[str]:
    """The SQP + HPIPM candidate on nominal and perturbed states, with where its time goes."""
    t0 = time.perf_counter()
    sqp = build_solver(problem, cfg.ocp, solver="sqp_hpipm")
    sqp.warm()
    built = time.perf_counter() - t0
    out = []
    for label, samples, ref_rows in (("nominal", nom, rows_nom), ("perturbed", per, rows_per)):
        qp_share, qp_ms, jac_ms, sqp_it, fallbacks = [], [], [], [], []

        def record(r) -> None:
            fallbacks.append(r.fallback)
            if not r.fallback:  # where the SQP's own time goes
                st = sqp.last_stats()
                qp_share.append(st["t_wall_QP"] / r.solve_time)
                qp_ms.append(1e3 * st["t_wall_QP"] / max(1, st["n_call_QP"]))
                jac_ms.append(1e3 * st["t_wall_nlp_jac_fg"] / max(1, st["n_call_nlp_jac_fg"]))
                sqp_it.append(st["iter_count"])

        rows = run_solver(sqp, samples, after=record)
        n_fallbacks = sum(fallbacks)
        s_sqp, ref = summary(rows), summary(ref_rows[: len(rows)])
        rel = max(abs(a[4] - b[4]) / b[4] for a, b in zip(rows, ref_rows) if a[3] and b[3])
        note = (f"{s_sqp['cpu_med'] / ref['cpu_med']:.2f}× chosen CPU; max rel. cost diff {rel:.1e}; {n_fallbacks} fallback(s) "
                f"to ipopt_gn; without fallback: {np.median(sqp_it):.0f} SQP iterations, QP {np.median(qp_ms):.1f} ms each "
                f"({100 * np.median(qp_share):.0f} % of the solve), Jacobian {np.median(jac_ms):.1f} ms; built in {built:.0f} s")
        print("sqp_hpipm", label, s_sqp, note, flush=True)
        out.append(fmt_row(f"candidate: sqp_hpipm, {label}", s_sqp, note))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=30, help="states per set for the chosen solver")
    ap.add_argument("--baseline-n", type=int, default=5, help="nominal states for the naive baseline")
    ap.add_argument("--candidates", nargs="*", default=["sqp_hpipm", "ipopt_exact", "ipopt_gn_monotone", "ipopt_gn_zero_guess",
                                                        "ipopt_gn_uncompiled"],
                    help="variants: sqp_hpipm ipopt_gn_uncompiled ipopt_gn_monotone ipopt_gn_zero_guess ipopt_exact")
    ap.add_argument("--cand-n", type=int, default=10)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--tp-n", type=int, default=20, help="trajectories per set for the throughput run")
    ap.add_argument("--no-write", action="store_true", help="print only, leave reports/benchmarks.md alone")
    args = ap.parse_args()

    cfg = compose(["plant.source=config"])
    problem = OcpProblem.from_config(cfg.ocp)
    nominal = cfg.plant.params.to_params()
    h = cfg.plant.mass_holder_height
    nom = [sample_trajectory(cfg.sampling, "nominal", i, nominal, h) for i in range(args.n)]
    per = [sample_trajectory(cfg.sampling, "perturbed", i, nominal, h) for i in range(args.n)]

    t0 = time.perf_counter()
    chosen = build_solver(problem, cfg.ocp)
    chosen.warm()  # the exact-Hessian fallback's library, outside the timed solves
    build_s = time.perf_counter() - t0
    print(f"chosen solver built in {build_s:.1f} s (compiled: {getattr(chosen, 'compiled', False)})", flush=True)
    rows_nom = run_solver(chosen, nom)
    rows_per = run_solver(chosen, per)
    s_nom, s_per = summary(rows_nom), summary(rows_per)
    print("chosen nominal", s_nom, "\nchosen perturbed", s_per, flush=True)

    lines = [
        "## OCP solver (`benchmarks/ocp.py`)", "", machine_line(), "",
        f"Thesis OCP, N = {problem.n_steps}; states from `rwip.ocp.sampling` (first ids of each set); "
        f"times per solve including the initial guess. Solver build (cached library): {build_s:.1f} s.", "",
        "| configuration | solves | wall median s | wall p90 s | CPU median s | CPU p90 s | iterations median / max | converged | note |",
        "|---|---|---|---|---|---|---|---|---|",
        fmt_row(f"**chosen** ({cfg.ocp.solver}), nominal", s_nom),
        fmt_row(f"**chosen** ({cfg.ocp.solver}), perturbed", s_per),
    ]

    if args.baseline_n > 0:
        naive = build_solver(problem, cfg.ocp, solver="opti_naive")
        base_rows = run_solver(naive, nom[: args.baseline_n])
        s_base = summary(base_rows)
        same = summary(rows_nom[: args.baseline_n])
        rel = max(abs(a[4] - b[4]) / b[4] for a, b in zip(rows_nom, base_rows))
        ratio_wall = s_base["wall_med"] / same["wall_med"]
        ratio_cpu = s_base["cpu_med"] / same["cpu_med"]
        print("baseline", s_base, "ratio", ratio_wall, ratio_cpu, "max rel cost diff", rel, flush=True)
        lines += [
            fmt_row("chosen, same states as baseline", same),
            fmt_row("naive baseline (Opti, IPOPT defaults, zero guess)", s_base,
                    f"**{ratio_wall:.0f}×** wall, **{ratio_cpu:.0f}×** CPU slower; max relative cost difference {rel:.1e}"),
        ]

    variants = {
        "ipopt_gn_uncompiled": lambda: ipopt_candidate(problem, cfg.ocp, compile=False),
        "ipopt_gn_monotone": lambda: ipopt_candidate(
            problem, cfg.ocp, options={"mu_strategy": "monotone", "mu_init": 1e-3, "mu_oracle": "quality-function"}),
        "ipopt_gn_zero_guess": lambda: ipopt_candidate(problem, cfg.ocp, guess="zero"),
        "ipopt_exact": lambda: build_solver(problem, cfg.ocp, solver="ipopt_exact"),
    }
    if "sqp_hpipm" in args.candidates:
        lines += sqp_rows(problem, cfg, nom[: args.cand_n], per[: args.cand_n], rows_nom, rows_per)
    for name in [c for c in args.candidates if c != "sqp_hpipm"]:
        t0 = time.perf_counter()
        solver = variants[name]()
        b = time.perf_counter() - t0
        s = summary(run_solver(solver, nom[: args.cand_n]))
        ref = summary(rows_nom[: args.cand_n])
        print(name, s, flush=True)
        lines.append(fmt_row(f"candidate: {name}", s, f"{s['cpu_med'] / ref['cpu_med']:.1f}× chosen CPU; built in {b:.0f} s"))

    if args.workers > 0 and args.tp_n > 0:
        par = cfg.parallel.model_copy(update={"n_workers": args.workers, "scheduler": None})
        per_traj = {}
        with tempfile.TemporaryDirectory() as tmp, dask_client(par) as client:
            for set_name in ("nominal", "perturbed"):
                spec = GenerateSpec(set_name=set_name, n=args.tp_n, shard_size=max(1, args.tp_n // (2 * args.workers)),
                                    problem=problem, solver=solver_settings(cfg.ocp), sampling=cfg.sampling,
                                    nominal=nominal, holder_height=h)
                # Warm the workers' solvers (each builds once) outside the timing.
                client.run(_warm, problem, solver_settings(cfg.ocp))
                rep = generate_set(spec, ShardStore(Path(tmp) / set_name), client=client, progress=False)
                per_traj[set_name] = rep.solve_wall / rep.solved_now
                print(set_name, "throughput wall/traj", per_traj[set_name], rep.metrics()["success_rate"], flush=True)
        total_min = (8000 * per_traj["nominal"] + 15000 * per_traj["perturbed"]) / 60
        lines += [
            "",
            f"Throughput through the generation code on a {args.workers}-worker LocalCluster "
            f"({args.tp_n} nominal + {args.tp_n} perturbed trajectories): "
            f"{per_traj['nominal'] * 1000:.0f} ms / {per_traj['perturbed'] * 1000:.0f} ms wall per trajectory; "
            f"extrapolated thesis scale (8000 + 15000): **{total_min:.0f} min**.",
        ]

    lines += ["", "Command: `OMP_NUM_THREADS=1 python benchmarks/ocp.py " + " ".join(
        f"--{k.replace('_', '-')} {v}" for k, v in (("n", args.n), ("baseline_n", args.baseline_n))) + "`"]
    md = "\n".join(lines)
    print(md)
    if not args.no_write:
        print("updated", update_section("ocp", md))


if __name__ == "__main__":
    main()
