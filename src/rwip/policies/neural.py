"""Neural policies behind the one Policy interface: a window buffer plus a runner.

:class:`WindowPolicy` carries the window of the W newest steps for each of the B
episodes and hands it to a *runner*, any callable ``(B, W, F) float32 -> (B, 2)``:
the PyTorch module itself (eager), its TorchScript export, or an ONNX Runtime session.
All three compute the same function, so evaluation and rig code never care which.

The buffer follows :mod:`rwip.data.windows` exactly: at the first ``act`` after
``reset`` the whole window is filled with the first state (zero previous currents), and
each later step shifts in the new state and the currents this policy returned at the
previous step. Step-by-step ``act`` therefore equals the network applied to the
windows of the whole sequence, as in training. (With past currents, the policy feeds
back what it *asked* for: the rig or simulator may apply less at the wheel-speed
limit, which the network cannot know.)
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np
import torch

from rwip.policies.base import Policy

Runner = Callable[[np.ndarray], np.ndarray]


class TorchRunner:
    """Run a ``torch.nn.Module`` or TorchScript module on CPU without autograd.

    Parameters
    ----------
    module : torch.nn.Module or torch.jit.ScriptModule
        Maps ``(B, W, F)`` to ``(B, 2)``; put in eval mode here.
    """

    def __init__(self, module: torch.nn.Module) -> None:
        self.module = module.cpu().eval()

    def __call__(self, window: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            # from_numpy shares the buffer: no copy on the control path.
            return self.module(torch.from_numpy(window)).numpy()


class OnnxRunner:
    """Run an exported ONNX model with ONNX Runtime (CPU).

    Parameters
    ----------
    path : str or Path
        The ``.onnx`` file (input ``x`` (B, W, F) float32, output ``u`` (B, 2)).
    threads : int
        Intra-op threads; 1 is fastest for single-sample control steps.
    """

    def __init__(self, path: str | Path, threads: int = 1) -> None:
        import onnxruntime as ort

        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        self.session = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
        self.input = self.session.get_inputs()[0].name
        self.output = [self.session.get_outputs()[0].name]

    def __call__(self, window: np.ndarray) -> np.ndarray:
        return self.session.run(self.output, {self.input: window})[0]


class WindowPolicy(Policy):
    """A network on a window of past steps, as a :class:`~rwip.policies.base.Policy`.

    Parameters
    ----------
    runner : callable
        ``(B, W, F) float32 -> (B, 2)`` currents in A.
    window : int
        W (1 for the FNN).
    with_currents : bool
        Each step also carries the previous currents (F = 8), else F = 6.
    name : str
        Label for tables and MLflow.
    kind : str
        ``fnn``, ``rnn`` or ``lstm`` (informational; behaviour depends only on the above).

    Notes
    -----
    ``act(x)``: ``x (B, 6)`` rad, rad/s -> ``u (B, 2)`` A, float64. Calling ``act``
    with a batch size other than the one of the last ``reset`` starts new episodes.
    """

    def __init__(self, runner: Runner, window: int, with_currents: bool = False, name: str = "nn",
                 kind: str = "nn") -> None:
        self.runner = runner
        self.window = int(window)
        self.with_currents = bool(with_currents)
        self.n_features = 8 if with_currents else 6
        self.name = name
        self.kind = kind
        self.reset(1)

    def reset(self, batch: int) -> None:
        super().reset(batch)
        self._buf = np.zeros((batch, self.window, self.n_features), dtype=np.float32)
        self._fresh = True

    def act(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=np.float32)
        if x.ndim == 1:
            x = x[None]
        buf = self._buf
        if x.shape[0] != buf.shape[0]:
            self.reset(x.shape[0])
            buf = self._buf
        if self._fresh:
            buf[:, :, :6] = x[:, None, :]  # pad with the first state; previous currents stay 0
            self._fresh = False
        else:
            if self.window > 1:
                buf[:, :-1] = buf[:, 1:]  # numpy buffers overlapping copies correctly
            buf[:, -1, :6] = x
            if self.with_currents:
                buf[:, -1, 6:] = self._u_prev
        u = self.runner(buf)
        if self.with_currents:
            self._u_prev = u
        return u.astype(np.float64)


def torch_policy(net: torch.nn.Module, name: str = "nn") -> WindowPolicy:
    """Wrap an (eager) :class:`~rwip.policies.networks.PolicyNet` as a policy (the
    network is moved to the CPU and put in eval mode)."""
    return WindowPolicy(TorchRunner(net), net.window, getattr(net, "with_currents", False), name=name,
                        kind=getattr(net, "kind", "nn"))
