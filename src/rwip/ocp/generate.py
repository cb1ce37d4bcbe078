"""Generate one OCP data set: sample, solve in parallel (Dask), write resumable shards.

The library side of the ``generate@<set>`` stage (:mod:`rwip.stages.generate`); it
knows nothing of DVC. Work is split into the shards of :mod:`rwip.data.shards`; a
Dask task solves one shard with the solver its worker built once
(:func:`rwip.ocp.solver.cached_solver`), returns the tables, and the client writes
them atomically. Results depend only on the configuration and the trajectory ids.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np
import pandas as pd

from rwip.data.shards import ShardStore, shard_ranges
from rwip.data.trajectories import PARAM_COLUMNS, X0_COLUMNS, steps_frame
from rwip.errors import ConfigError
from rwip.ocp.problem import OcpProblem, WindowBox
from rwip.ocp.sampling import Sample, sample_set
from rwip.ocp.solver import cached_solver, solver_settings
from rwip.parallel import map_tasks
from rwip.plant import PlantParams

log = logging.getLogger(__name__)

#: Metadata columns besides ``x0_*`` and ``p_*``.
META_COLUMNS: tuple[str, ...] = (
    "traj_id", "mass_frac", "spring_scale", "friction_scale", "status", "success", "iterations",
    "solve_time", "cost", "constraint_violation", "fallback",
)


#: Largest shooting gap or bound violation of a boxed solution that is used as one.
BOX_GAP_TOL = 1e-5


def expert_box(cfg: Any) -> WindowBox | None:
    """The window the data's optimum must settle in (``ocp.window_box``), or None."""
    if not cfg.ocp.window_box:
        return None
    f = cfg.filter.final
    return WindowBox(f.window, f.theta_max, f.thetadot_max, tighten=cfg.ocp.window_tighten, key="ocp.window_box")


def solve_expert(solver: Any, x0: np.ndarray, params: np.ndarray, box: WindowBox | None = None,
                 guess: Any = None) -> tuple[Any, bool]:
    """The expert's optimum from ``x0`` on ``params``: with ``box``, the window-bounded
    optimum where it converges with its bounds and gaps met, else the unbounded one.

    Returns
    -------
    result : OcpResult
    boxed : bool
        Whether the bounded optimum was used.
    """
    if box is not None:
        res = solver.solve(x0, params, guess=guess, box=box)
        if res.success and res.constraint_violation <= BOX_GAP_TOL:
            return res, True
    return solver.solve(x0, params, guess=guess), False


@dataclass(frozen=True)
class GenerateSpec:
    """Everything one set's data depend on.

    Attributes
    ----------
    set_name : str
        Key of ``sampling.sets``.
    n : int
        Trajectories in the set.
    shard_size : int
        Trajectories per shard (and per Dask task).
    problem : OcpProblem
    solver : dict
        Solver settings passed to :func:`rwip.ocp.solver.build_solver`.
    sampling : Any
        ``cfg.sampling``.
    nominal : PlantParams
        The nominal plant.
    holder_height : float
        ``plant.mass_holder_height``, m.
    """

    set_name: str
    n: int
    shard_size: int
    problem: OcpProblem
    solver: dict
    sampling: Any
    nominal: PlantParams
    holder_height: float
    box: WindowBox | None = None

    @classmethod
    def from_config(cls, cfg: Any, nominal: PlantParams, name: str | None) -> "GenerateSpec":
        """The spec of set ``name`` (the stage key) for a validated configuration.

        Raises
        ------
        ConfigError
            ``name`` is not a set of ``sampling.sets``.
        """
        sets = cfg.sampling.sets
        if name is None or name not in sets:
            raise ConfigError("key", f"must name a set of sampling.sets ({', '.join(sorted(sets))}), got {name!r}")
        return cls(
            set_name=name, n=sets[name].n, shard_size=cfg.sampling.shard_size,
            problem=OcpProblem.from_config(cfg.ocp), solver=solver_settings(cfg.ocp), sampling=cfg.sampling,
            nominal=nominal, holder_height=cfg.plant.mass_holder_height, box=expert_box(cfg),
        )

    def manifest(self) -> dict[str, Any]:
        """What the shards depend on (not the worker count, not the scheduler)."""
        sampling = self.sampling.model_dump() if hasattr(self.sampling, "model_dump") else dict(self.sampling)
        # Only this set's entry: resizing another set must not invalidate these shards.
        sampling["sets"] = {self.set_name: sampling["sets"][self.set_name]}
        out = {
            "set": self.set_name, "n": self.n, "shard_size": self.shard_size,
            "problem": list(self.problem.key()), "solver": self.solver, "sampling": sampling,
            "nominal": self.nominal.to_vector().tolist(), "holder_height": self.holder_height,
        }
        if self.box is not None:  # absent without a box: data made before the option keep their manifest
            out["window_box"] = dataclasses.asdict(self.box)
        return out


