"""SIGINT and SIGTERM that no library can swallow.

A stage turns SIGTERM into :class:`Interrupted` and SIGINT into ``KeyboardInterrupt``,
raised in the main thread so that every ``finally`` (shard writers, the Dask cluster,
the MLflow run, the rig's zero current) runs. A signal that lands while IPOPT runs
reaches Python inside a CasADi callback, and CasADi catches the exception and reports
"KeyboardInterruptException" as a solver failure: the stage would go on as if nothing
had happened (measured: a SIGTERM during `evaluate`'s MPC rollouts was ignored). So the
handlers also *record* the signal, and :func:`raise_pending` — called after every
solve — raises it again where CasADi cannot catch it.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from typing import Any, Iterator

_received: list[int] = []


class Interrupted(BaseException):
    """SIGTERM, raised in the main thread so that every ``finally`` runs as it does for
    Ctrl-C."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


def _exception(signum: int) -> BaseException:
    return KeyboardInterrupt() if signum == signal.SIGINT else Interrupted(signum)


def _handler(signum: int, frame: Any) -> None:  # noqa: ARG001 - signal handler signature
    _received.append(signum)
    raise _exception(signum)


def install() -> None:
    """Handle SIGTERM and SIGINT as above (main thread only; a no-op elsewhere)."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _handler)
        signal.signal(signal.SIGINT, _handler)


def mark() -> int:
    """A mark to pass to :func:`raise_since` after a call that may swallow exceptions."""
    return len(_received)


def raise_since(mark_: int) -> None:
    """Raise the exception of a signal received since ``mark_``.

    Call it right after the library call: if the handler's exception had propagated,
    this line would not run, so a signal recorded since the mark was swallowed.
    """
    if len(_received) > mark_:
        raise _exception(_received[-1])


@contextlib.contextmanager
def deferred() -> Iterator[None]:
    """Hold SIGINT and SIGTERM for the block; the first one is raised right after it.

    For writes that must not be cut in half: an episode log, an MLflow call (a
    ``KeyboardInterrupt`` inside SQLite's commit left the store's write lock held, so
    the run could not even be ended, and SQLAlchemy printed a traceback). A second
    signal during the block is raised at once, so a hung call (an MLflow server that
    stopped answering) still yields to a second Ctrl-C.

    The handlers are swapped rather than the signal mask set: the kernel may deliver a
    process signal to any thread (pyarrow's pool among them), and Python runs the
    handler in the main thread whichever thread received it. Outside the main thread
    this is a no-op.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pending: list[int] = []
    held = (signal.SIGINT, signal.SIGTERM)
    old = {s: signal.getsignal(s) for s in held}

    def restore() -> None:
        for s, handler in old.items():
            signal.signal(s, handler)

    def hold(signum: int, frame: Any) -> None:  # noqa: ARG001 - signal handler signature
        pending.append(signum)
        if len(pending) > 1:
            restore()
            signal.raise_signal(signum)

    for s in held:
        signal.signal(s, hold)
    try:
        yield
    finally:
        restore()
        if pending:
            signal.raise_signal(pending[0])
