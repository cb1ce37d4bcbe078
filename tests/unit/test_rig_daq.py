"""The NI-DAQ adapter against a test double of nidaqmx's task layer.

Checks (without the NI driver): every nidaqmx call, enum and attribute the adapter
uses exists in the installed nidaqmx with a compatible signature; the channels and
timing it configures are exactly ``conf/rig/daq.yaml``; signals are decoded and
encoded with the configured scales; late ticks are detected; stop writes zero.
"""

from __future__ import annotations

import ast
import enum
import inspect
import subprocess
import sys
import types
import warnings
from pathlib import Path

import nidaqmx
import nidaqmx.constants
import nidaqmx.errors
import nidaqmx.system
import nidaqmx.task
import nidaqmx.task.collections
import nidaqmx.types
import numpy as np
import pytest

import rwip.rig.daq as daq_module
from rwip.config import compose
from rwip.config.rig import DaqSection
from rwip.rig.daq import DaqRig, DaqUnavailable, driver_status
from rwip.rig.safety import SafeRig, guarded

REAL = {
    "Task": nidaqmx.Task,
    "AIChannelCollection": nidaqmx.task.collections.AIChannelCollection,
    "CIChannelCollection": nidaqmx.task.collections.CIChannelCollection,
    "AOChannelCollection": nidaqmx.task.collections.AOChannelCollection,
    "Timing": nidaqmx.task.Timing,
}


class Log(list):
    """Calls as (task name, owner class, method, args, kwargs)."""


class _Part:
    """A task attribute (channel collection, timing) that records its calls."""

    def __init__(self, task: "FakeTask", owner: str, methods: tuple[str, ...]) -> None:
        self._task, self._owner, self._methods = task, owner, methods

    def __getattr__(self, name: str):
        if name not in self._methods:
            raise AttributeError(f"test double of {self._owner} has no {name}")

        def call(*args, **kwargs):
            self._task.log.append((self._task.name, self._owner, name, args, kwargs))
            self._task.channels.append((name, args, kwargs)) if name.startswith("add_") else None

        return call


class FakeTask:
    """Double of nidaqmx.Task: records calls; reads come from ``feed(task, tick)``."""

    #: Attributes the double offers; all must exist on the real Task (checked below).
    SURFACE = ("ai_channels", "ci_channels", "ao_channels", "timing", "start", "stop", "close", "read", "write")

    def __init__(self, log: Log, feed, new_task_name: str = "", **kwargs) -> None:
        self.log, self.feed, self.name = log, feed, new_task_name
        self.channels: list = []
        self.started = False
        self.reads = 0
        log.append((new_task_name, "Task", "__init__", (new_task_name,), kwargs))
        self.ai_channels = _Part(self, "AIChannelCollection", ("add_ai_voltage_chan",))
        self.ci_channels = _Part(self, "CIChannelCollection", ("add_ci_ang_encoder_chan",))
        self.ao_channels = _Part(self, "AOChannelCollection", ("add_ao_voltage_chan",))
        self.timing = _Part(self, "Timing", ("cfg_samp_clk_timing",))

    def _rec(self, method, args, kwargs):
        self.log.append((self.name, "Task", method, args, kwargs))

    def start(self):
        self._rec("start", (), {})
        self.started = True

    def stop(self):
        self._rec("stop", (), {})

    def close(self):
        self._rec("close", (), {})

    def read(self, *args, **kwargs):
        self._rec("read", args, kwargs)
        value = self.feed(self, self.reads)
        self.reads += 1
        return value

    def write(self, data, *args, **kwargs):
        self._rec("write", (data, *args), kwargs)
        return len(data)


def fake_nidaqmx(feed, found=True):
    log = Log()

    class _System:
        @staticmethod
        def local():
            if not found:
                raise nidaqmx.errors.DaqNotFoundError("Could not find an installation of NI-DAQmx.")
            return types.SimpleNamespace(driver_version=types.SimpleNamespace(major_version=24, minor_version=8,
                                                                              update_version=0))

    module = types.SimpleNamespace(
        Task=lambda new_task_name="", **kw: FakeTask(log, feed, new_task_name, **kw),
        constants=nidaqmx.constants, errors=nidaqmx.errors, system=types.SimpleNamespace(System=_System),
    )
    return module, log


def quiet_feed(task, k):
    if task.name == "rwip_gyros":
        return [1.5, 1.5]
    return 0.0


@pytest.fixture(scope="module")
def rc():
    return compose(["plant.source=config", "rig=daq"]).rig


def open_rig(rc, feed=quiet_feed, **kw):
    module, log = fake_nidaqmx(feed)
    rig = DaqRig.from_config(rc, nidaqmx_module=module, ask=lambda msg: None, **kw)
    rig.open()
    return rig, log


