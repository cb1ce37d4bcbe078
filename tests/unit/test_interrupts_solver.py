"""A signal that lands while IPOPT runs is not swallowed by CasADi: the solve that was
running ends and the signal's exception is raised (rwip.interrupts)."""

from __future__ import annotations

import os
import signal
import threading
import time

import numpy as np
import pytest

from rwip import interrupts
from rwip.config import compose
from rwip.ocp import OcpProblem, build_solver


@pytest.fixture
def handlers():
    saved = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT)}
    interrupts.install()
    yield
    for s, h in saved.items():
        signal.signal(s, h)


@pytest.mark.parametrize("sig, exc", [(signal.SIGTERM, interrupts.Interrupted), (signal.SIGINT, KeyboardInterrupt)])
def test_a_signal_during_a_solve_stops_the_loop_of_solves(handlers, sig, exc):
    cfg = compose(["plant.source=config"])
    solver = build_solver(OcpProblem.from_config(cfg.ocp), cfg.ocp)
    p = cfg.plant.params.to_params().to_vector()
    x0 = np.array([0.5, -0.4, 2.0, -1.0, 200.0, -250.0])
    solver.solve(x0, p)  # compiled and loaded before the clock starts
    threading.Timer(0.3, os.kill, (os.getpid(), sig)).start()
    t0, done = time.monotonic(), 0
    with pytest.raises(exc):
        for _ in range(40):  # ~0.2 s each: the signal lands inside IPOPT almost surely
            solver.solve(x0, p)
            done += 1
    # Raised at the end of the solve that was running, not after the loop.
    assert done < 40 and time.monotonic() - t0 < 0.3 + 2.0
    # Once raised it is not raised again by the next solve.
    mark = interrupts.mark()
    assert solver.solve(x0, p).success
    interrupts.raise_since(mark)
