"""Schema of the networks (``conf/model/``) and their training (``conf/train/``):
architectures, the imitation fit, the epoch selection and the closed-loop aggregation."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator, model_validator

from rwip.config.base import Section, bounded, interval


# --------------------------------------------------------------------- model
class FnnArch(Section):
    hidden: list[int] = Field(min_length=1)
    activation: Literal["relu", "tanh", "elu"]
    window: int = Field(ge=1, le=100, description="steps per input window, flattened (1: the state alone)")
    with_currents: bool = Field(description="also feed the currents applied before each window step")


class RecurrentArch(Section):
    hidden: int = Field(ge=1)
    layers: int = Field(ge=1)
    head: list[int]
    dropout: float = Field(ge=0, lt=1)
    window: int = Field(ge=1, description="steps per input window (mode=window only)")
    with_currents: bool
    mode: Literal["stateful", "window"] = Field(
        description="stateful: carry (h, c) across control steps; window: re-run W steps each step")
    chunk: int = Field(ge=0, description="mode=stateful training: truncated-BPTT chunk in steps, state "
                       "carried across a trajectory's chunks; 0 = whole trajectories")


class ModelSection(Section):
    fnn: FnnArch
    rnn: RecurrentArch
    lstm: RecurrentArch


# --------------------------------------------------------------------- train
class TrainJob(Section):
    arch: Literal["fnn", "rnn", "lstm"]
    nominal: int = Field(ge=0, description="first n trajectories of data/clean/nominal/train.parquet")
    perturbed: int = Field(ge=0, description="first n trajectories of data/clean/perturbed/train.parquet")
    aggregate: bool = Field(description="closed-loop data aggregation (train.aggregate) after the first fit")
    max_epochs: int | None = Field(ge=1, description="at most this many epochs in this job's first fit "
                                   "(a budget cap below train.epochs); null: train.epochs")

    def epochs_of(self, train_epochs: int) -> int:
        """The job's epoch count: ``train.epochs``, capped at its own ``max_epochs``."""
        return train_epochs if self.max_epochs is None else min(train_epochs, self.max_epochs)

    @model_validator(mode="after")
    def _enough(self) -> "TrainJob":
        if self.nominal + self.perturbed < 2:
            raise ValueError("nominal + perturbed must be >= 2 (train and validation are split by trajectory)")
        return self


class SelectSection(Section):
    """Which epoch's weights become the model (see :mod:`rwip.training.selection`)."""

    by: Literal["val_loss", "closed_loop"] = Field(
        description="val_loss: lowest teacher-forced MSE; closed_loop: highest success rate of the "
                    "network in closed loop from the validation trajectories' initial states")
    every: int = Field(ge=1, description="epochs between closed-loop checks (closed_loop)")
    n_traj: int = Field(ge=0, description="validation trajectories rolled out per check; 0: all")
    patience: int = Field(ge=0, description="stop after this many epochs without a better checkpoint; 0: never")


class AggregatePlants(Section):
    """Domain randomisation: the plants (and sensing) of the aggregation rollouts."""

    mass_frac: list[float]
    spring_scale: list[float]
    friction_scale: list[float]
    rest_offset: list[float] = Field(description="rad, each spring rest angle uniform in it")
    sensor_noise: float = Field(ge=0, le=1.0, description="rms of the noise added to the measured rates, rad/s")
    delay_steps: int = Field(ge=0, le=1, description="0, or 1: the current applied one control period late")

    _check = field_validator("mass_frac", "spring_scale", "friction_scale", "rest_offset")(
        classmethod(lambda cls, v: interval(v)))

    @model_validator(mode="after")
    def _ranges(self) -> "AggregatePlants":
        for key in ("mass_frac", "spring_scale", "friction_scale", "rest_offset"):
            bounded("train.aggregate.plants", key, getattr(self, key))
        return self


class AggregateSection(Section):
    """Closed-loop data aggregation (see :mod:`rwip.training.aggregate`)."""

    rounds: int = Field(ge=0, le=20, description="roll out, label, fine-tune; 0: off")
    rollouts: int = Field(ge=1, description="closed-loop rollouts per round")
    candidates: int | None = Field(ge=1, description="rollouts simulated per round to label the `rollouts` least "
                                                     "settled of; null: label every rollout drawn")
    label_every: int = Field(ge=1, description="control steps between expert labels along a rollout")
    epochs: int = Field(ge=1, description="fine-tuning epochs after each round")
    weight: float = Field(gt=0, le=100.0, description="loss weight of a rollout's labelled steps against the "
                                                       "data's; 1: a rollout counts like an OCP trajectory of its length")
    shard_size: int = Field(ge=1, description="rollouts per Parquet shard (and per Dask task)")
    seed: int = Field(ge=0)
    plants: AggregatePlants

    @model_validator(mode="after")
    def _candidates(self) -> "AggregateSection":
        if self.candidates is not None and self.candidates < self.rollouts:
            raise ValueError(f"train.aggregate.candidates: {self.candidates} candidates cannot supply "
                             f"{self.rollouts} rollouts (train.aggregate.rollouts); use at least as many, or null")
        return self


class TrainSection(Section):
    optimizer: Literal["rmsprop", "adam", "sgd"]
    lr: float = Field(gt=0, lt=1)
    epochs: int = Field(ge=1)
    batch_size: int = Field(ge=1)
    val_fraction: float = Field(gt=0, lt=1)
    seed: int = Field(ge=0)
    device: Literal["auto", "cpu", "cuda"]
    num_threads: int = Field(ge=0, description="torch CPU threads; 0: torch's default")
    drop_final: float = Field(ge=0, description="s at the end of every trajectory left out of the imitation "
                                                "loss (the finite horizon's end arcs); 0: none")
    select: SelectSection
    aggregate: AggregateSection
    parallel_jobs: int = Field(ge=1, description="jobs of train.jobs trained at once by the first train stage "
                                                 "that runs (rwip.training.concurrent); 1: one at a time")
    jobs: dict[str, TrainJob] = Field(min_length=1)
