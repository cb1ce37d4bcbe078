"""Typed schema of the whole configuration, validated at the start of every stage.

A wrong key or an impossible value stops with one line naming the key and what is
allowed (:class:`rwip.errors.ConfigError`). Sections mirror the Hydra groups in ``conf/``.
"""

from __future__ import annotations

import math
from typing import Any, Literal, Mapping

from pydantic import Field, ValidationError, field_validator, model_validator

from rwip.config.base import Section, bounded, interval, location, multiple
from rwip.config.rig import RigConfig
from rwip.config.training import ModelSection, TrainSection
from rwip.errors import ConfigError
from rwip.plant.params import PlantParams


# --------------------------------------------------------------------- plant
class PlantParamsSection(Section):
    m_p: float = Field(gt=0, description="kg")
    l_p: float = Field(gt=0, description="m")
    I_p: list[list[float]] | list[float]
    k1: float = Field(ge=0)
    k2: float = Field(ge=0)
    theta1_0: float = Field(ge=-0.5, le=0.5)
    theta2_0: float = Field(ge=-0.5, le=0.5)
    b1: float = Field(ge=0)
    b2: float = Field(ge=0)
    b_w1: float = Field(ge=0)
    b_w2: float = Field(ge=0)
    K: float = Field(gt=0)
    I_w: float = Field(gt=0)
    I_wt: float = Field(gt=0)
    I_rotor: float = Field(ge=0)
    alpha: float = Field(gt=0, lt=math.pi)
    g: float = Field(gt=0)

    @field_validator("I_p")
    @classmethod
    def _inertia(cls, v: Any) -> Any:
        try:
            PlantParams(I_p=v)
        except ValueError as exc:
            raise ValueError(str(exc).replace("I_p ", "")) from None
        return v

    def to_params(self) -> PlantParams:
        return PlantParams.from_mapping(self.model_dump())


class PlantSection(Section):
    source: Literal["identified", "config"]
    params: PlantParamsSection
    mass_holder_height: float = Field(gt=0, description="m")
    i_max: float = Field(gt=0, description="A")
    wheel_speed_max: float = Field(gt=0, description="rad/s")


# ----------------------------------------------------------------------- ocp
class OcpSection(Section):
    horizon: float = Field(gt=0)
    dt: float = Field(gt=0)
    rk4_substeps: int = Field(ge=1, le=10)
    Q: list[float] = Field(min_length=6, max_length=6)
    R: list[float] = Field(min_length=2, max_length=2)
    expert_Q: list[float] | None = Field(min_length=6, max_length=6,
                                         description="state weights the expert optimises instead of Q (every "
                                                     "reported cost stays Q's); null: Q")
    u_max: float = Field(gt=0)
    phidot_max: float = Field(gt=0)
    solver: Literal["ipopt_gn", "ipopt_exact", "sqp_hpipm", "opti_naive"]  # rwip.ocp.solver.SOLVERS
    tol: float = Field(gt=0, lt=1)
    max_iter: int = Field(ge=1)
    max_cpu_time: float = Field(gt=0)
    compile: bool
    guess: Literal["lqr", "zero"]
    fallback: Literal["exact", "none"]  # ipopt_gn: retry failed solves with the exact Hessian
    terminal: Literal["none", "lqr"] = Field(description="none: the thesis's cost; lqr: the final state weighted "
                                                         "by the plant's own Riccati cost-to-go")
    window_box: bool = Field(description="data generation and aggregation labels solve with filter.final's window "
                                         "as state bounds where that is feasible (the unbounded optimum elsewhere)")
    window_tighten: float = Field(gt=0.5, le=1.0, description="factor on filter.final's bounds inside the OCP")

    @model_validator(mode="after")
    def _grid(self) -> "OcpSection":
        if not multiple(self.horizon, self.dt):
            raise ValueError(f"ocp.horizon ({self.horizon}) must be a multiple of ocp.dt ({self.dt})")
        if any(q < 0 for q in self.Q) or any(r <= 0 for r in self.R):
            raise ValueError("ocp.Q must be >= 0 and ocp.R > 0 elementwise")
        if self.expert_Q is not None and any(q < 0 for q in self.expert_Q):
            raise ValueError("ocp.expert_Q must be >= 0 elementwise (or null)")
        return self

    @property
    def n_steps(self) -> int:
        return int(round(self.horizon / self.dt))


