"""An interrupted stage says so in one line, exits 128 + the signal, and keeps its work."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("sig,code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_an_interrupted_stage_prints_one_line_and_exits_with_the_signal(tmp_path, sig, code):
    env = {**os.environ, "RWIP_ROOT": str(ROOT), "MLFLOW_TRACKING_URI": f"sqlite:///{tmp_path / 'm.db'}",
           "RWIP_TQDM_DISABLE": "1"}
    cmd = [sys.executable, "-m", "rwip.stages.ceiling", "scale=quick", "plant.source=config",
           "parallel.n_workers=1", "robustness.ceiling.shard_size=2"]
    proc = subprocess.Popen(cmd, cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, start_new_session=True)
    lines = []
    deadline = time.monotonic() + 240
    for line in proc.stdout:  # wait until shards are being written
        lines.append(line)
        if "ceiling shard 1/" in line or time.monotonic() > deadline:
            break
    os.kill(proc.pid, sig)
    rest, _ = proc.communicate(timeout=120)
    out = "".join(lines) + rest
    assert proc.returncode == code, out[-3000:]
    assert "interrupted (" in out and "run the stage again" in out
    assert "Traceback" not in out, out[-3000:]
    # In the stage's work folder (not a DVC output, rwip.staging), where the next run resumes.
    kept = list(tmp_path.glob("outputs/*/*/.rwip/work/ceiling/meta/shard-*.parquet"))
    assert kept, "finished shards must stay"
