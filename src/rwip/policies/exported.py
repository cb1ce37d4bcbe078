"""Saving a trained network in every format, and loading any of them as a Policy.

The export contract (one model folder, ``models/<name>/``)::

    policy.json   kind, window W, features F (names), i_max, architecture, scaling,
                  input/output names and shapes, the files below
    weights.pt    PyTorch state_dict (scaling buffers included)
    policy.pt     TorchScript
    policy.onnx   ONNX (opset 18)
    scaling.json  the input mean/std and output scale, readable

``policy.json`` ``mode`` says which of two contracts the files follow (the scaling and
saturation are inside the graph in both; raw units in, A out within ±i_max):

``window`` (FNN, window RNN/LSTM)
    ``x: (B, W, F) float32 -> u: (B, 2) float32``; newest step last (see
    :mod:`rwip.policies.networks`). A runtime keeps the last W steps itself, padding
    with the first state at start.
``stateful`` (stateful RNN/LSTM)
    The single-step cell ``(x (B, F), h (L, B, H), c (L, B, H)) -> (u (B, 2), h_out,
    c_out)`` (an RNN has no ``c``/``c_out``), float32. A runtime zeroes h, c at episode
    start and feeds each step's ``h_out``, ``c_out`` back as the next step's ``h``, ``c``;
    ``policy.json`` ``state`` gives their names and shapes.
"""

from __future__ import annotations

import contextlib
import io
import json
import logging
import math
import os
import warnings
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch

from rwip.policies.base import Policy
from rwip.policies.neural import (
    EagerStepRunner,
    OnnxRunner,
    OnnxStepRunner,
    StatefulPolicy,
    TorchRunner,
    TorchStepRunner,
    WindowPolicy,
)
from rwip.policies.networks import (
    PolicyNet, StatefulRecurrentNet, canonical_torchscript, feature_names, network_from_spec, torch_file_bytes,
)

log = logging.getLogger(__name__)

FORMAT = "rwip-policy/1"
POLICY_JSON = "policy.json"
WEIGHTS = "weights.pt"
TORCHSCRIPT = "policy.pt"
ONNX = "policy.onnx"
SCALING_JSON = "scaling.json"
ONNX_OPSET = 18
Backend = Literal["onnx", "torchscript", "torch"]
#: Default backend of :func:`load_policy` for a folder: ONNX Runtime has the lowest
#: single-sample latency (``benchmarks/inference.py``).
DEFAULT_BACKEND: Backend = "onnx"


class PolicyFileError(RuntimeError):
    """A policy file is missing or unreadable; the message names the file."""


def _atomic(path: Path, write) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    write(tmp)
    os.replace(tmp, path)


def _export_onnx(module: torch.nn.Module, example: tuple[torch.Tensor, ...], path: Path,
                 input_names: list[str], output_names: list[str], batch_axes: dict[str, int]) -> None:
    """Export ``module`` with the dynamo exporter; ``batch_axes`` names each input's batch axis."""
    # torch 2.13: the dynamo exporter (torch.export + onnxscript) is the supported one;
    # the batch dimension stays dynamic, every other one is fixed by the model.
    batch = torch.export.Dim("batch", min=1, max=1 << 20)
    # The exporter and onnxscript log every pass at INFO: keep the stage's log readable.
    loggers = [logging.getLogger(n) for n in ("torch.onnx", "onnxscript", "onnx_ir")]
    levels = [lg.level for lg in loggers]
    try:
        for lg in loggers:
            lg.setLevel(logging.ERROR)
        with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
            warnings.simplefilter("ignore")
            program = torch.onnx.export(
                module, example, input_names=input_names, output_names=output_names, opset_version=ONNX_OPSET,
                dynamo=True, dynamic_shapes={k: {axis: batch} for k, axis in batch_axes.items()}, verbose=False,
            )
    finally:
        for lg, level in zip(loggers, levels):
            lg.setLevel(level)
    _atomic(path, lambda tmp: program.save(str(tmp)))


