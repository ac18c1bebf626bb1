"""Dueling heads (network.dueling): Q = V + A - mean(A) on a hand-set network, model files that say
which network they hold, and the shipped plain models loading and acting exactly as before."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from common.arena.observation import layout_for
from common.config import NetworkConfig
from common.network import QNetwork, build_q_network, load_model, save_model, widen_inputs
from common.policy import Policy

MODELS = Path(__file__).resolve().parents[2] / "models"
STATIC = layout_for("static")


def hand_set_dueling() -> QNetwork:
    """2 inputs (a, b), no hidden layer: V = a, A = (a, b, 0), so Q = a + (a, b, 0) - (a + b) / 3."""
    net = QNetwork(2, num_actions=3, hidden=[], dueling=True)
    state = {"value.weight": torch.tensor([[1.0, 0.0]]), "value.bias": torch.zeros(1),
             "advantage.weight": torch.tensor([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]]), "advantage.bias": torch.zeros(3)}
    net.load_state_dict(state)
    return net


def test_dueling_q_is_value_plus_centred_advantage():
    net = hand_set_dueling()
    obs = torch.tensor([[3.0, 6.0], [-1.0, 2.0]])
    q = net(obs)
    a, b = obs[:, 0:1], obs[:, 1:2]
    expected = a + torch.cat([a, b, torch.zeros_like(a)], dim=1) - (a + b) / 3
    torch.testing.assert_close(q, expected)
    torch.testing.assert_close(q.mean(dim=1), obs[:, 0])  # the mean of Q is V: the centring pins it


def test_dueling_network_has_both_streams_after_the_hidden_stack():
    net = build_q_network(STATIC, NetworkConfig(hidden=[16, 8], dueling=True))
    assert [type(m).__name__ for m in net.layers] == ["Linear", "ReLU", "Linear", "ReLU"]
    assert (net.value.in_features, net.value.out_features) == (8, 1)
    assert (net.advantage.in_features, net.advantage.out_features) == (8, 7)
    assert net(torch.zeros(4, STATIC.size)).shape == (4, 7)
    plain = build_q_network(STATIC, NetworkConfig(hidden=[16, 8]))
    assert not plain.dueling and not hasattr(plain, "value")


def test_dueling_model_file_round_trip(tmp_path):
    torch.manual_seed(0)
    net = build_q_network(STATIC, NetworkConfig(hidden=[16], dueling=True))
    save_model(tmp_path / "m.pt", net, {"layout": STATIC})
    loaded, meta = load_model(tmp_path / "m.pt")
    assert loaded.dueling and meta["dueling"] is True
    obs = torch.rand(5, STATIC.size)
    torch.testing.assert_close(loaded(obs), net.eval()(obs))
    policy = Policy.from_model_file(tmp_path / "m.pt")
    assert policy.network_cfg.dueling
    np.testing.assert_array_equal(policy.greedy(obs.numpy()), net(obs).argmax(dim=1).numpy())


def test_dueling_flag_in_metadata_must_be_a_bool(tmp_path):
    net = build_q_network(STATIC, NetworkConfig(hidden=[8]))
    save_model(tmp_path / "m.pt", net, {"layout": STATIC})
    payload = torch.load(tmp_path / "m.pt", weights_only=True)
    payload["metadata"]["dueling"] = "yes"
    torch.save(payload, tmp_path / "bad.pt")
    with pytest.raises(ValueError, match="dueling"):
        load_model(tmp_path / "bad.pt")


@pytest.mark.parametrize("name", ["static", "dynamic", "semantic"])
def test_shipped_models_load_as_plain_networks_and_act_as_before(name):
    """The files in models/ predate dueling heads (no `dueling` in their metadata): they load as the plain
    network, whose Q-values are exactly the stored layers applied by hand."""
    path = MODELS / f"{name}.pt"
    payload = torch.load(path, map_location="cpu", weights_only=True)
    assert "dueling" not in payload["metadata"]
    policy = Policy.from_model_file(path)
    assert not policy.net.dueling and not policy.network_cfg.dueling
    state = payload["state_dict"]
    obs = torch.from_numpy(np.random.default_rng(0).random((32, policy.layout.size), dtype=np.float32))
    x = obs
    names = sorted({k.rsplit(".", 1)[0] for k in state}, key=lambda k: int(k.split(".")[1]))
    for i, layer in enumerate(names):  # Linear, ReLU, Linear, ..., Linear (the plain network)
        x = torch.nn.functional.linear(x, state[f"{layer}.weight"], state[f"{layer}.bias"])
        if i < len(names) - 1:
            x = torch.relu(x)
    np.testing.assert_array_equal(policy.q_values(obs.numpy()), x.numpy())
    np.testing.assert_array_equal(policy.greedy(obs.numpy()), x.argmax(dim=1).numpy())


def test_widened_dueling_network_computes_what_the_narrow_one_did():
    torch.manual_seed(1)
    for hidden in ([8], []):
        narrow = QNetwork(4, hidden=hidden, dueling=True).eval()
        wide = widen_inputs(narrow, 6).eval()
        obs = torch.rand(3, 4)
        torch.testing.assert_close(wide(torch.cat([obs, torch.rand(3, 2)], dim=1)), narrow(obs))