# ------------------------------------------------------------------ sampling
class PerturbationSection(Section):
    mass_frac: list[float]
    spring_scale: list[float]
    friction_scale: list[float]

    _check = field_validator("mass_frac", "spring_scale", "friction_scale")(classmethod(lambda cls, v: interval(v)))

    @model_validator(mode="after")
    def _ranges(self) -> "PerturbationSection":
        for key in ("mass_frac", "spring_scale", "friction_scale"):
            bounded("sampling.perturbation", key, getattr(self, key))
        return self


class SampleSet(Section):
    n: int = Field(ge=1)
    perturbed: bool


class SamplingSection(Section):
    seed: int = Field(ge=0)
    theta_max: float = Field(gt=0, le=math.pi / 2)
    thetadot_max: float = Field(ge=0, le=20.0, description="rad/s")
    phidot_max: float = Field(ge=0, le=1000.0, description="rad/s; at most plant.wheel_speed_max")
    perturbation: PerturbationSection
    sets: dict[str, SampleSet]
    shard_size: int = Field(ge=1)


# -------------------------------------------------------------------- filter
class WindowCriterion(Section):
    """Settled in the final window (:mod:`rwip.criteria`)."""

    window: float = Field(gt=0, description="s")
    theta_max: float = Field(gt=0, description="rad")
    thetadot_max: float = Field(gt=0, description="rad/s")


class SuccessCriterion(WindowCriterion):
    """Settled in the final window and never blown up (:mod:`rwip.criteria`)."""

    blowup: float = Field(gt=0, description="rad and rad/s, |theta|, |theta_dot| above which a run blew up")


class FilterSection(Section):
    require_converged: bool
    max_constraint_violation: float = Field(ge=0)
    final: WindowCriterion = Field(description="conf: evaluate.success's window and bounds, so a kept optimum "
                                               "settles as a successful closed loop does")
    cost_outlier_mad: float | None = Field(gt=0)
    test_size: int = Field(ge=1)
    seed: int = Field(ge=0)


# ------------------------------------------------------------------ evaluate
class MpcSection(Section):
    n_traj: int = Field(ge=0, description="trajectories of each set run under MPC (first ones)")
    horizon: float = Field(gt=0, description="s, prediction horizon (multiple of ocp.dt)")
    recompute_every: int = Field(ge=1, description="steps between re-solves (in between: the plan)")
    max_cpu_time: float = Field(gt=0, description="s per MPC solve; then the last iterate is applied")


class EvaluateRoles(Section):
    """Which evaluated policy plays which part in the thesis's tables and figures."""

    nominal_nn: str = Field(min_length=1, description="Table 4.2/4.4, Figs 4-3..4-6, 4-8")
    rnn_nn: str = Field(min_length=1, description="Table 4.3")
    robust_nn: str = Field(min_length=1, description="Table 4.4, Figs 4-5, 4-7, 4-9")

    def by_policy(self, roles: tuple[str, ...] | None = None) -> dict[str, str]:
        """Policy name -> role: the inverse of this section.

        Parameters
        ----------
        roles : tuple of str, optional
            The roles to invert, in order (default: all, ``nominal_nn``, ``rnn_nn``,
            ``robust_nn``). Where two of them name the same policy, the later wins.
        """
        fields = type(self).model_fields
        names = tuple(fields) if roles is None else roles
        unknown = [r for r in names if r not in fields]
        if unknown:
            raise ValueError(f"unknown role(s) {unknown}; evaluate.roles has {', '.join(fields)}")
        return {getattr(self, r): r for r in names}