def _quiet_jit(fn, *args, **kwargs):
    # torch 2.13 marks torch.jit deprecated (in favour of torch.export), but TorchScript
    # is still the format C++/LibTorch runtimes load; keep the warning out of the logs.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        return fn(*args, **kwargs)


def _random_step(net: StatefulRecurrentNet, n: int, seed: int) -> tuple[torch.Tensor, tuple[torch.Tensor, ...]]:
    """``n`` random raw steps (mean ± 2 std) and random states: h in (-1, 1) as tanh
    outputs are, c ~ 2·N(0, 1) (an LSTM cell state is unbounded)."""
    g = torch.Generator().manual_seed(seed)
    x = net.in_mean + 2 * net.in_std * torch.randn(n, net.n_features, generator=g)
    h = torch.rand(net.layers, n, net.hidden, generator=g) * 2 - 1
    states = (h, 2 * torch.randn(net.layers, n, net.hidden, generator=g)) if net.kind == "lstm" else (h,)
    return x.float(), states


def parity(net: PolicyNet, folder: Path, n: int = 64, seed: int = 0) -> dict[str, float]:
    """Largest absolute difference of TorchScript and ONNX Runtime vs eager PyTorch on
    ``n`` random raw inputs spread like the training data (mean ± 2 std): windows (A),
    or for a stateful net one step from random states (currents in A and new states)."""
    net = net.cpu().eval()
    if net.mode == "stateful":
        x, states = _random_step(net, n, seed)
        with torch.inference_mode():
            u, new = net.step(x, states)
        ref = [u.numpy(), *(t.numpy() for t in new)]
        args = (x.numpy(), [t.numpy() for t in states])
        ts = TorchStepRunner(_quiet_jit(torch.jit.load, str(folder / TORCHSCRIPT)))(*args)
        ox = OnnxStepRunner(folder / ONNX)(*args)

        def diff(out: tuple[np.ndarray, list[np.ndarray]]) -> float:
            return float(max(np.abs(a - b).max() for a, b in zip([out[0], *out[1]], ref)))

        return {"parity_torchscript": diff(ts), "parity_onnx": diff(ox)}
    g = torch.Generator().manual_seed(seed)
    x = net.in_mean + 2 * net.in_std * torch.randn(n, net.window, net.n_features, generator=g)
    with torch.inference_mode():
        ref = net(x).numpy()
    xs = x.numpy().astype(np.float32)
    ts = TorchRunner(_quiet_jit(torch.jit.load, str(folder / TORCHSCRIPT)))(xs)
    ox = OnnxRunner(folder / ONNX)(xs)
    return {"parity_torchscript": float(np.abs(ts - ref).max()), "parity_onnx": float(np.abs(ox - ref).max())}


