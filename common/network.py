"""The Q-network and model files.

`QNetwork` is the paper's fully connected network: the arena observation in, one dense layer + ReLU
per hidden width, a dropout layer (when ``dropout > 0``), and one Q-value per action (7) out.
With ``dueling`` (`network.dueling`, Wang et al. 2016) the last layer is two streams instead, a value
V(s) (one output) and advantages A(s, a) (one per action), combined as Q = V + A - mean_a A: the
mean pins V to the average Q, so the split is identifiable. A plain network's state-dict names are
unchanged (``layers.*``); a dueling one has ``layers.*`` (the hidden stack) plus ``value.*`` and
``advantage.*``.

Model files are ``torch.save({"state_dict": ..., "metadata": {...}})`` holding only tensors and plain
Python values, so they load with ``torch.load(weights_only=True)`` (no pickled code is ever run). The
metadata says how to rebuild the network (observation layout, widths, dropout, dueling, actions) plus
whatever the caller adds (stage, config, step counters); a file without ``dueling`` (every model
written before it existed) holds a plain network.
"""

from __future__ import annotations

import io
import pickle
import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from common.arena.actions import NUM_ACTIONS
from common.arena.observation import ObservationLayout
from common.config import NetworkConfig

MODEL_FORMAT = 1  # bumped when the file layout changes


class QNetwork(nn.Module):
    """obs (N, obs_size) float32 -> Q-values (N, num_actions)."""

    def __init__(self, obs_size: int, num_actions: int = NUM_ACTIONS, hidden: Sequence[int] = (64, 64),
                 dropout: float = 0.0, dueling: bool = False):
        super().__init__()
        if obs_size < 1 or num_actions < 1 or any(int(h) < 1 for h in hidden):
            raise ValueError(f"invalid network: obs_size={obs_size}, num_actions={num_actions}, hidden={list(hidden)}")
        if not 0.0 <= dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {dropout}")
        self.obs_size = int(obs_size)
        self.num_actions = int(num_actions)
        self.hidden = [int(h) for h in hidden]
        self.dropout = float(dropout)
        self.dueling = bool(dueling)
        layers: list[nn.Module] = []
        width = self.obs_size
        for h in self.hidden:
            layers += [nn.Linear(width, h), nn.ReLU()]
            width = h
        if self.dropout > 0:
            layers.append(nn.Dropout(self.dropout))
        if not self.dueling:
            layers.append(nn.Linear(width, self.num_actions))
        self.layers = nn.Sequential(*layers)
        if self.dueling:
            self.value = nn.Linear(width, 1)
            self.advantage = nn.Linear(width, self.num_actions)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        if not self.dueling:
            return self.layers(obs)
        features = self.layers(obs)
        advantage = self.advantage(features)
        return self.value(features) + advantage - advantage.mean(dim=1, keepdim=True)

    def input_weights(self) -> list[str]:
        """The state-dict names of the weights that read the observation (what `widen_inputs` widens)."""
        if self.hidden or not self.dueling:
            return ["layers.0.weight"]
        return ["value.weight", "advantage.weight"]


def widen_inputs(net: QNetwork, obs_size: int) -> QNetwork:
    """A copy of `net` taking `obs_size` >= net.obs_size inputs: the first net.obs_size inputs keep their
    weights, the appended ones start at zero, so the copy computes exactly what `net` did.

    Starts a semantic agent (the layout appends human/robot inputs) from a static or dynamic one.
    """
    if obs_size < net.obs_size:
        raise ValueError(f"cannot narrow a network from {net.obs_size} to {obs_size} inputs")
    wide = QNetwork(obs_size, net.num_actions, net.hidden, net.dropout, net.dueling)
    state = net.state_dict()
    for first in net.input_weights():
        weight = torch.zeros(state[first].shape[0], obs_size, dtype=state[first].dtype)
        weight[:, : net.obs_size] = state[first]
        state[first] = weight
    wide.load_state_dict(state)
    return wide


def build_q_network(layout: ObservationLayout, network_cfg: NetworkConfig) -> QNetwork:
    """The network for an observation layout, with the configured widths, dropout and heads."""
    return QNetwork(layout.size, NUM_ACTIONS, network_cfg.hidden, network_cfg.dropout, network_cfg.dueling)


def state_to_arrays(module: nn.Module) -> dict[str, np.ndarray]:
    """The module's state dict as float32 numpy arrays (copies, on the CPU), ready for `wire.Weights`."""
    return {name: t.detach().to("cpu", torch.float32).numpy().copy() for name, t in module.state_dict().items()}


