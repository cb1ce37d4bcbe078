"""The Dask client, in one place (docs/ocp.md, "Scale-out").

Default (``parallel.scheduler: null``): a ``LocalCluster`` of worker *processes*, one
per core (``parallel.n_workers`` to choose), ``threads_per_worker`` threads each
(1: the OCP solver is single-threaded Python/C, and threads would fight over the GIL).

Scale out by pointing ``parallel.scheduler`` at an existing scheduler; the stage sends
the same tasks there, and the results do not depend on how many workers take them:

* by hand, on any machines that share the project folder and its virtual environment::

      dask scheduler --port 8786                      # on the head node
      dask worker tcp://head:8786 --nworkers 16 --nthreads 1   # on each compute node
      python -m rwip.stages.generate key=perturbed parallel.scheduler=tcp://head:8786

* on SLURM with dask-jobqueue (``pip install dask-jobqueue``)::

      from dask_jobqueue import SLURMCluster
      cluster = SLURMCluster(cores=16, processes=16, memory="32GB", walltime="02:00:00")
      cluster.scale(jobs=4)            # 64 workers
      print(cluster.scheduler_address) # -> parallel.scheduler=tcp://...

  (PBSCluster, SGECluster … likewise). Keep that Python process alive while the stage
  runs; the workers need the rwip package importable (same venv on a shared disk).

Worker processes get ``OMP_NUM_THREADS=1`` (and the MKL/OpenBLAS equivalents): IPOPT's
linear solver would otherwise start a thread per core in every worker and
oversubscribe the machine (measured: 2 workers × 2 BLAS threads run slower than 2 × 1).
"""

from __future__ import annotations

import contextlib
import logging
import os
from typing import Any, Callable, Iterable, Iterator

from rwip.errors import ConfigError

log = logging.getLogger(__name__)

#: Environment of worker processes: one BLAS/OpenMP thread each.
SINGLE_THREAD_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def default_workers() -> int:
    """One worker per core available to this process."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - non-Linux
        return max(1, os.cpu_count() or 1)


#: What a local worker logs, with a traceback, when its heartbeat meets the scheduler
#: of this process already closing: the teardown of an interrupted stage, not an error.
TEARDOWN_NOISE = "Failed to communicate with scheduler during heartbeat"


class TeardownNoiseFilter(logging.Filter):
    """Drops :data:`TEARDOWN_NOISE` records (installed on LocalCluster workers only,
    whose scheduler lives in the stage's own process: if it is unreachable, the stage
    is closing it)."""

    def filter(self, record: logging.LogRecord) -> bool:
        return TEARDOWN_NOISE not in record.getMessage()


def quiet_teardown_plugin() -> Any:
    """A ``distributed.WorkerPlugin`` that installs :class:`TeardownNoiseFilter` on each
    worker's ``distributed.worker`` logger (also on a worker its nanny restarts), so that
    an interrupted stage prints its one line and no worker traceback after it."""
    from distributed import WorkerPlugin

    class QuietTeardown(WorkerPlugin):
        name = "rwip-quiet-teardown"

        def setup(self, worker: Any) -> None:
            logger = logging.getLogger("distributed.worker")
            if not any(isinstance(f, TeardownNoiseFilter) for f in logger.filters):
                logger.addFilter(TeardownNoiseFilter())

    return QuietTeardown()


@contextlib.contextmanager
def dask_client(parallel: Any) -> Iterator[Any]:
    """A ``distributed.Client`` for the ``parallel`` section; closed on exit.

    Parameters
    ----------
    parallel : ParallelSection
        ``scheduler`` (address or null), ``n_workers`` (null: one per core),
        ``threads_per_worker``.

    Yields
    ------
    distributed.Client
    """
    from distributed import Client, LocalCluster

    if parallel.scheduler:
        try:
            client = Client(parallel.scheduler, timeout="30s")
        except (OSError, TimeoutError) as exc:
            raise ConfigError(
                "parallel.scheduler", f"cannot reach {parallel.scheduler!r} ({exc})"
            ) from None
        log.info("dask: connected to %s (%d workers)", parallel.scheduler, len(client.scheduler_info()["workers"]))
        try:
            yield client
        finally:
            client.close()
        return
    n = parallel.n_workers or default_workers()
    # Inside a joblib (loky) worker — a Hydra --multirun of a stage — the process's start
    # method is "loky", which the spawned Dask workers cannot recreate ("cannot find
    # context for 'loky'"): every worker failed to start. Spawn them the standard way.
    import multiprocessing

    if multiprocessing.get_start_method(allow_none=True) not in (None, "spawn", "fork", "forkserver"):
        multiprocessing.set_start_method("spawn", force=True)
    # The scheduler runs in this process, where the stage's logging (Hydra) is at INFO:
    # its lines (and the tracebacks it logs at INFO when a client disconnects on an
    # interrupt) are not the stage's business. Warnings and errors still show.
    logging.getLogger("distributed").setLevel(logging.WARNING)
    # Children inherit the environment at spawn: set the thread caps before starting them.
    saved = {k: os.environ.get(k) for k in SINGLE_THREAD_ENV}
    os.environ.update(SINGLE_THREAD_ENV)
    try:
        cluster = LocalCluster(
            n_workers=n, threads_per_worker=parallel.threads_per_worker, processes=True,
            dashboard_address=None, silence_logs=logging.WARNING,
        )
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    client = Client(cluster)
    client.register_plugin(quiet_teardown_plugin())
    log.info("dask: LocalCluster with %d worker(s) x %d thread(s)", n, parallel.threads_per_worker)
    try:
        yield client
    finally:
        client.close()
        cluster.close()


def map_tasks(fn: Callable[..., Any], tasks: Iterable[tuple[str, tuple]], handle: Callable[[Any], None],
              client: Any | None = None, max_results: int | None = None) -> int:
    """Run ``fn(*args)`` for every ``(key, args)`` and hand each result to ``handle``.

    The one loop of every sharded, resumable stage (OCP data, ceiling solves): the
    caller writes each result as it arrives, so a killed run keeps what was handled.

    Parameters
    ----------
    fn : callable
        The task (picklable: it runs in a Dask worker).
    tasks : iterable of (str, tuple)
        A unique Dask key and the arguments of each task.
    handle : callable
        Called in this process with each result, in completion order (in task order
        without a client).
    client : distributed.Client, optional
        ``None`` runs the tasks here, one after another (tests, debugging).
    max_results : int, optional
        Stop after this many results and cancel the rest (an interrupted run, in tests).

    Returns
    -------
    int
        Results handled.
    """
    done = 0
    if client is None:
        for _, args in tasks:
            if max_results is not None and done >= max_results:
                break
            handle(fn(*args))
            done += 1
        return done
    from distributed import as_completed

    futures = [client.submit(fn, *args, pure=False, key=key) for key, args in tasks]
    try:
        for fut in as_completed(futures):
            handle(fut.result())
            done += 1
            if max_results is not None and done >= max_results:
                break
    finally:
        for f in futures:
            f.cancel()
    return done
