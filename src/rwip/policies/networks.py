"""The imitation networks (§4.2.2-4.2.3): FNN, RNN and LSTM on a window of inputs.

Every network has the same calling convention, which is also the export contract
(TorchScript and ONNX)::

    u = net(window)     # window: (B, W, F) float32, raw units  ->  u: (B, 2) A

``window[:, -1]`` is the newest step. A step's features are the state
``[θ1, θ2, θ̇1, θ̇2, φ̇1, φ̇2]`` (rad, rad/s) and, when ``with_currents`` is set, the
currents ``[i1, i2]`` (A) applied on the interval *before* that state (zero before the
first step). The FNN sees one step (W = 1).

The scaling lives inside the module as buffers, so a saved or exported network takes
raw units: ``in_mean``/``in_std`` (F,) standardise the features, and the output is
``out_scale · tanh(z)`` with ``out_scale = i_max``. We saturate with ``tanh`` rather
than a clamp: the OCP currents sit on ±i_max over long stretches (bang-bang arcs), and
a clamp has zero gradient beyond the limit, so an output that overshoots a target just
inside the limit would never be pulled back; ``tanh`` keeps a gradient everywhere and
makes the bound part of the trained function (no train/deploy difference).
"""

from __future__ import annotations

from typing import Any, Mapping

import torch
from torch import nn

from rwip.plant.model import INPUT_NAMES, STATE_NAMES

KINDS = ("fnn", "rnn", "lstm")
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


class FNN(PolicyNet):
    """Feedforward network on the current state (thesis nominal NN: 3 × 128 ReLU).

    Parameters
    ----------
    hidden : list of int
        Widths of the hidden layers.
    activation : {"relu", "tanh", "elu"}
    i_max : float
        Output bound, A.
    """

    kind = "fnn"

    def __init__(self, hidden: list[int], activation: str = "relu", i_max: float = 3.0) -> None:
        super().__init__(n_features=len(STATE_NAMES), window=1, i_max=i_max)
        self.hidden = [int(h) for h in hidden]
        self.activation = activation
        self.with_currents = False
        self.mlp, width = _mlp(self.n_features * self.window, self.hidden, activation, 0.0)
        self.out = nn.Linear(width, 2)

    def body(self, z: torch.Tensor) -> torch.Tensor:
        return self.out(self.mlp(z.reshape(z.shape[0], -1)))

    def spec(self) -> dict[str, Any]:
        return {"kind": self.kind, "hidden": self.hidden, "activation": self.activation,
                "i_max": float(self.out_scale)}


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
        Output bound, A.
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
        i_max: float = 3.0,
    ) -> None:
        super().__init__(n_features=len(feature_names(with_currents)), window=window, i_max=i_max)
        if cell not in ("rnn", "lstm"):
            raise ValueError(f"cell must be 'rnn' or 'lstm', got {cell!r}")
        self.kind = cell
        self.with_currents = bool(with_currents)
        self.hidden, self.layers, self.head_widths, self.dropout = int(hidden), int(layers), [int(h) for h in head], float(dropout)
        rnn_cls = nn.LSTM if cell == "lstm" else nn.RNN
        self.rnn = rnn_cls(self.n_features, self.hidden, self.layers, batch_first=True)
        self.head, width = _mlp(self.hidden, self.head_widths, "relu", self.dropout)
        self.out = nn.Linear(width, 2)

    def body(self, z: torch.Tensor) -> torch.Tensor:
        y, _ = self.rnn(z)
        return self.out(self.head(y[:, -1]))

    def spec(self) -> dict[str, Any]:
        return {"kind": self.kind, "hidden": self.hidden, "layers": self.layers, "head": self.head_widths,
                "dropout": self.dropout, "window": self.window, "with_currents": self.with_currents,
                "i_max": float(self.out_scale)}


def network_from_spec(spec: Mapping[str, Any]) -> PolicyNet:
    """Build an (untrained) network from :meth:`PolicyNet.spec` data.

    Raises
    ------
    ValueError
        Unknown ``kind``.
    """
    kind = spec.get("kind")
    if kind == "fnn":
        return FNN(list(spec["hidden"]), spec.get("activation", "relu"), float(spec["i_max"]))
    if kind in ("rnn", "lstm"):
        return RecurrentNet(kind, int(spec["hidden"]), int(spec["layers"]), list(spec["head"]), float(spec["dropout"]),
                            int(spec["window"]), bool(spec.get("with_currents", False)), float(spec["i_max"]))
    raise ValueError(f"unknown network kind {kind!r} (one of {', '.join(KINDS)})")


def network_from_config(model_cfg: Any, arch: str, i_max: float, seed: int | None = None) -> PolicyNet:
    """Build the network of ``arch`` from the ``model`` config section.

    Parameters
    ----------
    model_cfg : rwip.config.schema.ModelSection
    arch : {"fnn", "rnn", "lstm"}
    i_max : float
        Output bound, A (``plant.i_max``).
    seed : int, optional
        Seed the weight initialisation (``torch.manual_seed``) for reproducible weights.
    """
    if seed is not None:
        torch.manual_seed(seed)
    if arch == "fnn":
        return FNN(list(model_cfg.fnn.hidden), model_cfg.fnn.activation, i_max)
    if arch in ("rnn", "lstm"):
        a = getattr(model_cfg, arch)
        return RecurrentNet(arch, a.hidden, a.layers, list(a.head), a.dropout, a.window, a.with_currents, i_max)
    raise ValueError(f"unknown arch {arch!r} (one of {', '.join(KINDS)})")