def test_every_call_binds_to_the_installed_nidaqmx_signature(rc):
    rig, log = open_rig(rc)
    for _ in range(3):
        rig.read()
        rig.write(np.array([0.5, -0.5]))
    rig.stop()
    owners = {entry[1] for entry in log}
    assert owners == set(REAL)
    for task, owner, method, args, kwargs in log:
        real = getattr(REAL[owner], method)
        sig = inspect.signature(real)
        bound = sig.bind(None, *args, **kwargs)  # None stands for self
        for name, value in bound.arguments.items():
            default = sig.parameters[name].default
            if isinstance(default, enum.Enum):
                assert isinstance(value, type(default)), f"{owner}.{method}({name}={value!r}) needs {type(default)}"
    for attr in FakeTask.SURFACE:
        assert hasattr(nidaqmx.Task, attr), attr


def test_every_nidaqmx_name_in_the_adapter_exists():
    """Static check of daq.py: each ``nx.…`` and ``c.…`` (constants) chain resolves in the
    installed package, including code paths the double does not reach."""
    tree = ast.parse(Path(daq_module.__file__).read_text())
    roots = {"nx": nidaqmx, "c": nidaqmx.constants}
    chains = set()

    def chain(node):
        parts = []
        while isinstance(node, ast.Attribute):
            parts.append(node.attr)
            node = node.value
        if isinstance(node, ast.Attribute) or not isinstance(node, ast.Name):
            return None
        return node.id, parts[::-1]

    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and not isinstance(getattr(node, "parent", None), ast.Attribute):
            got = chain(node)
            if got and got[0] in roots:
                chains.add((got[0], tuple(got[1])))
            # self.nx.errors.DaqWarning and the like
            if got and got[0] == "self" and got[1][:1] == ["nx"] and len(got[1]) > 1:
                chains.add(("nx", tuple(got[1][1:])))
    assert len(chains) >= 10
    task_methods = {"Task"}
    for root, parts in sorted(chains):
        obj = roots[root]
        for p in parts:
            if p in ("ai_channels", "ci_channels", "ao_channels", "timing"):
                break
            assert hasattr(obj, p), f"nidaqmx has no {root}.{'.'.join(parts)} (failed at {p})"
            obj = getattr(obj, p)
    assert task_methods <= {p[0] for _, p in chains}
    # What driver_status reads from System.local().driver_version.
    assert isinstance(inspect.getattr_static(nidaqmx.system.System, "driver_version"), property)
    assert set(nidaqmx.types.DriverVersion._fields) >= {"major_version", "minor_version", "update_version"}
    # Terminal configurations allowed by the schema are all real enum members.
    for name in DaqSection.model_fields["gyro_terminal"].annotation.__args__:
        assert hasattr(nidaqmx.constants.TerminalConfiguration, name)


def test_channels_and_timing_match_conf(rc):
    rig, log = open_rig(rc)
    d, s = rc.daq, rc.sensors
    c = nidaqmx.constants
    calls = {}
    for task, owner, method, args, kwargs in log:
        calls.setdefault(task, []).append((method, args, kwargs))
    # Gyros: one AI task, the configured channels, range, terminal, master clock.
    ai = calls["rwip_gyros"]
    chans = [(a[0], k) for m, a, k in ai if m == "add_ai_voltage_chan"]
    assert [ch for ch, _ in chans] == d.gyros == ["Dev1/ai0", "Dev1/ai1"]
    for _, k in chans:
        assert k["terminal_config"] is c.TerminalConfiguration.RSE
        assert (k["min_val"], k["max_val"]) == (-s.ai_range, s.ai_range)
    (_, targs, tk), = [x for x in ai if x[0] == "cfg_samp_clk_timing"]
    assert targs == (rc.rate_hz,) and tk["sample_mode"] is c.AcquisitionType.HW_TIMED_SINGLE_POINT
    assert "source" not in tk  # onboard clock: this task is the master
    # Encoders: one task per counter, X4, radians, configured PPR, following the AI clock.
    for name in ("theta1", "theta2", "phi1", "phi2"):
        enc = calls[f"rwip_enc_{name}"]
        (_, a, k), = [x for x in enc if x[0] == "add_ci_ang_encoder_chan"]
        assert a == (d.encoders[name].counter,)
        assert k["decoding_type"] is c.EncoderType.X_4 and k["units"] is c.AngleUnits.RADIANS
        assert k["pulses_per_rev"] == s.encoder_ppr == 2048 and k["zidx_enable"] is False
        (_, targs, tk), = [x for x in enc if x[0] == "cfg_samp_clk_timing"]
        assert targs == (rc.rate_hz,) and tk["source"] == d.sample_clock == "/Dev1/ai/SampleClock"
        assert tk["sample_mode"] is c.AcquisitionType.HW_TIMED_SINGLE_POINT
    assert [calls[f"rwip_enc_{n}"][1][1][0] for n in ("theta1", "theta2", "phi1", "phi2")] == [
        "Dev1/ctr0", "Dev1/ctr1", "Dev2/ctr0", "Dev2/ctr1"]
    # Drives: AO on the configured channels, ±ao_range, same clock, zero written before start.
    ao = calls["rwip_drives"]
    assert [a[0] for m, a, k in ao if m == "add_ao_voltage_chan"] == d.currents
    (_, targs, tk), = [x for x in ao if x[0] == "cfg_samp_clk_timing"]
    assert tk["source"] == d.sample_clock and targs == (rc.rate_hz,)
    methods = [m for m, _, _ in ao]
    assert methods.index("write") < methods.index("start")
    first_write = [x for x in ao if x[0] == "write"][0]
    assert first_write[1][0] == [0.0, 0.0] and first_write[2]["auto_start"] is False
    # Start order: every follower before the clock master.
    starts = [t for t, o, m, a, k in log if m == "start"]
    assert starts[-1] == "rwip_gyros" and len(starts) == 6