def solve_shard(index: int, problem: OcpProblem, solver_settings: dict, samples: Sequence[Sample],
                box: WindowBox | None = None) -> tuple[int, pd.DataFrame, pd.DataFrame]:
    """Solve the trajectories of one shard (runs in a Dask worker or in-process).

    Returns
    -------
    index : int
    steps : DataFrame
        Steps table of the shard's trajectories (failed ones included: the filter
        stage decides).
    meta : DataFrame
        One row per trajectory: :data:`META_COLUMNS`, ``x0_*``, ``p_*`` (and ``boxed``
        with a window box: whether the bounded optimum was kept).
    """
    # The exact-Hessian fallback is built lazily (on a worker's first failed solve,
    # ~1 in 100): the client has compiled its library already, loading costs seconds.
    solver = cached_solver(problem, **solver_settings)
    n = problem.n_steps
    xs = np.empty((len(samples), n + 1, 6))
    us = np.empty((len(samples), n, 2))
    rows = []
    for j, s in enumerate(samples):
        res, boxed = solve_expert(solver, s.x0, s.params, box)
        xs[j], us[j] = res.x, res.u
        row = {
            "traj_id": s.traj_id, "mass_frac": s.mass_frac, "spring_scale": s.spring_scale,
            "friction_scale": s.friction_scale, "status": res.status, "success": res.success,
            "iterations": res.iterations, "solve_time": res.solve_time, "cost": res.cost,
            "constraint_violation": res.constraint_violation, "fallback": res.fallback,
        }
        row.update(zip(X0_COLUMNS, s.x0.tolist()))
        row.update(zip(PARAM_COLUMNS, s.params.tolist()))
        if box is not None:
            row["boxed"] = boxed
        rows.append(row)
    meta = pd.DataFrame(rows)
    meta["traj_id"] = meta["traj_id"].astype("int64")
    meta["iterations"] = meta["iterations"].astype("int64")
    meta["success"] = meta["success"].astype(bool)
    meta["fallback"] = meta["fallback"].astype(bool)
    steps = steps_frame([s.traj_id for s in samples], xs, us, problem.dt)
    return index, steps, meta


@dataclass
class GenerateReport:
    """Outcome of :func:`generate_set`.

    Attributes
    ----------
    meta : DataFrame
        Metadata of the whole set (all shards, resumed ones included).
    shards_total, shards_resumed : int
    solve_wall : float
        Wall time spent solving in this run, s.
    solved_now : int
        Trajectories solved in this run.
    n_workers : int
    """

    meta: pd.DataFrame
    shards_total: int
    shards_resumed: int
    solve_wall: float
    solved_now: int
    n_workers: int
    extra: dict = field(default_factory=dict)

    def metrics(self) -> dict[str, Any]:
        """Success rate, solve-time median/p90, iterations, statuses, throughput."""
        m = self.meta
        t = m["solve_time"].to_numpy()
        it = m["iterations"].to_numpy()
        ok = m["success"].to_numpy(bool)
        out: dict[str, Any] = {
            "n": int(len(m)), "solved": int(ok.sum()), "failed": int((~ok).sum()),
            "success_rate": float(ok.mean()) if len(m) else 0.0,
            "solve_time_median_s": float(np.median(t)), "solve_time_p90_s": float(np.percentile(t, 90)),
            "solve_time_max_s": float(t.max()),
            "iterations_median": float(np.median(it)), "iterations_p90": float(np.percentile(it, 90)),
            "iterations_max": int(it.max()),
            "cost_median": float(np.median(m["cost"])),
            "fallbacks": int(m["fallback"].sum()) if "fallback" in m else 0,
            "constraint_violation_max": float(m["constraint_violation"].max()),
            "shards": self.shards_total, "shards_resumed": self.shards_resumed,
            "solved_this_run": self.solved_now, "n_workers": self.n_workers,
            "solve_wall_s": round(self.solve_wall, 3),
            "status_counts": {str(k): int(v) for k, v in m["status"].value_counts().items()},
        }
        if self.solved_now:
            out["wall_per_traj_s"] = self.solve_wall / self.solved_now
        out.update(self.extra)
        return out


