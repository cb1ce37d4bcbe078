"""Imitation learning of the OCP: data of a job, the training loop, the job end to end."""

from rwip.training.data import ImitationSet, load_job_data, read_set
from rwip.training.job import build_network, job_of, train_job
from rwip.training.loop import FitResult, FitSettings, evaluate_loss, fit, resolve_device

__all__ = [
    "ImitationSet", "load_job_data", "read_set", "build_network", "job_of", "train_job",
    "FitResult", "FitSettings", "evaluate_loss", "fit", "resolve_device",
]