def test_decoding_and_encoding_use_the_config_scales(rc):
    def feed(task, k):
        if task.name == "rwip_gyros":
            return [1.5 + 0.063 * 0.2, 1.5 - 0.063 * 0.1]
        return {"rwip_enc_theta1": 0.1, "rwip_enc_theta2": -0.05, "rwip_enc_phi1": 2.0, "rwip_enc_phi2": -3.0}[task.name]

    rig, log = open_rig(rc, feed)
    m = rig.read()
    np.testing.assert_allclose(m.encoders, [0.1, -0.05, 2.0, -3.0])
    np.testing.assert_allclose(m.gyro_v, [1.5126, 1.4937])
    rig.write(np.array([1.5, -3.0]))
    assert log[-1][2] == "write" and log[-1][3][0] == pytest.approx([3.0, -6.0])  # 2 V/A
    rig.stop()
    zero_task = [e for e in log if e[0] == "rwip_zero"]
    assert [e[2] for e in zero_task] == ["__init__", "add_ao_voltage_chan", "add_ao_voltage_chan", "write", "close"]
    assert zero_task[3][3][0] == [0.0, 0.0]
    assert all(e[2] in ("stop", "close") for e in log if e[0].startswith("rwip_enc") and e[2] in ("stop", "close"))
    assert not rig.opened


def test_late_ticks_from_warnings_errors_and_host_time(rc):
    state = {"mode": None}

    def feed(task, k):
        if task.name == "rwip_gyros":
            if state["mode"] == "warn":
                state["mode"] = None
                warnings.warn(nidaqmx.errors.DaqWarning("missed", 209802))
            elif state["mode"] == "error":
                state["mode"] = None
                raise nidaqmx.errors.DaqReadError("3 or more missed", -209803, 0)
            return [1.5, 1.5]
        return 0.0

    now = {"t": 0.0}
    rig, _ = open_rig(rc, feed, clock=lambda: now["t"])

    def tick(dt=0.01):
        now["t"] += dt
        return rig.read()

    assert tick().late == 0 and tick().late == 0
    state["mode"] = "warn"
    assert tick().late == 1
    state["mode"] = "error"
    assert tick().late == 3
    assert tick(0.03).late == 2  # host clock: 3 periods since the last tick, 2 clocks missed
    assert tick().late == 0


def test_safety_on_the_daq_zeroes_the_outputs_in_the_same_tick(rc):
    def feed(task, k):
        if task.name == "rwip_gyros":
            return [1.5, 1.5]
        return 0.9 if (task.name == "rwip_enc_theta2" and k >= 3) else 0.0

    rig, log = open_rig(rc, feed)
    safe = SafeRig(rig, rc.safety)
    with pytest.raises(Exception, match="angle_limit"):
        with guarded(safe):
            for _ in range(10):
                safe.read()
                safe.write(np.array([2.0, 2.0]))
    drive_writes = [e[3][0] for e in log if e[0] == "rwip_drives" and e[2] == "write"]
    # writes: initial zero, 3 ticks at 4 V, then zero at once (trip), zero again at stop.
    assert drive_writes[:4] == [[0.0, 0.0], [4.0, 4.0], [4.0, 4.0], [4.0, 4.0]]
    assert drive_writes[4] == [0.0, 0.0]
    assert not rig.opened


def test_missing_driver_is_a_clear_error(rc):
    module, _ = fake_nidaqmx(quiet_feed, found=False)
    found, msg = driver_status(module)
    assert not found and msg.startswith("NI-DAQmx driver not found")
    rig = DaqRig.from_config(rc, nidaqmx_module=module)
    with pytest.raises(DaqUnavailable, match="NI-DAQmx driver not found"):
        rig.open()


def test_installed_driver_status_and_lazy_import():
    found, msg = driver_status()
    assert isinstance(found, bool) and msg
    if not found:
        assert "NI-DAQmx" in msg
    code = "import sys, rwip.rig, rwip.stages.rig_trials, rwip.stages.sysid_record; print('nidaqmx' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