class EvaluateSection(Section):
    policies: list[str] = Field(min_length=1)
    extra_policies: list[str]
    sets: list[str] = Field(min_length=1)
    n_test: int = Field(ge=1)
    table_n: int = Field(ge=1)
    success: SuccessCriterion
    mpc: MpcSection
    roles: EvaluateRoles
    response_traj: int = Field(ge=0, description="index of the nominal test trajectory of Figs 4-3/4-4")
    backend: Literal["onnx", "torchscript", "torch"] = Field(description="runtime of trained model folders")
    torch_threads: int = Field(ge=0, description="torch intra-op threads while evaluating (0: torch's default)")

    @model_validator(mode="after")
    def _consistent(self) -> "EvaluateSection":
        for key in ("policies", "sets", "extra_policies"):
            values = getattr(self, key)
            dup = sorted({v for v in values if values.count(v) > 1})
            if dup:
                raise ValueError(f"evaluate.{key}: duplicate entries {dup}")
        if self.table_n > self.n_test:
            raise ValueError(f"evaluate.table_n ({self.table_n}) must be <= evaluate.n_test ({self.n_test})")
        if self.response_traj >= self.n_test:
            raise ValueError(f"evaluate.response_traj ({self.response_traj}) must be < evaluate.n_test ({self.n_test})")
        return self


# ---------------------------------------------------------------- robustness
class RandomProtocol(Section):
    n: int = Field(ge=1, description="unfiltered initial states per set")
    sets: list[Literal["nominal", "perturbed"]] = Field(
        min_length=1, description="nominal: the nominal plant; perturbed: a plant per state drawn from "
                                  "perturbation")
    perturbation: PerturbationSection | None = Field(
        description="the changed-parameter ranges of the perturbed set; null: sampling.perturbation (the "
                    "training box). Set it to test outside the box the networks were trained on")


class MapProtocol(Section):
    n: int = Field(ge=1, description="initial states per cell, the same in every cell")
    mass_frac: list[float] = Field(min_length=1, description="added mass, fraction of m_p, at the holder")
    spring_scale: list[float] = Field(min_length=1, description="factor on k1, k2")
    friction_scale: list[float] = Field(min_length=1, description="factor on b1, b2")
    rest_offset: list[float] = Field(min_length=1, description="spring rest angle theta1_0 = theta2_0, rad")

    @model_validator(mode="after")
    def _axes(self) -> "MapProtocol":
        for key in ("mass_frac", "spring_scale", "friction_scale", "rest_offset"):
            values = getattr(self, key)
            bounded("robustness.map", key, values)
            if len(set(values)) != len(values):
                raise ValueError(f"robustness.map.{key}: duplicate values {values}")
        return self


class CeilingSection(Section):
    random_n: int = Field(ge=0, description="first states of each random set whose ceiling is solved")
    map_n: int = Field(ge=0, description="first states of each map cell whose ceiling is solved")
    tighten: float = Field(gt=0.5, le=1.0, description="factor on the criterion's bounds inside the OCP")
    max_cpu_time: float = Field(gt=0, description="s per solve; an undecided solve counts as not achievable")
    shard_size: int = Field(ge=1, description="states per shard and per Dask task")


class RobustnessMpc(Section):
    random_n: int = Field(ge=0, description="first states of each random set run under MPC")


class RobustnessSection(Section):
    seed: int = Field(ge=0)
    random: RandomProtocol
    map: MapProtocol
    ceiling: CeilingSection
    mpc: RobustnessMpc
    compare: list[list[str]] = Field(description="pairs [a, b] of policies or roles for the paired tests")

    @model_validator(mode="after")
    def _pairs(self) -> "RobustnessSection":
        for pair in self.compare:
            if len(pair) != 2 or pair[0] == pair[1]:
                raise ValueError(f"robustness.compare: each entry must be two different names (got {pair})")
        if self.ceiling.random_n > self.random.n:
            raise ValueError(f"robustness.ceiling.random_n ({self.ceiling.random_n}) must be <= "
                             f"robustness.random.n ({self.random.n})")
        if self.ceiling.map_n > self.map.n:
            raise ValueError(f"robustness.ceiling.map_n ({self.ceiling.map_n}) must be <= "
                             f"robustness.map.n ({self.map.n})")
        return self


