"""One run on a rig — a trial or an identification record — and its log.

:func:`run_episode` is the only control loop in rwip's rig code: every tick it reads
the (safe) rig, estimates the state, asks the policy and writes the current. Whatever
ends the run — its last tick, a safety stop, an exception inside the policy, Ctrl-C —
the current is zeroed within the tick and the log is written, with the reason.

The log's file format (:class:`~rwip.data.episodes.EpisodeLog`, columns, reading and
writing) is :mod:`rwip.data.episodes`, which the data stages read without this layer.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from rwip import interrupts
from rwip.data.episodes import LOG_COLUMNS, EpisodeLog, write_episode
from rwip.policies.base import Policy
from rwip.rig.base import Measurement, StateEstimator
from rwip.rig.safety import SafeRig, SafetyStop

log = logging.getLogger(__name__)

#: Reasons after which a run counts as finished (a resumed stage does not redo it).
FINAL_REASONS = ("completed", "angle_limit", "nan_sensor", "nan_command", "late_ticks", "watchdog", "policy_error")


def _row(k: int, m: Measurement | None, x: np.ndarray, u_out: np.ndarray, u_cmd: np.ndarray, period: float) -> list[float]:
    if m is None:
        raw = [np.nan] * 7
        true = [np.nan] * 6
    else:
        raw = [*m.encoders.tolist(), *m.gyro_v.tolist(), float(m.late)]
        true = m.true_state.tolist() if m.true_state is not None else [np.nan] * 6
    return [k, k * period, *np.asarray(x, float).tolist(), *u_out.tolist(), *u_cmd.tolist(), *raw, *true]


def run_episode(
    rig: SafeRig,
    estimator: StateEstimator,
    policy: Policy,
    n_ticks: int,
    meta: dict[str, Any] | None = None,
    path: Path | None = None,
) -> EpisodeLog:
    """Run ``policy`` on ``rig`` for ``n_ticks`` control periods and log it.

    The rig must already be placed (:meth:`SafeRig.place`). Tick k: read, estimate
    ``x_k``, ``u_k = policy.act(x_k)``, write ``u_k``; after the last write one more read
    gives ``x_N``, so the log has ``N + 1`` states and ``N`` currents, as
    :func:`rwip.criteria.trajectory_cost` wants.

    Parameters
    ----------
    rig : SafeRig
        The protected rig.
    estimator : StateEstimator
        Reset here, then updated every tick.
    policy : Policy
        ``reset(1)`` here, then ``act((1, 6)) -> (1, 2)`` every tick.
    n_ticks : int
        Control periods N.
    meta : dict, optional
        Extra metadata stored with the log.
    path : Path, optional
        Where the log is written (atomically) when the run ends, however it ends.

    Returns
    -------
    EpisodeLog
        ``meta["reason"]``: ``completed``, a :class:`SafetyStop` reason or
        ``policy_error``.

    Raises
    ------
    BaseException
        Ctrl-C, SIGTERM (reason ``interrupted``) or any other ``BaseException`` such as
        a ``SystemExit`` raised inside the policy (reason ``aborted``, the type and
        message in ``detail``): re-raised after zeroing the current and writing the log.
    Exception
        A failure of the rig itself, re-raised after zeroing and writing the log with
        reason ``rig_error``.
    """
    meta = dict(meta or {})
    rows: list[list[float]] = []
    nan2 = np.full(2, np.nan)
    estimator.reset()
    policy.reset(1)
    # None until the loop has run to its end or something stopped it: a log is never
    # marked completed by default.
    reason, stop_tick, detail = None, None, ""
    interrupted: BaseException | None = None  # re-raised once the log is written
    try:
        for k in range(n_ticks + 1):
            m = rig.read()
            x = estimator.update(m)
            if k == n_ticks:
                rows.append(_row(k, m, x, nan2, nan2, rig.period))
                break
            try:
                u_cmd = np.asarray(policy.act(x[None]), float).reshape(-1)
            except Exception as exc:  # a broken policy must not leave current on
                rig.zero()
                rows.append(_row(k, m, x, np.zeros(2), nan2, rig.period))
                reason, stop_tick, detail = "policy_error", k, f"{type(exc).__name__}: {exc}"
                log.warning("policy raised at tick %d: %s", k, detail)
                break
            try:
                u_out = rig.write(u_cmd)
            except SafetyStop:
                rows.append(_row(k, m, x, np.zeros(2), u_cmd if u_cmd.shape == (2,) else nan2, rig.period))
                raise
            rows.append(_row(k, m, x, u_out, u_cmd, rig.period))
        if reason is None:
            reason = "completed"
    except SafetyStop as stop:
        reason, stop_tick, detail = stop.reason, stop.tick, stop.detail
        if not rows or rows[-1][0] != stop.tick:
            m = rig.last_measurement if rig.last_measurement is not None and rig.last_measurement.tick == stop.tick else None
            rows.append(_row(stop.tick, m, np.full(6, np.nan), np.zeros(2), nan2, rig.period))
    except Exception as exc:  # the rig itself failed (driver error, lost device)
        _zero_quietly(rig)
        reason, stop_tick, detail = "rig_error", rig.tick, f"{type(exc).__name__}: {exc}"
        interrupted = exc
    except BaseException as exc:  # Ctrl-C, SIGTERM, SystemExit from a policy or a library
        _zero_quietly(rig)
        signal_like = isinstance(exc, KeyboardInterrupt) or type(exc).__name__ == "Interrupted"
        reason = "interrupted" if signal_like else "aborted"
        stop_tick, detail = rig.tick, f"{type(exc).__name__}: {exc}".rstrip(": ")
        interrupted = exc
    finally:
        if reason is None:  # cannot happen by the handlers above; never call it completed
            reason, stop_tick, detail = "aborted", rig.tick, "unknown"
        meta.update(reason=reason, stop_tick=stop_tick, detail=detail, n_ticks=n_ticks, period=rig.period)
        frame = pd.DataFrame(rows, columns=list(LOG_COLUMNS))
        frame["k"] = frame["k"].astype(np.int64)
        result = EpisodeLog(frame, meta)
        if path is not None:
            with interrupts.deferred():
                write_episode(result, path)
    if interrupted is not None:
        raise interrupted
    return result


def _zero_quietly(rig: SafeRig) -> None:
    try:
        rig.zero()
    except Exception:
        log.exception("zeroing the current after a stop failed")


__all__ = ["run_episode", "FINAL_REASONS"]
