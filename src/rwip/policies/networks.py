"""The imitation networks (§4.2.2-4.2.3): FNN, RNN and LSTM, in two modes.

*Window mode* (FNN, and RNN/LSTM with ``model.<arch>.mode: window``): the network
sees the W newest steps and re-runs its recurrence over them from a zero state at
every control step. Calling convention, which is also the export contract::

    u = net(window)     # window: (B, W, F) float32, raw units  ->  u: (B, 2) A

*Stateful mode* (RNN/LSTM, the default): :class:`StatefulRecurrentNet` consumes a
trajectory's steps from t = 0 and carries the recurrent state (h, c) from one control
step to the next, so a control step costs one recurrent step instead of W::

    u_seq = net(seq)                      # seq: (B, T, F) from t = 0  ->  (B, T, 2) A
    u, state = net.step(x, state)         # x: (B, F), state: (h, c) each (L, B, H)

and it is exported as its single-step cell (:meth:`StatefulRecurrentNet.step_cell`)::

    u, h', c' = cell(x, h, c)             # LSTM;  RNN: u, h' = cell(x, h)

In window mode ``window[:, -1]`` is the newest step. A step's features are the state
``[θ1, θ2, θ̇1, θ̇2, φ̇1, φ̇2]`` (rad, rad/s) and, when ``with_currents`` is set, the
currents ``[i1, i2]`` (A) applied on the interval *before* that state (zero before the
first step). The thesis's FNN sees one step (W = 1, ``model.fnn.window``).

The scaling lives inside the module as buffers, so a saved or exported network takes
raw units: ``in_mean``/``in_std`` (F,) standardise the features, and the output is
``out_scale · tanh(z)`` with ``out_scale = i_max``. We saturate with ``tanh`` rather
than a clamp: the OCP currents sit on ±i_max over long stretches (bang-bang arcs), and
a clamp has zero gradient beyond the limit, so an output that overshoots a target just
inside the limit would never be pulled back; ``tanh`` keeps a gradient everywhere and
makes the bound part of the trained function (no train/deploy difference).
"""

from __future__ import annotations

import copy
from typing import Any, Callable, Mapping, Optional

import torch
from torch import nn

from rwip.plant.model import INPUT_NAMES, STATE_NAMES

