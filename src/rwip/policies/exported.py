"""Saving a trained network in every format, and loading any of them as a Policy.

The export contract (one model folder, ``models/<name>/``)::

    policy.json   kind, window W, features F (names), i_max, architecture, scaling,
                  input/output names and shapes, the files below
    weights.pt    PyTorch state_dict (scaling buffers included)
    policy.pt     TorchScript
    policy.onnx   ONNX (opset 18)
    scaling.json  the input mean/std and output scale, readable

TorchScript and ONNX take the *raw* window ``x: (B, W, F) float32`` (rad, rad/s, A;
newest step last, see :mod:`rwip.policies.networks`) and return ``u: (B, 2) float32``
in A within ±i_max: the scaling and saturation are inside the graph. A runtime outside
Python needs only the ``.onnx`` file and ``window``/``features`` from ``policy.json``;
it keeps the last W steps itself, padding with the first state at start.
"""

from __future__ import annotations

import contextlib
import io
import json
import logging
import os
import warnings
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch

from rwip.policies.neural import OnnxRunner, TorchRunner, WindowPolicy
from rwip.policies.networks import PolicyNet, feature_names, network_from_spec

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


def _export_onnx(net: PolicyNet, example: torch.Tensor, path: Path) -> None:
    # torch 2.13: the dynamo exporter (torch.export + onnxscript) is the supported one;
    # the batch dimension stays dynamic, the window length is fixed by the model.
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
                net, (example,), input_names=["x"], output_names=["u"], opset_version=ONNX_OPSET,
                dynamo=True, dynamic_shapes={"window": {0: batch}}, verbose=False,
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


def parity(net: PolicyNet, folder: Path, n: int = 64, seed: int = 0) -> dict[str, float]:
    """Largest absolute difference (A) of TorchScript and ONNX Runtime vs eager PyTorch
    on ``n`` random raw windows spread like the training data (mean ± 2 std)."""
    g = torch.Generator().manual_seed(seed)
    net = net.cpu().eval()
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
    g = torch.Generator().manual_seed(0)
    example = (net.in_mean + net.in_std * torch.randn(2, net.window, net.n_features, generator=g)).float()
    _atomic(folder / WEIGHTS, lambda tmp: torch.save(net.state_dict(), tmp))
    scripted = _quiet_jit(torch.jit.script, net)
    _atomic(folder / TORCHSCRIPT, lambda tmp: _quiet_jit(torch.jit.save, scripted, str(tmp)))
    _export_onnx(net, example, folder / ONNX)
    scaling = {"features": feature_names(net.with_currents), "mean": net.in_mean.tolist(),
               "std": net.in_std.tolist(), "out_scale": float(net.out_scale)}
    _atomic(folder / SCALING_JSON, lambda tmp: tmp.write_text(json.dumps(scaling, indent=2) + "\n"))
    meta = {
        "format": FORMAT,
        "name": name,
        "kind": net.kind,
        "window": net.window,
        "with_currents": net.with_currents,
        "features": scaling["features"],
        "outputs": ["i1", "i2"],
        "i_max": float(net.out_scale),
        "input": {"name": "x", "shape": ["batch", net.window, net.n_features], "dtype": "float32",
                  "units": "rad, rad/s (states); A (previous currents); raw, newest step last"},
        "output": {"name": "u", "shape": ["batch", 2], "dtype": "float32", "units": "A, within ±i_max"},
        "padding": "at episode start the window is filled with the first state and zero previous currents",
        "arch": net.spec(),
        "scaling": scaling,
        "files": {"weights": WEIGHTS, "torchscript": TORCHSCRIPT, "onnx": ONNX, "scaling": SCALING_JSON},
        **(extra or {}),
    }
    meta.update(parity(net, folder))
    _atomic(folder / POLICY_JSON, lambda tmp: tmp.write_text(json.dumps(meta, indent=2) + "\n"))
    return meta


def read_meta(path: Path) -> dict[str, Any]:
    """Read a ``policy.json`` (raises :class:`PolicyFileError` naming it)."""
    path = Path(path)
    if not path.exists():
        raise PolicyFileError(f"policy description not found: {path}")
    try:
        meta = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise PolicyFileError(f"cannot read {path}: {exc}") from None
    missing = [k for k in ("kind", "window", "with_currents") if not isinstance(meta, dict) or k not in meta]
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


def load_policy(path: str | Path, backend: Backend | None = None, name: str | None = None) -> WindowPolicy:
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
    WindowPolicy
        ``reset(B)``, ``act(x (B, 6)) -> (B, 2)`` A.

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
    try:
        if backend == "onnx":
            runner = OnnxRunner(target)
        elif backend == "torchscript":
            runner = TorchRunner(_quiet_jit(torch.jit.load, str(target), map_location="cpu"))
        else:
            runner = TorchRunner(load_network(folder))
    except PolicyFileError:
        raise
    except Exception as exc:  # ORT and TorchScript raise their own types for a bad file
        raise PolicyFileError(f"cannot load {target}: {exc}") from None
    return WindowPolicy(runner, int(meta["window"]), bool(meta["with_currents"]),
                        name=name or meta.get("name", folder.name), kind=meta["kind"])
