"""Neural policies behind the one Policy interface: a window buffer or a carried
recurrent state, plus a runner.

Window mode: :class:`WindowPolicy` carries the window of the W newest steps for each of the B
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

Stateful mode (:class:`StatefulPolicy`): the recurrent state (h, c), each (L, B, H),
is zeroed at ``reset`` and carried between calls; each ``act`` is *one* recurrent
step through a *step runner* ``(x (B, F), [h, c]) -> (u (B, 2), [h', c'])``: the
eager network's :meth:`~rwip.policies.networks.StatefulRecurrentNet.step`, its
exported TorchScript cell, or the ONNX cell in ONNX Runtime. Step-by-step ``act``
equals the network on the whole sequence from t = 0, as in training.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import torch

from rwip.policies.base import Policy

Runner = Callable[[np.ndarray], np.ndarray]
#: ``(x (B, F) float32, states [(L, B, H) float32, ...]) -> (u (B, 2), new states)``.
StepRunner = Callable[[np.ndarray, Sequence[np.ndarray]], tuple[np.ndarray, list[np.ndarray]]]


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


class EagerStepRunner:
    """One step of an eager :class:`~rwip.policies.networks.StatefulRecurrentNet` (CPU, no autograd).

    Parameters
    ----------
    net : StatefulRecurrentNet
        Put on the CPU in eval mode here.
    """

    def __init__(self, net: torch.nn.Module) -> None:
        self.net = net.cpu().eval()

    def __call__(self, x: np.ndarray, states: Sequence[np.ndarray]) -> tuple[np.ndarray, list[np.ndarray]]:
        with torch.inference_mode():
            u, new = self.net.step(torch.from_numpy(x), tuple(torch.from_numpy(s) for s in states))
            return u.numpy(), [t.numpy() for t in new]


class TorchStepRunner:
    """One step of an exported TorchScript cell ``(x, h[, c]) -> (u, h'[, c'])`` on CPU.

    Parameters
    ----------
    module : torch.jit.ScriptModule or torch.nn.Module
        The cell (:class:`~rwip.policies.networks.LSTMStepCell` or ``RNNStepCell``).
    """

    def __init__(self, module: torch.nn.Module) -> None:
        self.module = module.cpu().eval()

    def __call__(self, x: np.ndarray, states: Sequence[np.ndarray]) -> tuple[np.ndarray, list[np.ndarray]]:
        with torch.inference_mode():
            out = self.module(torch.from_numpy(x), *(torch.from_numpy(s) for s in states))
            return out[0].numpy(), [t.numpy() for t in out[1:]]


class OnnxStepRunner(OnnxRunner):
    """One step of an exported ONNX cell in ONNX Runtime (CPU), without allocations.

    Parameters
    ----------
    path : str or Path
        The ``.onnx`` file: inputs ``x`` (B, F) and the states (``h``, ``c``: (L, B, H)),
        outputs ``u`` (B, 2) and the new states (``h_out``, ``c_out``), all float32.
    threads : int
        Intra-op threads; 1 is fastest for single-sample control steps.

    Notes
    -----
    ``session.run`` builds feeds and allocates outputs on every call, about a fifth of
    a batch-1 LSTM step. Instead the inputs and outputs are bound once per batch size
    to two sets of state buffers A and B (ONNX Runtime I/O binding), used in turn:
    step k reads A and writes B, step k + 1 reads B and writes A. The returned ``u``
    and states are therefore the runner's buffers, valid until the call after next:
    one runner serves one policy, and a caller that keeps states copies them.
    """

    def __init__(self, path: str | Path, threads: int = 1) -> None:
        super().__init__(path, threads)
        self.inputs = [i.name for i in self.session.get_inputs()]
        self.output = [o.name for o in self.session.get_outputs()]
        self._batch = -1

    def _bind(self, x: np.ndarray, states: Sequence[np.ndarray]) -> None:
        self._batch = x.shape[0]
        self._x = np.empty(x.shape, np.float32)
        self._u = np.empty((x.shape[0], 2), np.float32)
        self._bufs = [[np.empty(s.shape, np.float32) for s in states] for _ in range(2)]
        self._bindings = []
        for k in range(2):
            b = self.session.io_binding()
            for name, arr in zip(self.inputs, (self._x, *self._bufs[k])):
                b.bind_input(name, "cpu", 0, np.float32, list(arr.shape), arr.ctypes.data)
            for name, arr in zip(self.output, (self._u, *self._bufs[1 - k])):
                b.bind_output(name, "cpu", 0, np.float32, list(arr.shape), arr.ctypes.data)
            self._bindings.append(b)
        self._k = 0

    def __call__(self, x: np.ndarray, states: Sequence[np.ndarray]) -> tuple[np.ndarray, list[np.ndarray]]:
        if x.shape[0] != self._batch:
            self._bind(x, states)
        k = self._k
        for buf, s in zip(self._bufs[k], states):
            if s is not buf:  # a fresh state (reset) or one not from this runner: copy it in
                np.copyto(buf, s)
        np.copyto(self._x, x)
        self.session.run_with_iobinding(self._bindings[k])
        self._k = 1 - k
        return self._u, list(self._bufs[1 - k])


class StatefulPolicy(Policy):
    """A recurrent network that carries its state (h, c) between control steps.

    Parameters
    ----------
    runner : callable
        :data:`StepRunner`: ``(x (B, F) float32, states) -> (u (B, 2), new states)``.
    layers, hidden : int
        L and H of the state tensors (L, B, H).
    n_states : int
        2 for an LSTM (h, c), 1 for an RNN (h).
    with_currents : bool
        Each step also carries the previous currents (F = 8; zero at episode start), else F = 6.
    name : str
        Label for tables and MLflow.
    kind : str
        ``rnn`` or ``lstm`` (informational).

    Notes
    -----
    ``act(x)``: ``x (B, 6)`` rad, rad/s -> ``u (B, 2)`` A, float64; one recurrent step per
    call and batch row. ``reset(B)`` zeroes the state. Calling ``act`` with a batch size
    other than the one of the last ``reset`` starts new episodes. ``states`` (list of
    (L, B, H) float32) is the carried state; it may share memory with the runner, so
    copy it to keep a snapshot.
    """

    mode = "stateful"

    def __init__(self, runner: StepRunner, layers: int, hidden: int, n_states: int, with_currents: bool = False,
                 name: str = "nn", kind: str = "lstm") -> None:
        self.runner = runner
        self.layers, self.hidden, self.n_states = int(layers), int(hidden), int(n_states)
        self.with_currents = bool(with_currents)
        self.n_features = 8 if with_currents else 6
        self.window = 1  # one new step per call: the history is in the state
        self.name = name
        self.kind = kind
        self.reset(1)

    def reset(self, batch: int) -> None:
        super().reset(batch)
        self.states = [np.zeros((self.layers, batch, self.hidden), dtype=np.float32) for _ in range(self.n_states)]
        self._feat = np.zeros((batch, self.n_features), dtype=np.float32)  # previous currents 0 at start

    def act(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=np.float32)
        if x.ndim == 1:
            x = x[None]
        if x.shape[0] != self._feat.shape[0]:
            self.reset(x.shape[0])
        feat = self._feat
        feat[:, :6] = x
        # The new states are fed back as they are (no copy on the control path); the
        # ONNX runner's are its own double buffers (see OnnxStepRunner).
        u, self.states = self.runner(feat, self.states)
        if self.with_currents:
            feat[:, 6:] = u  # this step's request is the next step's "previous currents"
        return u.astype(np.float64)  # a copy: u may be the runner's buffer


def torch_policy(net: torch.nn.Module, name: str = "nn") -> Policy:
    """Wrap an (eager) :class:`~rwip.policies.networks.PolicyNet` as a policy (the
    network is moved to the CPU and put in eval mode): a :class:`StatefulPolicy` for a
    stateful recurrent net, else a :class:`WindowPolicy`."""
    if getattr(net, "mode", "window") == "stateful":
        return StatefulPolicy(EagerStepRunner(net), net.layers, net.hidden, len(net.state_names),
                              net.with_currents, name=name, kind=net.kind)
    return WindowPolicy(TorchRunner(net), net.window, getattr(net, "with_currents", False), name=name,
                        kind=getattr(net, "kind", "nn"))