KINDS = ("fnn", "rnn", "lstm")
MODES = ("window", "stateful")
#: Names of the carried recurrent state tensors, each (L, B, H), per recurrent cell.
STATE_NAMES_OF = {"lstm": ("h", "c"), "rnn": ("h",)}
_ACTIVATIONS = {"relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU}


def feature_names(with_currents: bool) -> list[str]:
    """Names of the F features of one window step."""
    return [*STATE_NAMES, *(f"{n}_prev" for n in INPUT_NAMES)] if with_currents else list(STATE_NAMES)


class PolicyNet(nn.Module):
    """Base of the imitation networks: scaling buffers and the saturated output.

    Parameters
    ----------
    n_features : int
        F, features per window step (6, or 8 with past currents).
    window : int
        W, steps per input window.
    i_max : float
        Output bound, A.
    """

    kind = "base"
    #: ``window`` (input (B, W, F) -> (B, 2)) or ``stateful`` (:class:`StatefulRecurrentNet`).
    mode = "window"

    def __init__(self, n_features: int, window: int, i_max: float) -> None:
        super().__init__()
        self.n_features = int(n_features)
        self.window = int(window)
        self.register_buffer("in_mean", torch.zeros(n_features))
        self.register_buffer("in_std", torch.ones(n_features))
        self.register_buffer("out_scale", torch.tensor(float(i_max)))

    def set_scaling(self, mean: Any, std: Any) -> None:
        """Set the input standardisation (raw units, shape (F,)); ``std`` is floored
        at 1e-6 of its largest entry so a constant feature cannot divide by zero."""
        mean_t = torch.as_tensor(mean, dtype=torch.float32).reshape(self.n_features)
        std_t = torch.as_tensor(std, dtype=torch.float32).reshape(self.n_features)
        std_t = torch.clamp(std_t, min=float(std_t.max()) * 1e-6 + 1e-12)
        self.in_mean.copy_(mean_t)
        self.in_std.copy_(std_t)

    def body(self, z: torch.Tensor) -> torch.Tensor:  # pragma: no cover - abstract
        raise NotImplementedError

    def forward(self, window: torch.Tensor) -> torch.Tensor:
        """``(B, W, F)`` raw inputs -> ``(B, 2)`` currents in A, within ±i_max."""
        z = (window - self.in_mean) / self.in_std
        return self.out_scale * torch.tanh(self.body(z))

    def spec(self) -> dict[str, Any]:
        """Architecture as plain data (rebuilt by :func:`network_from_spec`)."""
        raise NotImplementedError


def _mlp(n_in: int, hidden: list[int], activation: str, dropout: float) -> tuple[nn.Sequential, int]:
    layers: list[nn.Module] = []
    for width in hidden:
        layers += [nn.Linear(n_in, width), _ACTIVATIONS[activation]()]
        if dropout > 0:
            layers.append(nn.Dropout(dropout))
        n_in = width
    return nn.Sequential(*layers), n_in


def _build_recurrent(net: nn.Module, cell: str, hidden: int, layers: int, head: list[int], dropout: float,
                     with_currents: bool) -> None:
    """Give ``net`` the layers both recurrent networks share: the ``nn.RNN``/``nn.LSTM``
    stack, the ReLU head with dropout and the 2-current output layer."""
    if cell not in ("rnn", "lstm"):
        raise ValueError(f"cell must be 'rnn' or 'lstm', got {cell!r}")
    net.kind = cell
    net.with_currents = bool(with_currents)
    net.hidden, net.layers, net.head_widths, net.dropout = int(hidden), int(layers), [int(h) for h in head], float(dropout)
    rnn_cls = nn.LSTM if cell == "lstm" else nn.RNN
    net.rnn = rnn_cls(net.n_features, net.hidden, net.layers, batch_first=True)
    net.head, width = _mlp(net.hidden, net.head_widths, "relu", net.dropout)
    net.out = nn.Linear(width, 2)


class FNN(PolicyNet):
    """Feedforward network on the current state (thesis nominal NN: 3 × 128 ReLU), or on
    a window of the W newest steps, flattened (``window`` > 1, optionally with the past
    currents): a memoryless network that can still tell plants apart by how they responded.

    Parameters
    ----------
    hidden : list of int
        Widths of the hidden layers.
    activation : {"relu", "tanh", "elu"}
    window : int
        W, steps per input window (1: the state alone, the thesis's FNN).
    with_currents : bool
        Also feed the currents applied before each step of the window.
    i_max : float
        Output bound, A (keyword only, no default: ``plant.i_max``).
    """

    kind = "fnn"

    def __init__(self, hidden: list[int], activation: str = "relu", window: int = 1, with_currents: bool = False,
                 *, i_max: float) -> None:
        super().__init__(n_features=len(feature_names(with_currents)), window=window, i_max=i_max)
        self.hidden = [int(h) for h in hidden]
        self.activation = activation
        self.with_currents = bool(with_currents)
        self.mlp, width = _mlp(self.n_features * self.window, self.hidden, activation, 0.0)
        self.out = nn.Linear(width, 2)

    def body(self, z: torch.Tensor) -> torch.Tensor:
        return self.out(self.mlp(z.reshape(z.shape[0], -1)))

    def spec(self) -> dict[str, Any]:
        spec = {"kind": self.kind, "hidden": self.hidden, "activation": self.activation,
                "i_max": float(self.out_scale)}
        # Only where they differ from the one-state FNN: the spec is part of a training's
        # resume identity, and the FNNs trained before windows existed must keep theirs.
        if self.window != 1 or self.with_currents:
            spec.update(window=self.window, with_currents=self.with_currents)
        return spec


class RecurrentNet(PolicyNet):
    """Recurrent network on a window: ``nn.RNN``/``nn.LSTM``, then a ReLU head.

    The recurrent layers run over the window from a zero state; the last step's output
    goes through the fully connected head (ReLU, dropout after each layer) and the
    saturated output. Thesis robust NN: 2-layer LSTM, hidden 128, head 2 × 128 ReLU,
    dropout 0.25. Dropout is applied in the head only (the thesis names it there).

    Parameters
    ----------
    cell : {"rnn", "lstm"}
    hidden, layers : int
        Recurrent width and depth.
    head : list of int
        Widths of the fully connected layers after the recurrent ones.
    dropout : float
        Dropout probability after each head layer (training only).
    window : int
        W, steps per input window.
    with_currents : bool
        Whether each step also carries the previous currents (F = 8 instead of 6).
    i_max : float
        Output bound, A (keyword only, no default: ``plant.i_max``).
    """

    def __init__(
        self,
        cell: str,
        hidden: int,
        layers: int,
        head: list[int],
        dropout: float,
        window: int,
        with_currents: bool = False,
        *,
        i_max: float,
    ) -> None:
        super().__init__(n_features=len(feature_names(with_currents)), window=window, i_max=i_max)
        _build_recurrent(self, cell, hidden, layers, head, dropout, with_currents)

    def body(self, z: torch.Tensor) -> torch.Tensor:
        y, _ = self.rnn(z)
        return self.out(self.head(y[:, -1]))

    def spec(self) -> dict[str, Any]:
        return {"kind": self.kind, "mode": self.mode, "hidden": self.hidden, "layers": self.layers,
                "head": self.head_widths, "dropout": self.dropout, "window": self.window,
                "with_currents": self.with_currents, "i_max": float(self.out_scale)}


State = tuple[torch.Tensor, ...]


class StatefulRecurrentNet(PolicyNet):
    """Recurrent network that carries its state across control steps (stateful mode).

    Same layers as :class:`RecurrentNet` (``nn.RNN``/``nn.LSTM``, then the ReLU head with
    dropout, then ``i_max · tanh``), but the recurrence runs over the *whole* trajectory
    from t = 0 instead of over a window from a zero state: the hidden state summarises
    all of the past (what the robust LSTM needs to infer the plant it is on), and every
    step costs one recurrent step in training and in control.

    Parameters
    ----------
    cell : {"rnn", "lstm"}
    hidden, layers : int
        H and L, recurrent width and depth.
    head : list of int
        Widths of the fully connected layers after the recurrent ones.
    dropout : float
        Dropout probability after each head layer (training only).
    with_currents : bool
        Each step also carries the previous currents (F = 8 instead of 6; zero at t = 0).
    i_max : float
        Output bound, A (keyword only, no default: ``plant.i_max``).

    Notes
    -----
    The state is a tuple of tensors of shape (L, B, H): ``(h, c)`` for the LSTM, ``(h,)``
    for the RNN (:data:`STATE_NAMES_OF`); ``None`` means zeros (episode start).
    """

    mode = "stateful"

    def __init__(
        self,
        cell: str,
        hidden: int,
        layers: int,
        head: list[int],
        dropout: float,
        with_currents: bool = False,
        *,
        i_max: float,
    ) -> None:
        # window = 1: each call consumes one new step; the past lives in the carried state.
        super().__init__(n_features=len(feature_names(with_currents)), window=1, i_max=i_max)
        _build_recurrent(self, cell, hidden, layers, head, dropout, with_currents)

    @property
    def state_names(self) -> tuple[str, ...]:
        """``("h", "c")`` (LSTM) or ``("h",)`` (RNN)."""
        return STATE_NAMES_OF[self.kind]

    def initial_state(self, batch: int, device: torch.device | str | None = None) -> State:
        """Zero state for ``batch`` new episodes: tensors (L, B, H) float32."""
        dev = device if device is not None else self.out.weight.device
        return tuple(torch.zeros(self.layers, batch, self.hidden, device=dev) for _ in self.state_names)

    def run(self, seq: torch.Tensor, state: Optional[State] = None) -> tuple[torch.Tensor, State]:
        """Run the recurrence over ``seq`` from ``state``.

        Parameters
        ----------
        seq : Tensor, (B, T, F)
            Raw features of T consecutive steps (rad, rad/s; A for past currents).
        state : tuple of Tensor, each (L, B, H), optional
            State before the first step; ``None``: zeros (trajectory start).

        Returns
        -------
        u : Tensor, (B, T, 2)
            Currents, A, within ±i_max.
        state : tuple of Tensor, each (L, B, H)
            State after the last step (pass it to continue the trajectory).
        """
        z = (seq - self.in_mean) / self.in_std
        if self.kind == "lstm":
            y, (h, c) = self.rnn(z, state)
            new_state: State = (h, c)
        else:
            y, h = self.rnn(z, None if state is None else state[0])
            new_state = (h,)
        return self.out_scale * torch.tanh(self.out(self.head(y))), new_state

    def forward(self, seq: torch.Tensor) -> torch.Tensor:
        """Whole sequences from t = 0: ``(B, T, F)`` raw -> ``(B, T, 2)`` A."""
        return self.run(seq)[0]

    def step(self, x: torch.Tensor, state: Optional[State] = None) -> tuple[torch.Tensor, State]:
        """One control step: ``x (B, F)`` raw and the carried state -> ``u (B, 2)`` A and the new state."""
        u, new_state = self.run(x.unsqueeze(1), state)
        return u[:, 0], new_state

    def step_cell(self) -> nn.Module:
        """The single-step cell for export (TorchScript and ONNX), with a copy of the weights.

        Returns
        -------
        LSTMStepCell or RNNStepCell
            ``(x (B, F), h, c) -> (u (B, 2), h', c')`` (LSTM) or ``(x, h) -> (u, h')``
            (RNN), states (L, B, H), in eval mode.
        """
        cls = LSTMStepCell if self.kind == "lstm" else RNNStepCell
        return cls(self).eval()

    def spec(self) -> dict[str, Any]:
        return {"kind": self.kind, "mode": self.mode, "hidden": self.hidden, "layers": self.layers,
                "head": self.head_widths, "dropout": self.dropout, "with_currents": self.with_currents,
                "i_max": float(self.out_scale)}


def _fused_weights(rnn: nn.Module, layer: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``[W_ih | W_hh]ᵀ`` (in + H, G·H) and ``b_ih + b_hh`` (G·H,) of one layer.

    One matrix product on ``[input, h]`` per layer instead of two products and an add:
    fewer operators per control step, which is what a batch-1 step's latency is made of.
    """
    w = torch.cat([getattr(rnn, f"weight_ih_l{layer}"), getattr(rnn, f"weight_hh_l{layer}")], dim=1)
    b = getattr(rnn, f"bias_ih_l{layer}") + getattr(rnn, f"bias_hh_l{layer}")
    return w.detach().t().contiguous().clone(), b.detach().clone()


class _LSTMLayerStep(nn.Module):
    """One LSTM layer, one step.

    The gate columns are reordered from PyTorch's (i, f, g, o) to (i, f, o, g), so the
    three sigmoid gates are one contiguous block: one split, one sigmoid, one split
    (a batch-1 step's latency is a count of operators, not of flops).
    """

    def __init__(self, rnn: nn.LSTM, layer: int) -> None:
        super().__init__()
        w, b = _fused_weights(rnn, layer)
        hdim = int(rnn.hidden_size)
        order = torch.cat([torch.arange(0, 2 * hdim), torch.arange(3 * hdim, 4 * hdim), torch.arange(2 * hdim, 3 * hdim)])
        self.register_buffer("weight", w[:, order].contiguous())
        self.register_buffer("bias", b[order].contiguous())
        self.hidden = hdim

    def forward(self, inp: torch.Tensor, h: torch.Tensor, c: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        gates = torch.addmm(self.bias, torch.cat([inp, h], dim=1), self.weight)
        sig, g = gates.split([3 * self.hidden, self.hidden], dim=1)
        i, f, o = torch.sigmoid(sig).chunk(3, dim=1)
        c2 = f * c + i * torch.tanh(g)
        return o * torch.tanh(c2), c2


class _RNNLayerStep(nn.Module):
    """One Elman (tanh) RNN layer, one step."""

    def __init__(self, rnn: nn.RNN, layer: int) -> None:
        super().__init__()
        if rnn.nonlinearity != "tanh":
            raise ValueError(f"only tanh RNNs are exported, got {rnn.nonlinearity!r}")
        w, b = _fused_weights(rnn, layer)
        self.register_buffer("weight", w)
        self.register_buffer("bias", b)

    def forward(self, inp: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        return torch.tanh(torch.addmm(self.bias, torch.cat([inp, h], dim=1), self.weight))


class _StepCellBase(nn.Module):
    """Scaling buffers and head shared by the exported single-step cells."""

    def __init__(self, net: StatefulRecurrentNet, layer_cls: type) -> None:
        super().__init__()
        self.register_buffer("in_mean", net.in_mean.detach().clone())
        self.register_buffer("in_std", net.in_std.detach().clone())
        self.register_buffer("out_scale", net.out_scale.detach().clone())
        self.cells = nn.ModuleList([layer_cls(net.rnn, k) for k in range(net.layers)])
        # The head in eval mode has no dropout: keep only the Linear and ReLU layers.
        self.head = nn.Sequential(*[_copy_module(m) for m in net.head if not isinstance(m, nn.Dropout)])
        self.out = _copy_module(net.out)

    def _output(self, top: torch.Tensor) -> torch.Tensor:
        return self.out_scale * torch.tanh(self.out(self.head(top)))


def _copy_module(m: nn.Module) -> nn.Module:
    """A detached deep copy (the export must not share parameters with the training net)."""
    twin = copy.deepcopy(m)
    for p in twin.parameters():
        p.requires_grad_(False)
    return twin


class LSTMStepCell(_StepCellBase):
    """Exported LSTM step: ``(x (B, F), h (L, B, H), c (L, B, H)) -> (u (B, 2), h', c')``.

    ``x`` is in raw units (rad, rad/s; A for past currents), ``u`` in A within ±i_max;
    ``h = c = 0`` at episode start. Same function as :meth:`StatefulRecurrentNet.step`.
    """

    def __init__(self, net: StatefulRecurrentNet) -> None:
        super().__init__(net, _LSTMLayerStep)

    def forward(self, x: torch.Tensor, h: torch.Tensor, c: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        inp = (x - self.in_mean) / self.in_std
        hs: list[torch.Tensor] = []
        cs: list[torch.Tensor] = []
        for k, cell in enumerate(self.cells):
            hk, ck = cell(inp, h[k], c[k])
            hs.append(hk)
            cs.append(ck)
            inp = hk
        return self._output(inp), torch.stack(hs), torch.stack(cs)


class RNNStepCell(_StepCellBase):
    """Exported RNN step: ``(x (B, F), h (L, B, H)) -> (u (B, 2), h')``; ``h = 0`` at start."""

    def __init__(self, net: StatefulRecurrentNet) -> None:
        super().__init__(net, _RNNLayerStep)

    def forward(self, x: torch.Tensor, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        inp = (x - self.in_mean) / self.in_std
        hs: list[torch.Tensor] = []
        for k, cell in enumerate(self.cells):
            inp = cell(inp, h[k])
            hs.append(inp)
        return self._output(inp), torch.stack(hs)


def network_from_spec(spec: Mapping[str, Any]) -> PolicyNet:
    """Build an (untrained) network from :meth:`PolicyNet.spec` data.

    Raises
    ------
    ValueError
        Unknown ``kind``.
    """
    kind = spec.get("kind")
    if kind == "fnn":
        return FNN(list(spec["hidden"]), spec.get("activation", "relu"), int(spec.get("window", 1)),
                   bool(spec.get("with_currents", False)), i_max=float(spec["i_max"]))
    if kind in ("rnn", "lstm"):
        mode = spec.get("mode", "window")  # specs written before stateful mode existed are window models
        if mode == "stateful":
            return StatefulRecurrentNet(kind, int(spec["hidden"]), int(spec["layers"]), list(spec["head"]),
                                        float(spec["dropout"]), bool(spec.get("with_currents", False)),
                                        i_max=float(spec["i_max"]))
        if mode != "window":
            raise ValueError(f"unknown recurrent mode {mode!r} (one of {', '.join(MODES)})")
        return RecurrentNet(kind, int(spec["hidden"]), int(spec["layers"]), list(spec["head"]), float(spec["dropout"]),
                            int(spec["window"]), bool(spec.get("with_currents", False)), i_max=float(spec["i_max"]))
    raise ValueError(f"unknown network kind {kind!r} (one of {', '.join(KINDS)})")


def network_from_config(model_cfg: Any, arch: str, i_max: float, seed: int | None = None) -> PolicyNet:
    """Build the network of ``arch`` from the ``model`` config section.

    Parameters
    ----------
    model_cfg : rwip.config.schema.ModelSection
    arch : {"fnn", "rnn", "lstm"}
        RNN/LSTM: ``model.<arch>.mode`` picks :class:`StatefulRecurrentNet` or the
        window :class:`RecurrentNet`.
    i_max : float
        Output bound, A (``plant.i_max``).
    seed : int, optional
        Seed the weight initialisation (``torch.manual_seed``) for reproducible weights.
    """
    if seed is not None:
        torch.manual_seed(seed)
    if arch == "fnn":
        a = model_cfg.fnn
        return FNN(list(a.hidden), a.activation, a.window, a.with_currents, i_max=i_max)
    if arch in ("rnn", "lstm"):
        a = getattr(model_cfg, arch)
        if getattr(a, "mode", "window") == "stateful":
            return StatefulRecurrentNet(arch, a.hidden, a.layers, list(a.head), a.dropout, a.with_currents, i_max=i_max)
        return RecurrentNet(arch, a.hidden, a.layers, list(a.head), a.dropout, a.window, a.with_currents, i_max=i_max)
    raise ValueError(f"unknown arch {arch!r} (one of {', '.join(KINDS)})")


def torch_file_bytes(save: Callable[[Any], None]) -> bytes:
    """The bytes ``save(buffer)`` writes, for ``torch.save`` / ``torch.jit.save``.

    Both name the zip archive's root folder after the file they write to; written to
    a file with a temporary, process-specific name, a retrain that changed nothing
    would hash differently (and DVC would call everything downstream changed). Through
    a buffer the root is always ``archive``: identical weights give identical files.
    """
    import io

    buf = io.BytesIO()
    save(buf)
    return buf.getvalue()


def canonical_torchscript(data: bytes) -> bytes:
    """A TorchScript archive made independent of the process that wrote it.

    ``torch.jit.save`` writes two things that change from one process to the next
    although the model does not: ``.data/serialization_id`` (random), and the order of
    a module's ``Final`` constants in its generated code (collected in a set, so
    ordered by the string hash, i.e. by ``PYTHONHASHSEED``). The archive is rewritten
    entry by entry in its own order and compression, with the constant declarations of
    every code file sorted, the id replaced by digits of a hash of the other entries
    and fixed timestamps. :func:`rwip.policies.exported.save_policy` loads the result
    back and checks it against the eager network.

    Parameters
    ----------
    data : bytes
        What ``torch.jit.save`` wrote (:func:`torch_file_bytes`).

    Returns
    -------
    bytes
        An equivalent archive, identical for identical models.
    """
    import hashlib
    import io
    import re
    import zipfile

    final = re.compile(rb"^\s+\w+ : Final\[.*$")

    def sort_constants(code: bytes) -> bytes:
        out, run = [], []
        for line in code.split(b"\n") + [None]:
            if line is not None and final.match(line):
                run.append(line)
                continue
            out.extend(sorted(run))
            run = []
            if line is not None:
                out.append(line)
        return b"\n".join(out)

    src = zipfile.ZipFile(io.BytesIO(data))
    entries = []
    for info in src.infolist():
        body = src.read(info)
        if info.filename.endswith(".py") and "/code/" in info.filename:
            body = sort_constants(body)
        entries.append((info, body))
    h = hashlib.sha256()
    for info, body in entries:
        if not info.filename.endswith("/.data/serialization_id"):
            h.update(info.filename.encode() + b"\0" + body)
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w") as dst:
        for info, body in entries:
            if info.filename.endswith("/.data/serialization_id"):
                body = str(int.from_bytes(h.digest(), "big")).encode()[: max(1, len(body))]
            z = zipfile.ZipInfo(info.filename, date_time=(1980, 1, 1, 0, 0, 0))
            z.compress_type = info.compress_type
            z.external_attr = info.external_attr
            dst.writestr(z, body)
    return out.getvalue()