# ------------------------------------------------------------ tracking, dask
class TrackingSection(Section):
    enabled: bool
    uri: str
    artifact_location: str
    experiment: str = Field(min_length=1)


class ShardsSection(Section):
    overwrite: bool = Field(description="discard finished shards of another configuration instead of stopping")


class ParallelSection(Section):
    scheduler: str | None
    n_workers: int | None = Field(ge=1)
    threads_per_worker: int = Field(ge=1)


class RwipConfig(Section):
    # Sections are validated in this order and the first error is reported: a section
    # comes after those its conf/ values interpolate (ocp.u_max from plant.i_max,
    # filter.final from evaluate.success, rig.period from ocp.dt), so a bad value is
    # named where the user set it.
    plant: PlantSection
    ocp: OcpSection
    sampling: SamplingSection
    evaluate: EvaluateSection
    filter: FilterSection
    model: ModelSection
    train: TrainSection
    robustness: RobustnessSection
    rig: RigConfig
    tracking: TrackingSection
    parallel: ParallelSection
    shards: ShardsSection
    scale_name: Literal["thesis", "quick"]
    key: str | None = Field(description="the stage's item: a sampling set or a train job (DVC foreach)")

    @model_validator(mode="after")
    def _shared_limits(self) -> "RwipConfig":
        # conf/ derives these by interpolation; an override of one side alone is caught here.
        if self.sampling.phidot_max > self.plant.wheel_speed_max:
            raise ValueError(f"sampling.phidot_max ({self.sampling.phidot_max}) must be <= plant.wheel_speed_max "
                             f"({self.plant.wheel_speed_max}): the drive cannot start a wheel beyond its limit")
        if self.ocp.u_max > self.plant.i_max + 1e-12:
            raise ValueError(f"ocp.u_max: {self.ocp.u_max} A exceeds the drives' plant.i_max = {self.plant.i_max} A "
                             "(the expert would plan currents the plant cannot apply)")
        if self.ocp.phidot_max > self.plant.wheel_speed_max + 1e-12:
            raise ValueError(f"ocp.phidot_max: {self.ocp.phidot_max} rad/s exceeds plant.wheel_speed_max = "
                             f"{self.plant.wheel_speed_max} rad/s")
        if abs(self.rig.period - self.ocp.dt) > 1e-12:
            raise ValueError(f"rig.period: {self.rig.period} s must equal ocp.dt = {self.ocp.dt:g} s (policies are "
                             "trained, and costs computed, on the OCP grid)")
        if self.rig.safety.i_max > self.plant.i_max + 1e-12:
            raise ValueError(f"rig.safety.i_max: {self.rig.safety.i_max} A exceeds the drives' plant.i_max = "
                             f"{self.plant.i_max} A")
        return self


def validate(cfg: Mapping[str, Any]) -> RwipConfig:
    """Validate a composed configuration (plain mapping) into :class:`RwipConfig`, rig included.

    Raises
    ------
    ConfigError
        One line naming the first wrong key and what is allowed.
    """
    try:
        return RwipConfig.model_validate(dict(cfg))
    except ValidationError as exc:
        err = exc.errors()[0]
        key = location(err["loc"]) or "config"
        msg = err["msg"].removeprefix("Value error, ")
        if err["type"] == "extra_forbidden":
            group = key.split(".", 1)[0]
            msg = f"unknown key (check the spelling against conf/{group + '/' if '.' in key else ''})"
        elif err["type"] == "missing":
            msg = "missing key"
        given = err.get("input")
        shown = "" if err["type"] == "missing" or isinstance(given, dict) or "got" in msg else f" (got {given!r})"
        first = msg.split(" ", 1)[0].rstrip(":")
        named = "." in first and first.replace(".", "").replace("_", "").isalnum()
        if " " in msg and (msg.startswith(key + ".") or (key == "config" and named)):
            # a cross-field rule already names its keys
            key, msg = first, msg.split(" ", 1)[1]
        raise ConfigError(key, f"{msg}{shown}") from None