def save_policy(net: PolicyNet, folder: Path, name: str, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """Write the network in every format of the contract into ``folder``.

    Parameters
    ----------
    net : PolicyNet
        Trained network (scaling set); it is moved to the CPU and put in eval mode.
    folder : Path
        Model folder (created).
    name : str
        Policy name (``policy.json`` ``name``; the default label when loaded).
    extra : dict, optional
        More entries for ``policy.json`` (e.g. training provenance).

    Returns
    -------
    dict
        ``policy.json`` as written, including the measured export parity.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    net = net.cpu().eval()
    weights = torch_file_bytes(lambda buf: torch.save(net.state_dict(), buf))
    _atomic(folder / WEIGHTS, lambda tmp: tmp.write_bytes(weights))
    units = "rad, rad/s (states); A (previous currents); raw"
    out_spec = {"name": "u", "shape": ["batch", 2], "dtype": "float32", "units": "A, within ±i_max"}
    if net.mode == "stateful":
        # The exported function is the single-step cell: one recurrent step per control step.
        module = net.step_cell()
        x_ex, states_ex = _random_step(net, 2, 0)
        example = (x_ex, *states_ex)
        names = list(net.state_names)
        state_shape = [net.layers, "batch", net.hidden]
        contract: dict[str, Any] = {
            "mode": "stateful",
            "window": None,
            "inputs": [{"name": "x", "shape": ["batch", net.n_features], "dtype": "float32", "units": units},
                       *({"name": k, "shape": state_shape, "dtype": "float32"} for k in names)],
            "outputs_spec": [out_spec, *({"name": f"{k}_out", "shape": state_shape, "dtype": "float32"} for k in names)],
            "state": {"names": names, "layers": net.layers, "hidden": net.hidden, "shape": state_shape,
                      "initial": "zeros at episode start; feed each step's <name>_out back as <name>"},
            "input": {"name": "x", "shape": ["batch", net.n_features], "dtype": "float32", "units": units},
            "output": out_spec,
        }
        onnx_io = (["x", *names], ["u", *(f"{k}_out" for k in names)], {"x": 0, **{k: 1 for k in names}})
    else:
        module = net
        g = torch.Generator().manual_seed(0)
        example = ((net.in_mean + net.in_std * torch.randn(2, net.window, net.n_features, generator=g)).float(),)
        contract = {
            "mode": "window",
            "window": net.window,
            "input": {"name": "x", "shape": ["batch", net.window, net.n_features], "dtype": "float32",
                      "units": units + ", newest step last"},
            "output": out_spec,
            "padding": "at episode start the window is filled with the first state and zero previous currents",
        }
        onnx_io = (["x"], ["u"], {"window": 0})
    scripted = _quiet_jit(torch.jit.script, module)
    script = canonical_torchscript(torch_file_bytes(lambda buf: _quiet_jit(torch.jit.save, scripted, buf)))
    _atomic(folder / TORCHSCRIPT, lambda tmp: tmp.write_bytes(script))
    _export_onnx(module, example, folder / ONNX, *onnx_io)
    scaling = {"features": feature_names(net.with_currents), "mean": net.in_mean.tolist(),
               "std": net.in_std.tolist(), "out_scale": float(net.out_scale)}
    _atomic(folder / SCALING_JSON, lambda tmp: tmp.write_text(json.dumps(scaling, indent=2) + "\n"))
    meta = {
        "format": FORMAT,
        "name": name,
        "kind": net.kind,
        "with_currents": net.with_currents,
        "features": scaling["features"],
        "outputs": ["i1", "i2"],
        "i_max": float(net.out_scale),
        **contract,
        "arch": net.spec(),
        "scaling": scaling,
        "files": {"weights": WEIGHTS, "torchscript": TORCHSCRIPT, "onnx": ONNX, "scaling": SCALING_JSON},
        **(extra or {}),
    }
    meta.update(parity(net, folder))
    _atomic(folder / POLICY_JSON, lambda tmp: tmp.write_text(json.dumps(meta, indent=2) + "\n"))
    return meta


#: The smallest ``policy.json`` for a window-mode model (FNN: window 1), as the error
#: for a bare model file shows it.
MINIMAL_META = '{"kind": "fnn", "window": 1, "with_currents": false}'

#: Units a ``policy.json`` may declare per channel, as factors to rwip's SI units.
ANGLE_UNITS = {"rad": 1.0, "deg": math.pi / 180.0}
RATE_UNITS = {"rad/s": 1.0, "deg/s": math.pi / 180.0, "rpm": 2.0 * math.pi / 60.0}
CURRENT_UNITS = {"A": 1.0, "mA": 1e-3}


def read_meta(path: Path) -> dict[str, Any]:
    """Read a ``policy.json`` (raises :class:`PolicyFileError` naming it)."""
    path = Path(path)
    if not path.exists():
        raise PolicyFileError(
            f"policy description not found: {path}. A model file needs a policy.json beside it; the minimal "
            f"one for a feed-forward network on the six states is {MINIMAL_META} (window W > 1 for a window "
            "model; a stateful recurrent cell needs \"mode\": \"stateful\" and \"state\"). Optional: "
            "\"state_order\" (the six states in the model's input order), \"state_units\" (deg, deg/s, rpm), "
            "\"current_order\" ([\"i2\", \"i1\"] if swapped) and \"current_units\" (A or mA); see docs/evaluation.md, "
            "\"Bring your own controller\"")
    try:
        meta = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise PolicyFileError(f"cannot read {path}: {exc}") from None
    required = ("kind", "with_currents", "state") if isinstance(meta, dict) and meta.get("mode") == "stateful" \
        else ("kind", "window", "with_currents")
    missing = [k for k in required if not isinstance(meta, dict) or k not in meta]
    if missing:
        raise PolicyFileError(f"{path}: missing key(s) {', '.join(missing)}")
    return meta


def load_network(folder: Path) -> PolicyNet:
    """The eager PyTorch network of a model folder (``policy.json`` + ``weights.pt``)."""
    folder = Path(folder)
    meta = read_meta(folder / POLICY_JSON)
    net = network_from_spec(meta["arch"])
    weights = folder / meta.get("files", {}).get("weights", WEIGHTS)
    try:
        net.load_state_dict(torch.load(weights, map_location="cpu", weights_only=True))
    except (OSError, RuntimeError, EOFError) as exc:
        raise PolicyFileError(f"cannot load {weights}: {exc}") from None
    return net.eval()


def load_policy(path: str | Path, backend: Backend | None = None, name: str | None = None) -> Policy:
    """Load any exported model as a :class:`~rwip.policies.base.Policy`.

    Parameters
    ----------
    path : str or Path
        A model folder (``models/<name>/``), a TorchScript ``.pt`` file or an ``.onnx``
        file; the files need ``policy.json`` beside them.
    backend : {"onnx", "torchscript", "torch"}, optional
        For a folder: which file to run (default :data:`DEFAULT_BACKEND`). A file
        decides by its suffix.
    name : str, optional
        Label (default: ``policy.json``'s ``name``).

    Returns
    -------
    WindowPolicy or StatefulPolicy
        ``reset(B)``, ``act(x (B, 6)) -> (B, 2)`` A, carrying the window or the
        recurrent state (``policy.json`` ``mode``) whatever the backend.

    Raises
    ------
    PolicyFileError
        A missing or unreadable file, named.
    """
    path = Path(path)
    if not path.exists():
        raise PolicyFileError(f"policy not found: {path}")
    folder = path if path.is_dir() else path.parent
    meta = read_meta(folder / POLICY_JSON)
    files = {**{"torchscript": TORCHSCRIPT, "onnx": ONNX, "weights": WEIGHTS}, **meta.get("files", {})}
    if path.is_dir():
        backend = backend or DEFAULT_BACKEND
        if backend not in ("onnx", "torchscript", "torch"):
            raise ValueError(f"backend must be onnx, torchscript or torch, got {backend!r}")
        target = folder / files["weights" if backend == "torch" else backend]
    else:
        suffix = {".onnx": "onnx", ".pt": "torchscript"}.get(path.suffix)
        if suffix is None:
            raise PolicyFileError(f"{path}: expected a model folder, a .pt (TorchScript) or .onnx file")
        backend, target = suffix, path
    if not target.exists():
        raise PolicyFileError(f"policy file not found: {target}")
    stateful = meta.get("mode", "window") == "stateful"
    try:
        if backend == "onnx":
            runner = (OnnxStepRunner if stateful else OnnxRunner)(target)
        elif backend == "torchscript":
            module = _quiet_jit(torch.jit.load, str(target), map_location="cpu")
            runner = TorchStepRunner(module) if stateful else TorchRunner(module)
        else:
            net = load_network(folder)
            runner = EagerStepRunner(net) if stateful else TorchRunner(net)
    except PolicyFileError:
        raise
    except Exception as exc:  # ORT and TorchScript raise their own types for a bad file
        raise PolicyFileError(f"cannot load {target}: {exc}") from None
    label = name or meta.get("name", folder.name)
    channels = ChannelMap.from_meta(meta, folder / POLICY_JSON)
    if stateful:
        st = meta["state"]
        policy: Policy = StatefulPolicy(runner, int(st["layers"]), int(st["hidden"]), len(st["names"]),
                                        bool(meta["with_currents"]), name=label, kind=meta["kind"])
    else:
        policy = WindowPolicy(runner, int(meta["window"]), bool(meta["with_currents"]), name=label,
                              kind=meta["kind"])
    return policy if channels.identity else ChannelAdapter(policy, channels)


class ChannelMap:
    """The channel order and units a foreign model expects (``policy.json``'s optional
    ``state_order``, ``state_units``, ``current_order``, ``current_units``).

    Parameters
    ----------
    in_order : ndarray of int, (6,)
        Model input j is rwip state ``in_order[j]``.
    in_scale : ndarray, (6,)
        Model input j = rwip state (SI) / ``in_scale[j]`` (e.g. π/180 for degrees).
    out_order : ndarray of int, (2,)
        Model output j is rwip current ``out_order[j]``.
    out_scale : ndarray, (2,)
        rwip current (A) = model output j · ``out_scale[j]``.
    """

    def __init__(self, in_order, in_scale, out_order, out_scale) -> None:
        self.in_order = np.asarray(in_order, dtype=int)
        self.in_scale = np.asarray(in_scale, dtype=float)
        self.out_order = np.asarray(out_order, dtype=int)
        self.out_scale = np.asarray(out_scale, dtype=float)

    @property
    def identity(self) -> bool:
        return (np.array_equal(self.in_order, np.arange(6)) and np.all(self.in_scale == 1.0)
                and np.array_equal(self.out_order, np.arange(2)) and np.all(self.out_scale == 1.0))

    @classmethod
    def from_meta(cls, meta: dict[str, Any], path: Path) -> "ChannelMap":
        """Read and check the optional fields (raises :class:`PolicyFileError` naming the key)."""
        from rwip.plant.model import INPUT_NAMES, STATE_NAMES

        def order(key: str, names: tuple[str, ...]) -> np.ndarray:
            given = meta.get(key, list(names))
            if sorted(given) != sorted(names):
                raise PolicyFileError(f"{path}: \"{key}\" must list each of {list(names)} once (got {given})")
            return np.array([names.index(n) for n in given])

        in_order = order("state_order", STATE_NAMES)
        out_order = order("current_order", INPUT_NAMES)
        units = meta.get("state_units", {})
        if not isinstance(units, dict):
            raise PolicyFileError(f"{path}: \"state_units\" must map state names to units (got {units!r})")
        in_scale = np.ones(6)
        for name, unit in units.items():
            if name not in STATE_NAMES:
                raise PolicyFileError(f"{path}: \"state_units\": unknown state {name!r} (states: {list(STATE_NAMES)})")
            table = ANGLE_UNITS if name in ("theta1", "theta2") else RATE_UNITS
            if unit not in table:
                raise PolicyFileError(f"{path}: \"state_units\".{name}: unit {unit!r} not one of {list(table)}")
            in_scale[list(in_order).index(STATE_NAMES.index(name))] = table[unit]
        out_unit = meta.get("current_units", "A")
        if out_unit not in CURRENT_UNITS:
            raise PolicyFileError(f"{path}: \"current_units\": {out_unit!r} not one of {list(CURRENT_UNITS)}")
        return cls(in_order, in_scale, out_order, np.full(2, CURRENT_UNITS[out_unit]))


class ChannelAdapter(Policy):
    """A policy in its own channel order and units, seen in rwip's (:class:`ChannelMap`).

    ``act(x)``: ``x (B, 6)`` in rwip's order and SI units -> ``u (B, 2)`` A as [i1, i2].
    A model that feeds back its previous currents gets them in its own order and units.
    """

    def __init__(self, inner: Policy, channels: ChannelMap) -> None:
        self.inner = inner
        self.channels = channels
        self.name = inner.name
        self.kind = getattr(inner, "kind", "nn")

    def reset(self, batch: int) -> None:
        super().reset(batch)
        self.inner.reset(batch)

    def act(self, x: np.ndarray) -> np.ndarray:
        c = self.channels
        x = np.atleast_2d(np.asarray(x, dtype=float))
        y = self.inner.act(x[:, c.in_order] / c.in_scale)
        u = np.empty_like(y)
        u[:, c.out_order] = y * c.out_scale
        return u