def generate_set(
    spec: GenerateSpec,
    store: ShardStore,
    client: Any | None = None,
    progress: bool = True,
    on_shard: Callable[[int, pd.DataFrame], None] | None = None,
    max_shards: int | None = None,
    overwrite: bool = False,
) -> GenerateReport:
    """Solve every unfinished shard of ``spec`` and write it to ``store``.

    Parameters
    ----------
    spec : GenerateSpec
    store : ShardStore
    client : distributed.Client, optional
        Dask client; ``None`` solves in this process (tests, debugging).
    progress : bool
        Show a tqdm bar (solved / failed / ETA).
    on_shard : callable, optional
        Called as ``on_shard(index, meta)`` after each shard is written.
    max_shards : int, optional
        Stop after writing this many shards (simulates an interrupted run in tests).
    overwrite : bool
        ``shards.overwrite``: discard finished shards of another configuration.

    Returns
    -------
    GenerateReport

    Raises
    ------
    DataError
        Another process is writing the same set folder (:meth:`ShardStore.writer`), or
        it holds finished shards of another configuration and ``overwrite`` is false.
    """
    with store.writer(spec.manifest()):
        return _generate_locked(spec, store, client, progress, on_shard, max_shards, overwrite)


def _generate_locked(spec: GenerateSpec, store: ShardStore, client: Any | None, progress: bool,
                     on_shard: Callable[[int, pd.DataFrame], None] | None, max_shards: int | None,
                     overwrite: bool) -> GenerateReport:
    from tqdm.auto import tqdm

    ranges = shard_ranges(spec.n, spec.shard_size)
    store.prepare(spec.manifest(), overwrite)
    store.repair(ranges)
    done = store.finished()
    todo = [i for i in range(len(ranges)) if i not in done]
    n_done = sum(len(ranges[i]) for i in done)
    log.info("%s: %d trajectories in %d shards, %d already done, %d to solve",
             spec.set_name, spec.n, len(ranges), len(done), spec.n - n_done)
    n_workers = 1 if client is None else max(1, len(client.scheduler_info().get("workers", {})))
    bar = tqdm(total=spec.n, initial=n_done, unit="traj", desc=f"generate@{spec.set_name}",
               disable=not progress, dynamic_ncols=True)
    solved = failed = 0
    t0 = time.perf_counter()

    def tasks():
        for i in todo:
            yield i, sample_set(spec.sampling, spec.set_name, ranges[i], spec.nominal, spec.holder_height)

    def handle(index: int, steps: pd.DataFrame, meta: pd.DataFrame) -> None:
        nonlocal solved, failed
        store.write(index, steps, meta)
        ok = int(meta["success"].sum())
        solved += ok
        failed += len(meta) - ok
        bar.update(len(meta))
        bar.set_postfix(solved=solved, failed=failed, refresh=False)
        if on_shard is not None:
            on_shard(index, meta)

    fingerprint = store.fingerprint(spec.manifest())
    work = ((f"ocp-{spec.set_name}-{i}-{fingerprint}", (i, spec.problem, spec.solver, samples, spec.box))
            for i, samples in tasks())
    try:
        map_tasks(solve_shard, work, lambda out: handle(*out), client, max_results=max_shards)
    finally:
        bar.close()
    wall = time.perf_counter() - t0
    # Validates ids 0..n-1 exactly once when the set is complete (metadata only: the
    # steps of a thesis-scale set are ~0.5 GB).
    complete = len(store.finished()) == len(ranges)
    meta = store.read_meta(expect_n=spec.n if complete else None)
    return GenerateReport(meta=meta, shards_total=len(ranges), shards_resumed=len(done), solve_wall=wall,
                          solved_now=solved + failed, n_workers=n_workers, extra={"complete": complete})
