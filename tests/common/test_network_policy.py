"""QNetwork, model files (weights_only), Policy acting and weights updates, exploration schedules."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from common.arena.observation import layout_for
from common.config import NetworkConfig
from common.network import QNetwork, arrays_to_state, build_q_network, load_model, save_model, state_to_arrays
from common.policy import Policy, apex_epsilons, linear_epsilon
from common.wire import Weights, decode, encode

STATIC = layout_for("static")
SEMANTIC = layout_for("semantic")


def test_network_shape_and_dropout_layer():
    net = build_q_network(SEMANTIC, NetworkConfig(hidden=[64, 32], dropout=0.2))
    assert net(torch.zeros(5, SEMANTIC.size)).shape == (5, 7)
    kinds = [type(m).__name__ for m in net.layers]
    assert kinds == ["Linear", "ReLU", "Linear", "ReLU", "Dropout", "Linear"]
    assert "Dropout" not in [type(m).__name__ for m in QNetwork(10, hidden=[8]).layers]
    with pytest.raises(ValueError):
        QNetwork(10, dropout=1.0)


def test_save_and_load_with_weights_only(tmp_path):
    net = build_q_network(STATIC, NetworkConfig(hidden=[32], dropout=0.1))
    path = tmp_path / "model.pt"
    save_model(path, net, {"layout": STATIC, "stage": "static", "weights_version": 12,
                           "config": {"learner": {"seed": 0, "device": "cpu"}, "arena": {"semantic_observation": None}},
                           "env_steps": np.int64(5000)})
    payload = torch.load(path, weights_only=True)  # plain tensors and values only
    assert payload["metadata"]["layout"]["name"] == STATIC.name
    loaded, meta = load_model(path, expected_layout=STATIC)
    assert meta["stage"] == "static" and meta["hidden"] == [32] and meta["dropout"] == 0.1 and meta["env_steps"] == 5000
    assert not loaded.training
    obs = torch.rand(4, STATIC.size)
    net.eval()
    assert torch.equal(net(obs), loaded(obs))
    policy = Policy.from_model_file(path, STATIC)
    assert policy.version == 12
    assert np.array_equal(policy.q_values(obs.numpy()), net(obs).detach().numpy())


def test_layout_mismatch_names_both_layouts(tmp_path):
    path = tmp_path / "model.pt"
    save_model(path, build_q_network(STATIC, NetworkConfig(hidden=[8])), {"layout": STATIC.to_dict()})
    with pytest.raises(ValueError) as e:
        load_model(path, expected_layout=SEMANTIC)
    assert STATIC.name in str(e.value) and SEMANTIC.name in str(e.value)
    with pytest.raises(ValueError):
        save_model(tmp_path / "x.pt", build_q_network(STATIC, NetworkConfig(hidden=[8])), {"layout": SEMANTIC})


def test_load_rejects_non_models(tmp_path):
    path = tmp_path / "junk.pt"
    torch.save({"something": torch.zeros(2)}, path)
    with pytest.raises(ValueError):
        load_model(path)
    (tmp_path / "text.pt").write_text("not a model")
    with pytest.raises(ValueError):
        load_model(tmp_path / "text.pt")


def test_epsilon_zero_is_greedy_argmax():
    policy = Policy(STATIC, NetworkConfig(hidden=[16]))
    obs = np.random.default_rng(0).random((50, STATIC.size), dtype=np.float32)
    actions = policy.act(obs, 0.0, np.random.default_rng(1))
    assert actions.dtype == np.int64 and actions.shape == (50,)
    assert np.array_equal(actions, policy.q_values(obs).argmax(axis=1))
    assert np.array_equal(actions, policy.greedy(obs))


def test_epsilon_one_is_uniform_and_per_env_epsilon():
    policy = Policy(STATIC, NetworkConfig(hidden=[16]))
    obs = np.zeros((7000, STATIC.size), dtype=np.float32)  # identical obs: greedy would pick one action
    counts = np.bincount(policy.act(obs, 1.0, np.random.default_rng(2)), minlength=7)
    assert counts.min() > 800 and counts.max() < 1200  # 1000 expected per action
    eps = np.where(np.arange(7000) < 3500, 0.0, 1.0)
    actions = policy.act(obs, eps, np.random.default_rng(3))
    greedy = policy.greedy(obs[:1])[0]
    assert np.all(actions[:3500] == greedy)
    assert len(np.unique(actions[3500:])) == 7


def test_load_weights_round_trip_over_the_wire_and_rejects_bad_shapes():
    source = build_q_network(STATIC, NetworkConfig(hidden=[16]))
    arrays = state_to_arrays(source)
    msg = decode(encode(Weights(3, 0.1, 100, STATIC.name, [16], arrays), "r"), Weights, "r")
    policy = Policy(STATIC, NetworkConfig(hidden=[16]))
    assert policy.version == -1
    policy.load_weights(msg.state, msg.version)  # read-only wire views are fine
    assert policy.version == 3
    obs = np.random.default_rng(0).random((3, STATIC.size), dtype=np.float32)
    with torch.inference_mode():
        expected = source.eval()(torch.from_numpy(obs)).numpy()
    np.testing.assert_allclose(policy.q_values(obs), expected, rtol=1e-6)

    before = policy.q_values(obs)
    wrong_shape = dict(arrays, **{"layers.0.weight": np.zeros((16, STATIC.size + 1), np.float32)})
    missing = {k: v for k, v in arrays.items() if k != "layers.0.bias"}
    extra = dict(arrays, bogus=np.zeros(1, np.float32))
    nonfinite = dict(arrays, **{"layers.0.bias": np.full(16, np.nan, np.float32)})
    for bad in (wrong_shape, missing, extra, nonfinite):
        with pytest.raises(ValueError):
            policy.load_weights(bad, 4)
    assert policy.version == 3 and np.array_equal(policy.q_values(obs), before)  # unchanged
    assert set(arrays_to_state(arrays)) == set(arrays)


def test_q_values_reject_wrong_observation_size():
    policy = Policy(STATIC, NetworkConfig(hidden=[8]))
    with pytest.raises(ValueError, match=str(STATIC.size)):
        policy.q_values(np.zeros((2, SEMANTIC.size), np.float32))


def test_apex_and_linear_epsilon():
    eps = apex_epsilons(8)
    assert eps[0] == pytest.approx(0.4) and eps[-1] == pytest.approx(0.4**8)
    assert np.all(np.diff(eps) < 0)
    assert apex_epsilons(1).tolist() == [0.4]
    assert apex_epsilons(3, alpha=2.0, base=0.5).tolist() == pytest.approx([0.5, 0.25, 0.125])
    assert linear_epsilon(0, 1.0, 0.05, 100_000) == 1.0
    assert linear_epsilon(50_000, 1.0, 0.05, 100_000) == pytest.approx(0.525)
    assert linear_epsilon(10**7, 1.0, 0.05, 100_000) == pytest.approx(0.05)
    assert linear_epsilon(5, 1.0, 0.05, 0) == 0.05


def test_widened_network_computes_what_the_narrow_one_did_and_ignores_new_inputs_at_first():
    import torch

    from common.network import QNetwork, widen_inputs

    torch.manual_seed(1)
    narrow = QNetwork(362, hidden=[16, 16])
    wide = widen_inputs(narrow, 366)
    obs = torch.randn(5, 366)
    assert wide.obs_size == 366
    assert torch.allclose(wide(obs), narrow(obs[:, :362]))
    with pytest.raises(ValueError):
        widen_inputs(wide, 362)
