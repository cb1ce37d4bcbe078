"""Closed-loop data aggregation (DAgger) for a training job, over a randomised plant set.

Imitation from optimal trajectories teaches a network the expert's currents on the
expert's own states. In closed loop the network makes small errors, visits states the
expert never did and, on a plant unlike the nominal one, drifts further. Aggregation
asks the expert what it would do *there* (Ross et al., 2011):

round k = 1 … ``train.aggregate.rounds``
    1. **Roll out** the current network (the model of round k − 1) in closed loop, as
       :mod:`rwip.evaluation.rollout` does, from ``rollouts`` random initial states of the
       sampling box, each on a plant drawn from ``train.aggregate.plants`` (mass,
       springs, friction, spring rest offsets; optionally noise on the measured rates and
       a one-period actuation delay, as the twin has them). With ``candidates`` = C it
       rolls out C and keeps the ``rollouts`` least settled (:func:`hardest`): the
       labels go where the network fails, not where it already does what the expert does.
    2. **Label** every ``label_every``-th visited state with the expert: the data's OCP
       (``ocp``: horizon, terminal weight, bounds) solved from that state on that plant,
       warm-started from the same rollout's previous plan, shifted. The label is the
       plan's first current. Labels are solved on Dask like the OCP data, a shard of
       rollouts per task.
    3. **Fine-tune** the network for ``epochs`` epochs on the job's data plus every
       round's rollouts so far, and keep the epoch ``train.select`` prefers (the
       round's starting network competes: a round never makes the model worse on the
       selection's own score).

What a network learns from a rollout: a stateful LSTM runs over the whole visited
sequence (its inputs are what it measured, the currents it applied when
``with_currents``), and the loss is taken at the labelled steps only, each weighted by
``label_every`` · ``weight`` so that (with ``weight`` 1) a rollout counts like an OCP
trajectory of the same length. A window network (FNN) learns the same labelled (state,
current) pairs.

Storage (``data/aggregate/<job>/``): ``round-<k>/`` a :class:`rwip.data.shards.ShardStore`
(``steps/`` one row per visited step, :data:`STEP_COLUMNS`; ``meta/`` one row per
rollout: ``round``, ``traj_id``, the draws, ``x0_*``, ``p_*``, label counts),
``checkpoint-round-<k>.pt`` the round's fine-tuning checkpoint, and ``rounds.json``
the rounds' metrics. Round k's manifest holds the hash of the network that rolled out, so a
resumed run re-uses exactly the shards that network's rollouts produce; the rollouts
and labels depend only on the configuration, the round and the rollout index.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import time
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch

from rwip.data.shards import ShardStore, shard_ranges
from rwip.data.trajectories import PARAM_COLUMNS, X0_COLUMNS, params_from_meta
from rwip.errors import DataError
from rwip.evaluation.rollout import RolloutSettings, rollout
from rwip.ocp.generate import expert_box, solve_expert
from rwip.ocp.solver import cached_solver, solver_settings
from rwip.ocp.problem import OcpProblem, WindowBox
from rwip.parallel import map_tasks
from rwip.plant import PlantParams
from rwip.plant.model import STATE_NAMES
from rwip.policies.base import Policy
from rwip.policies.mpc import shift_plan
from rwip.policies.neural import torch_policy

log = logging.getLogger(__name__)

#: Observed-state columns (what the network measured: the state plus sensor noise).
OBS_COLUMNS: tuple[str, ...] = tuple(f"obs_{n}" for n in STATE_NAMES)
#: Steps table of a rollout shard: the true state, the observation, the current applied
#: on [t_k, t_k+1) (A) and the expert's label (A; NaN where not labelled).
STEP_COLUMNS: tuple[str, ...] = ("traj_id", "k", "t", *STATE_NAMES, *OBS_COLUMNS, "a1", "a2", "u1", "u2")
#: Draw columns of a rollout's metadata row.
DRAW_COLUMNS: tuple[str, ...] = ("mass_frac", "spring_scale", "friction_scale", "theta1_0", "theta2_0")
SUMMARY = "rounds.json"


# ------------------------------------------------------------------ plants and states
def _rng(seed: int, job: str, round_k: int, i: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed), zlib.crc32(f"aggregate/{job}".encode()),
                                                         int(round_k), int(i)]))


def draw_rollouts(agg: Any, sampling: Any, nominal: PlantParams, holder_height: float, job: str, round_k: int,
                  ids: range | np.ndarray) -> tuple[np.ndarray, np.ndarray, pd.DataFrame]:
    """Initial states and plants of rollouts ``ids`` of round ``round_k`` (domain randomisation).

    Each rollout draws from its own generator, seeded by
    ``(train.aggregate.seed, job, round, id)``: the same whatever the shard size or order.

    Parameters
    ----------
    agg : AggregateSection
        ``train.aggregate`` (``seed``, ``plants``).
    sampling : SamplingSection
        The box of initial states (``theta_max``, ``thetadot_max``, ``phidot_max``).
    nominal : PlantParams
    holder_height : float
        ``plant.mass_holder_height``, m.

    Returns
    -------
    x0 : ndarray, (R, 6)
        rad and rad/s, uniform in the sampling box.
    params : ndarray, (R, N_PARAMS)
    draws : DataFrame, R rows
        :data:`DRAW_COLUMNS`; each uniform in its ``plants`` range, edges included.
    """
    pl = agg.plants
    hi = np.array([sampling.theta_max] * 2 + [sampling.thetadot_max] * 2 + [sampling.phidot_max] * 2)
    lo_p = np.array([pl.mass_frac[0], pl.spring_scale[0], pl.friction_scale[0], pl.rest_offset[0], pl.rest_offset[0]])
    hi_p = np.array([pl.mass_frac[1], pl.spring_scale[1], pl.friction_scale[1], pl.rest_offset[1], pl.rest_offset[1]])
    x0, params, draws = [], [], []
    for i in ids:
        rng = _rng(agg.seed, job, round_k, i)
        x0.append(rng.uniform(-hi, hi))
        d = rng.uniform(lo_p, hi_p)
        plant = nominal.perturbed(d[0], d[1], d[2], holder_height=holder_height)
        plant = dataclasses.replace(plant, theta1_0=float(d[3]), theta2_0=float(d[4]))
        params.append(plant.to_vector())
        draws.append(d)
    n = len(x0)
    return (np.array(x0).reshape(n, 6), np.array(params).reshape(n, len(PARAM_COLUMNS)),
            pd.DataFrame(np.array(draws).reshape(n, len(DRAW_COLUMNS)), columns=list(DRAW_COLUMNS)))


class SensedPolicy(Policy):
    """A policy behind the twin's sensing and actuation: rate noise and a one-period delay.

    ``act`` receives the true states; the wrapped policy sees them with Gaussian noise of
    rms ``noise`` (rad/s) on the four rates, and with ``delay = 1`` its request of one
    period is what the plant gets in the next (zero in the first). :attr:`observed`
    keeps every observation, ``(B, N, 6)`` after a rollout.
    """

    def __init__(self, inner: Policy, noise: float, delay: int, rng: np.random.Generator) -> None:
        self.inner, self.noise, self.delay, self.rng = inner, float(noise), int(delay), rng
        self.name = inner.name
        self.observed: list[np.ndarray] = []

    def reset(self, batch: int) -> None:
        super().reset(batch)
        self.inner.reset(batch)
        self.observed = []
        self._pending = np.zeros((batch, 2))

    def act(self, x: np.ndarray) -> np.ndarray:
        obs = np.array(x, dtype=float)
        if self.noise > 0:
            obs[:, 2:] += self.noise * self.rng.standard_normal((obs.shape[0], 4))
        self.observed.append(obs)
        u = np.asarray(self.inner.act(obs), dtype=float)
        if self.delay:
            u, self._pending = self._pending, u
        return u


@dataclass
class Rollouts:
    """Closed-loop rollouts of one round.

    Attributes
    ----------
    x : ndarray, (R, N + 1, 6)
        True states visited, rad and rad/s.
    obs : ndarray, (R, N + 1, 6)
        What the network measured (``x`` plus noise; the final state's observation is the state).
    applied : ndarray, (R, N, 2)
        Currents applied, A (after saturation and the wheel-speed limit).
    params : ndarray, (R, N_PARAMS)
    """

    x: np.ndarray
    obs: np.ndarray
    applied: np.ndarray
    params: np.ndarray


def roll_out(net: torch.nn.Module, x0: np.ndarray, params: np.ndarray, settings: RolloutSettings, noise: float,
             delay: int, rng: np.random.Generator) -> Rollouts:
    """Run ``net`` (a CPU copy, eval mode) in closed loop from ``x0`` on ``params``.

    Parameters
    ----------
    x0 : ndarray, (R, 6)
    params : ndarray, (R, N_PARAMS)
    settings : RolloutSettings
        Integrator, limits and horizon (``ocp.horizon``).
    noise, delay : float, int
        :class:`SensedPolicy`.
    rng : Generator
        The noise's generator.
    """
    import copy

    policy = SensedPolicy(torch_policy(copy.deepcopy(net).cpu().eval(), name="aggregate"), noise, delay, rng)
    res = rollout(policy, x0, params, settings)
    obs = np.concatenate([np.stack(policy.observed, axis=1), res.x[:, -1:]], axis=1)
    return Rollouts(x=res.x, obs=obs, applied=res.u, params=np.asarray(params, dtype=float))


# ------------------------------------------------------------------ expert labels
def label_steps(n_steps: int, every: int) -> np.ndarray:
    """Indices of the labelled steps of an ``n_steps`` rollout: 0, every, 2·every, … < n_steps."""
    return np.arange(0, n_steps, every)


def label_rollouts(problem: OcpProblem, solver_settings: dict, x: np.ndarray, params: np.ndarray, every: int,
                   box: WindowBox | None) -> tuple[np.ndarray, pd.DataFrame]:
    """The expert's current at every ``every``-th visited state of each rollout.

    Parameters
    ----------
    problem : OcpProblem
        The expert (the data's OCP).
    solver_settings : dict
        :func:`rwip.ocp.solver.build_solver` settings.
    x : ndarray, (R, N + 1, 6)
        Visited states.
    params : ndarray, (R, N_PARAMS)
    every : int
    box : WindowBox or None
        ``ocp.window_box``: the expert's window bounds (:func:`rwip.ocp.generate.expert_box`,
        :func:`rwip.ocp.generate.solve_expert`); None: none (``window_box: false``).

    Returns
    -------
    labels : ndarray, (R, N, 2)
        The first current of the plan solved from ``x[r, k]`` on ``params[r]`` at the
        labelled steps (A); NaN elsewhere and where the solve did not converge.
    stats : DataFrame, R rows
        ``n_labels``, ``n_failed``, ``iterations_median``, ``solve_time_total`` (s; a
        measurement, so it is reported, never stored in a shard).
    """
    solver = cached_solver(problem, **solver_settings)
    r, n1, _ = x.shape
    labels = np.full((r, n1 - 1, 2), np.nan)
    rows = []
    for b in range(r):
        plan = None
        times, iters, failed = [], [], 0
        for k in label_steps(n1 - 1, every):
            guess = None if plan is None else shift_plan(plan[0], plan[1], every, x[b, k])
            res, _ = solve_expert(solver, x[b, k], params[b], box, guess=guess)
            times.append(res.solve_time)
            iters.append(res.iterations)
            if res.success and np.isfinite(res.u).all():
                labels[b, k] = res.u[0]
                plan = (np.asarray(res.x), np.asarray(res.u))
            else:
                failed += 1
                plan = None  # a failed plan is no warm start
        rows.append({"n_labels": len(times), "n_failed": failed, "iterations_median": float(np.median(iters)),
                     "solve_time_total": float(np.sum(times))})
    return labels, pd.DataFrame(rows)


def label_shard(index: int, problem: OcpProblem, solver_settings: dict, ids: np.ndarray, rollouts: Rollouts,
                every: int, dt: float, box: WindowBox | None) -> tuple[int, pd.DataFrame, pd.DataFrame]:
    """Label one shard of rollouts (runs in a Dask worker); returns its steps and metadata."""
    labels, stats = label_rollouts(problem, solver_settings, rollouts.x, rollouts.params, every, box)
    r, n1, _ = rollouts.x.shape
    k = np.tile(np.arange(n1, dtype=np.int32), r)
    pad = np.full((r, 1, 2), np.nan)
    frame = {"traj_id": np.repeat(np.asarray(ids, dtype=np.int64), n1), "k": k, "t": k * dt}
    for j, name in enumerate(STATE_NAMES):
        frame[name] = rollouts.x[:, :, j].ravel()
    for j, name in enumerate(OBS_COLUMNS):
        frame[name] = rollouts.obs[:, :, j].ravel()
    applied = np.concatenate([rollouts.applied, pad], axis=1)
    lab = np.concatenate([labels, pad], axis=1)
    frame.update(a1=applied[..., 0].ravel(), a2=applied[..., 1].ravel(), u1=lab[..., 0].ravel(),
                 u2=lab[..., 1].ravel())
    stats.insert(0, "traj_id", np.asarray(ids, dtype=np.int64))
    return index, pd.DataFrame(frame), stats


# ------------------------------------------------------------------ rounds on disk
def net_hash(net: torch.nn.Module) -> str:
    """Hash of a network's weights (the rollouts of a round depend on them)."""
    h = hashlib.sha256()
    for name, t in sorted(net.state_dict().items()):
        h.update(name.encode())
        h.update(t.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()[:16]


@dataclass(frozen=True)
class RoundSpec:
    """What one round's shards depend on."""

    job: str
    round_k: int
    net: str
    agg: dict
    box: tuple[float, float, float]
    problem: OcpProblem
    solver: dict
    rollout: str
    #: :func:`rwip.ocp.generate.expert_box` (``ocp.window_box``); None: no box.
    expert_box: WindowBox | None

    def manifest(self) -> dict[str, Any]:
        out = {"job": self.job, "round": self.round_k, "net": self.net,
               # An unset `candidates` leaves the manifests of the rounds written before it existed.
               "aggregate": {k: v for k, v in self.agg.items()
                             if k not in ("rounds", "epochs", "weight") and not (k == "candidates" and v is None)},
               "box": list(self.box), "problem": list(self.problem.key()), "solver": self.solver,
               "rollout": self.rollout}
        if self.expert_box is not None:
            out["window_box"] = dataclasses.asdict(self.expert_box)
        return out


def round_spec(cfg: Any, job: str, round_k: int, net: torch.nn.Module) -> RoundSpec:
    """The :class:`RoundSpec` of round ``round_k`` of ``job`` rolled out by ``net``."""
    return RoundSpec(job=job, round_k=round_k, net=net_hash(net), agg=cfg.train.aggregate.model_dump(),
                     box=(cfg.sampling.theta_max, cfg.sampling.thetadot_max, cfg.sampling.phidot_max),
                     problem=OcpProblem.from_config(cfg.ocp), solver=solver_settings(cfg.ocp),
                     rollout=repr(RolloutSettings.from_config(cfg)), expert_box=expert_box(cfg))


def round_store(folder: Path, round_k: int) -> ShardStore:
    """The shard store of round ``round_k`` under ``data/aggregate/<job>``."""
    return ShardStore(Path(folder) / f"round-{round_k:02d}")


def hardest(rollouts: Rollouts, dt: float, criterion: Any, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``n`` least settled of a set of rollouts: the ones aggregation should label.

    A rollout's score is its settling margin over the final window
    (:func:`rwip.criteria.settling_margin`: above 1 exactly when it failed to settle;
    inf where it blew up), so the network's failures come first and then its
    nearest misses.

    Parameters
    ----------
    rollouts : Rollouts
        R rollouts (``x``: (R, N + 1, 6)).
    dt : float
        Control period, s.
    criterion : object
        ``evaluate.success``.
    n : int
        How many to keep (at most R).

    Returns
    -------
    kept : ndarray of int, (n,)
        Their indices, ascending; ties in the margin go to the lower index.
    margin : ndarray, (R,)
        Every rollout's margin.
    """
    from rwip.criteria import blown_up, settling_margin

    margin = np.where(blown_up(rollouts.x, getattr(criterion, "blowup", None)), np.inf,
                      settling_margin(rollouts.x, dt, criterion))
    return np.sort(np.argsort(-margin, kind="stable")[:n]), margin


def _noise_rng(agg: Any, round_k: int, chunk: int) -> np.random.Generator:
    # The sensor noise of a chunk of rollouts has its own stream: shards do not depend on
    # which ones were already finished.
    return np.random.default_rng([agg.seed, round_k, chunk, 1])


def run_round(spec: RoundSpec, agg: Any, sampling: Any, nominal: PlantParams, holder_height: float,
              net: torch.nn.Module, settings: RolloutSettings, folder: Path, client: Any | None,
              overwrite: bool, max_shards: int | None = None) -> dict[str, Any]:
    """Roll out, label and store one round (resuming its finished shards).

    With ``train.aggregate.candidates`` = C the round rolls out C candidates (draws
    0 … C − 1, in chunks of ``shard_size`` as the shards would be) and labels the
    ``rollouts`` least settled of them (:func:`hardest`); their draw indices are their
    ``traj_id``. Without it, it labels rollouts 0 … ``rollouts`` − 1. A resumed round
    rolls the candidates out again to find the same ones: the choice depends only on
    the network and the configuration.

    ``overwrite`` (``shards.overwrite``): discard finished shards of another configuration
    instead of stopping. ``max_shards``: stop after that many shards (tests: a killed run).

    Returns
    -------
    dict
        ``round``, ``rollouts``, ``labels``, ``label_failures``, ``label_solve_s`` (solver
        time of the labels solved in this call), ``rollout_s``, ``label_wall_s``,
        ``shards_resumed``, ``settled`` (fraction of the labelled rollouts that met the
        success criterion: the network's own score on them); with candidates also
        ``candidates`` and ``candidates_settled`` (the network's score on all of them,
        i.e. on the round's plant distribution).
    """
    from rwip.criteria import is_success

    store = round_store(folder, spec.round_k)
    ranges = shard_ranges(agg.rollouts, agg.shard_size)
    extra: dict[str, Any] = {}
    with store.writer(spec.manifest()):
        store.prepare(spec.manifest(), overwrite)
        t0 = time.perf_counter()
        n_draw = agg.rollouts if agg.candidates is None else agg.candidates
        x0, params, draws = draw_rollouts(agg, sampling, nominal, holder_height, spec.job, spec.round_k,
                                          range(n_draw))
        noise, delay = agg.plants.sensor_noise, agg.plants.delay_steps
        margin = every = None
        if agg.candidates is None:
            ids = np.arange(agg.rollouts)
        else:
            chunks = [np.asarray(r) for r in shard_ranges(agg.candidates, agg.shard_size)]
            sims = [roll_out(net, x0[rows], params[rows], settings, noise, delay, _noise_rng(agg, spec.round_k, j))
                    for j, rows in enumerate(chunks)]
            every = Rollouts(*(np.concatenate([getattr(r, f.name) for r in sims])
                               for f in dataclasses.fields(Rollouts)))
            ids, margin = hardest(every, settings.dt, settings.criterion, agg.rollouts)
            extra = {"candidates": int(agg.candidates),
                     "candidates_settled": float(np.mean(is_success(every.x, settings.dt, settings.criterion)))}
        # Each shard's draw indices; a finished shard is checked against its own (a mined
        # round's are known only once its candidates are rolled out again).
        expected = [ids[np.asarray(r)] for r in ranges]
        store.repair(expected)
        done = store.finished()
        todo = [i for i in range(len(ranges)) if i not in done]
        parts = []
        for i in todo:
            rows = expected[i]
            if every is None:
                parts.append((i, rows, roll_out(net, x0[rows], params[rows], settings, noise, delay,
                                                _noise_rng(agg, spec.round_k, i))))
            else:
                parts.append((i, rows, Rollouts(every.x[rows], every.obs[rows], every.applied[rows],
                                                every.params[rows])))
        rollout_s = time.perf_counter() - t0
        solve_s = 0.0

        def handle(out: tuple[int, pd.DataFrame, pd.DataFrame]) -> None:
            nonlocal solve_s
            index, steps, stats = out
            rows = expected[index]
            tables = [pd.DataFrame({"round": spec.round_k, "traj_id": rows.astype(np.int64)}),
                      draws.iloc[rows].reset_index(drop=True),
                      pd.DataFrame(x0[rows], columns=list(X0_COLUMNS)),
                      pd.DataFrame(params[rows], columns=list(PARAM_COLUMNS)),
                      stats.drop(columns=["traj_id", "solve_time_total"])]
            if margin is not None:
                tables.append(pd.DataFrame({"margin": margin[rows]}))
            meta = pd.concat(tables, axis=1)
            # Shards hold what the configuration determines, not timings: a resumed
            # round writes the same bytes as an uninterrupted one.
            store.write(index, steps, meta)
            solve_s += float(stats["solve_time_total"].sum())

        fingerprint = store.fingerprint(spec.manifest())
        work = ((f"aggregate-{spec.job}-{spec.round_k}-{i}-{fingerprint}",
                 (i, spec.problem, spec.solver, rows, ro, agg.label_every, settings.dt, spec.expert_box))
                for i, rows, ro in parts)
        t1 = time.perf_counter()
        map_tasks(label_shard, work, handle, client, max_results=max_shards)
        label_wall = time.perf_counter() - t1
        meta = store.read_meta()
    steps, _ = store.read()
    x = steps[list(STATE_NAMES)].to_numpy().reshape(len(meta), -1, 6)
    settled = is_success(x, settings.dt, settings.criterion)
    return {"round": spec.round_k, "rollouts": int(len(meta)), "labels": int(meta["n_labels"].sum()),
            "label_failures": int(meta["n_failed"].sum()), "label_solve_s": round(solve_s, 2),
            "rollout_s": round(rollout_s, 2), "label_wall_s": round(label_wall, 2),
            "shards_resumed": len(done), "settled": float(np.mean(settled)), **extra}


@dataclass
class AggregatedSet:
    """The labelled rollouts of rounds 1 … k as training sequences.

    Attributes
    ----------
    obs : ndarray, (R, N + 1, 6)
        The network's inputs (measured states).
    applied : ndarray, (R, N, 2)
        Currents applied (the inputs of ``with_currents`` networks), A.
    labels : ndarray, (R, N, 2)
        Expert currents, 0 where not labelled, A.
    weights : ndarray, (R, N)
        ``label_every`` at the labelled steps, 0 elsewhere.
    params : ndarray, (R, N_PARAMS)
    """

    obs: np.ndarray
    applied: np.ndarray
    labels: np.ndarray
    weights: np.ndarray
    params: np.ndarray

    def head_steps(self, n_steps: int) -> "AggregatedSet":
        return AggregatedSet(self.obs[:, : n_steps + 1], self.applied[:, :n_steps], self.labels[:, :n_steps],
                             self.weights[:, :n_steps], self.params)

    def fingerprint(self) -> str:
        h = hashlib.sha256()
        for a in (self.obs, self.applied, self.labels, self.weights, self.params):
            h.update(np.ascontiguousarray(a).tobytes())
        return h.hexdigest()[:16]


def read_rounds(folder: Path, rounds: int, every: int, weight: float = 1.0) -> AggregatedSet:
    """Rounds 1 … ``rounds`` of ``data/aggregate/<job>`` as one :class:`AggregatedSet`.

    A labelled step weighs ``every · weight`` (``train.aggregate.label_every``,
    ``train.aggregate.weight``): with ``weight`` 1 a rollout counts like one OCP
    trajectory of the same length.

    Raises
    ------
    DataError
        A round folder is missing or damaged (names it).
    """
    parts = []
    for k in range(1, rounds + 1):
        steps, meta = round_store(folder, k).read()
        r = len(meta)
        n1 = len(steps) // r
        obs = steps[list(OBS_COLUMNS)].to_numpy().reshape(r, n1, 6)
        applied = steps[["a1", "a2"]].to_numpy().reshape(r, n1, 2)[:, :-1]
        lab = steps[["u1", "u2"]].to_numpy().reshape(r, n1, 2)[:, :-1]
        ok = np.isfinite(lab).all(axis=2)
        parts.append(AggregatedSet(obs, applied, np.where(ok[..., None], lab, 0.0), ok * (float(every) * weight),
                                   params_from_meta(meta)))
    if not parts:
        raise DataError(f"{folder}: no aggregation rounds")
    return AggregatedSet(*(np.concatenate([getattr(p, f.name) for p in parts])
                           for f in dataclasses.fields(AggregatedSet)))


def recorded_rounds(folder: Path) -> dict[int, dict[str, Any]]:
    """The rounds ``rounds.json`` in ``folder`` records, by round number (none: empty)."""
    try:
        return {int(r["round"]): r for r in json.loads((folder / SUMMARY).read_text())["rounds"]}
    except (OSError, ValueError, KeyError, TypeError):
        return {}


def keep_recorded_costs(info: dict[str, Any], recorded: dict[str, Any] | None) -> dict[str, Any]:
    """``info`` with the costs of the run that did the work, where this run only resumed it.

    A round resumed in full (every shard finished, the fine-tuning's last epoch in its
    checkpoint) solves and trains nothing, so its own times are zero. A job trained ahead
    of its stage is always resumed that way, so without this the recorded solver time of
    every round in a ``dvc repro`` would be zero. Labels (all shards resumed) and
    fine-tuning (no epoch trained) are judged apart.
    """
    if not recorded or recorded.get("labels") != info.get("labels"):
        return info
    out = dict(info)
    if info.get("label_solve_s", 0) == 0 and info.get("shards_resumed", 0) > 0:
        for key in ("label_solve_s", "rollout_s", "label_wall_s"):
            out[key] = recorded.get(key, info.get(key))
    if info.get("finetune_s", 0) == 0:
        out["finetune_s"] = recorded.get("finetune_s", info.get("finetune_s"))
    return out


def write_summary(folder: Path, rounds: list[dict[str, Any]]) -> None:
    """``data/aggregate/<job>/rounds.json``: one entry per round (empty: no aggregation)."""
    folder.mkdir(parents=True, exist_ok=True)
    tmp = folder / f".{SUMMARY}.tmp"
    tmp.write_text(json.dumps({"rounds": rounds}, indent=2) + "\n")
    tmp.replace(folder / SUMMARY)


# ------------------------------------------------------------------ the rounds of a job
def aggregate_and_finetune(cfg: Any, name: str, net: Any, first: Any, train_w: Any, val_w: Any, settings: Any,
                           check: Any, base_identity: dict, paths: Any, folder: Path, n_keep: int | None,
                           device: torch.device, client: Any | None,
                           on_epoch: Any = None) -> tuple[Any, list[dict[str, Any]]]:
    """Rounds 1 … ``train.aggregate.rounds`` of job ``name`` after its first fit.

    Parameters
    ----------
    cfg : RwipConfig
    name : str
        The job (``train.jobs`` key).
    net : PolicyNet
        Holds the first fit's selected weights; left holding the last round's.
    first : FitResult
        The first fit (its history continues in the returned result).
    train_w, val_w : WindowSet or SequenceSet
        The job's own training and validation samples (drop_final applied).
    settings : FitSettings
        The first fit's settings; each round runs ``train.aggregate.epochs`` of them.
    check : ClosedLoopCheck or None
        The selection's closed-loop check.
    base_identity : dict
        The first fit's resume identity (each round's adds the round and its data).
    paths : Paths
    folder : Path
        Where the rounds' shards, checkpoints and ``rounds.json`` are written (the job's
        work folder; :func:`rwip.training.job.train_job` publishes them).
    n_keep : int or None
        Steps of each rollout that enter the loss (``train.drop_final``); None: all.
    device : torch.device
    client : distributed.Client or None
        Where the labels are solved.

    Returns
    -------
    result : FitResult
        The last round's (``history`` holds every epoch of every fit, numbered on).
    rounds : list of dict
        :func:`run_round`'s metrics per round, plus the round's kept epoch and score.
    """
    from rwip.config import load_plant_params
    from rwip.data.windows import SequenceSet
    from rwip.tracking import params_hash
    from rwip.training.loop import fit

    agg = cfg.train.aggregate
    settings_roll = RolloutSettings.from_config(cfg)
    nominal = load_plant_params(cfg, paths)
    history = list(first.history)
    result = first
    rounds: list[dict[str, Any]] = []
    recorded = recorded_rounds(folder)
    stateful = isinstance(train_w, SequenceSet)
    for k in range(1, agg.rounds + 1):
        spec = round_spec(cfg, name, k, net)
        info = run_round(spec, agg, cfg.sampling, nominal, cfg.plant.mass_holder_height, net, settings_roll, folder,
                         client, overwrite=cfg.shards.overwrite)
        data = read_rounds(folder, k, agg.label_every, agg.weight)
        if n_keep is not None:
            data = data.head_steps(n_keep)
        if stateful:
            extra = SequenceSet.build(data.obs, data.labels, net.with_currents, device, weights=data.weights,
                                      u_inputs=data.applied)
        else:
            from rwip.data.windows import WindowSet

            extra = WindowSet.build(data.obs, data.labels, net.window, net.with_currents, device,
                                    weights=data.weights, u_inputs=data.applied)
        joined = train_w.concat(extra)
        identity = {**base_identity, "round": k, "start": spec.net, "aggregated": data.fingerprint(),
                    "round_epochs": agg.epochs}
        round_settings = dataclasses.replace(settings, epochs=agg.epochs, check_initial=True,
                                             seed=settings.seed + 1000 * k)
        offset = len(history)

        def numbered(entry: dict[str, float], offset: int = offset) -> None:
            if on_epoch is not None:
                on_epoch({**entry, "epoch": entry["epoch"] + offset})

        # Beside the round's shards, in the work folder: a killed round resumes.
        ckpt = folder / f"checkpoint-round-{k:02d}.pt"
        result = fit(net, joined, val_w, round_settings, checkpoint=ckpt, config_hash=params_hash(identity),
                     on_epoch=numbered, check=check)
        net.load_state_dict(result.best_state)
        history.extend({**h, "epoch": h["epoch"] + offset, "round": k} for h in result.history)
        info.update(kept_epoch=result.best_epoch, val_success=result.best_val_success,
                    n_traj_aggregated=int(len(data.params)), finetune_s=round(result.train_time_s, 2))
        rounds.append(keep_recorded_costs(info, recorded.get(k)))
        write_summary(folder, rounds)
        log.info("train@%s: aggregation round %d: %d rollouts (%.0f %% settled), %d labels (%d failed), "
                 "kept epoch %d of %d, val. success %s", name, k, info["rollouts"], 100 * info["settled"],
                 info["labels"], info["label_failures"], result.best_epoch, agg.epochs, result.best_val_success)
    result = dataclasses.replace(result, history=history)
    return result, rounds