def arrays_to_state(arrays: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
    """numpy arrays (possibly read-only wire views) -> a state dict of float32 tensors (copies)."""
    return {name: torch.from_numpy(np.array(a, dtype=np.float32, copy=True)) for name, a in arrays.items()}


def check_state_arrays(net: nn.Module, arrays: dict[str, Any]) -> None:
    """Raise ValueError unless ``arrays`` has exactly the network's names and shapes, all finite."""
    expected = {name: tuple(t.shape) for name, t in net.state_dict().items()}
    if not isinstance(arrays, dict):
        raise ValueError(f"weights must be a dict of arrays, got {type(arrays).__name__}")
    missing = sorted(set(expected) - set(arrays))
    extra = sorted(str(k) for k in set(arrays) - set(expected))
    if missing or extra:
        raise ValueError(f"weights do not fit the network: missing {missing}, unexpected {extra}")
    for name, shape in expected.items():
        a = arrays[name]
        got = tuple(a.shape) if hasattr(a, "shape") else None
        if got != shape:
            raise ValueError(f"weights {name} has shape {got}, the network needs {shape}")
        finite = bool(torch.isfinite(a).all()) if isinstance(a, torch.Tensor) else bool(np.isfinite(a).all())
        if not finite:
            raise ValueError(f"weights {name} contains NaN or infinity")


def _plain(value: Any, where: str) -> Any:
    """Check that metadata holds only what torch.load(weights_only=True) accepts."""
    if value is None or isinstance(value, (str, bool, int, float)):
        return value
    if isinstance(value, (list, tuple)):
        return [_plain(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, dict):
        return {str(k): _plain(v, f"{where}.{k}") for k, v in value.items()}
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, torch.Tensor):
        return value.detach().cpu()
    raise TypeError(f"model metadata {where} is a {type(value).__name__}; only str/int/float/bool/list/dict/tensor")


def save_model(path: str | Path, net: QNetwork, metadata: dict) -> None:
    """Write a model file (atomically: a temporary file renamed into place).

    ``metadata`` should carry at least ``layout`` (ObservationLayout.to_dict() or an ObservationLayout);
    the network's own hidden/dropout/dueling/num_actions/obs_size are added.
    """
    meta = dict(metadata)
    layout = meta.get("layout")
    if isinstance(layout, ObservationLayout):
        layout = layout.to_dict()
    if not isinstance(layout, dict):
        raise ValueError("save_model needs metadata['layout'] (the ObservationLayout the network was trained with)")
    if ObservationLayout.from_dict(layout).size != net.obs_size:
        raise ValueError(f"layout {layout.get('name')} has size {layout.get('size')}, the network takes {net.obs_size}")
    meta.update(layout=layout, hidden=net.hidden, dropout=net.dropout, dueling=net.dueling, num_actions=net.num_actions,
                obs_size=net.obs_size, format=MODEL_FORMAT)
    payload = {"state_dict": {k: v.detach().cpu().clone() for k, v in net.state_dict().items()},
               "metadata": _plain(meta, "metadata")}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    data = io.BytesIO()  # in memory first: torch's file writer reports a full disk as a RuntimeError
    torch.save(payload, data)
    try:
        tmp.write_bytes(data.getbuffer())
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)


def load_model(path: str | Path, expected_layout: ObservationLayout | None = None) -> tuple[QNetwork, dict]:
    """Load a model file with ``weights_only=True``; returns (network in eval mode, metadata).

    Raises ValueError when the file is not a model, or its layout differs from ``expected_layout``.
    """
    if Path(path).is_file() and not zipfile.is_zipfile(path):
        raise ValueError(f"{path} is not a model file (torch.save writes a zip archive, this file is not one)")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise
    except pickle.UnpicklingError:  # torch's message suggests weights_only=False: never for a file from elsewhere
        raise ValueError(f"{path} is not an arenaz model: it holds more than tensors and plain data") from None
    except Exception as e:
        raise ValueError(f"{path} is not a loadable arenaz model: {e}") from None
    if not isinstance(payload, dict) or not isinstance(payload.get("metadata"), dict) \
            or not isinstance(payload.get("state_dict"), dict):
        raise ValueError(f"{path} is not an arenaz model (expected state_dict and metadata)")
    meta = payload["metadata"]
    try:
        layout = ObservationLayout.from_dict(meta["layout"])
        dueling = meta.get("dueling", False)  # absent in every model written before dueling heads existed
        if not isinstance(dueling, bool):
            raise ValueError(f"dueling must be true or false, got {dueling!r}")
        net = QNetwork(layout.size, int(meta["num_actions"]), [int(h) for h in meta["hidden"]], float(meta["dropout"]),
                       dueling)
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{path}: incomplete model metadata ({e})") from None
    if expected_layout is not None and layout != expected_layout:
        raise ValueError(
            f"{path} was trained with observation layout {layout.name} (size {layout.size}), "
            f"but {expected_layout.name} (size {expected_layout.size}) is expected"
        )
    check_state_arrays(net, payload["state_dict"])
    net.load_state_dict(payload["state_dict"])
    net.eval()
    return net, meta
