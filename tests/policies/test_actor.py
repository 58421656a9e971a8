"""The paper's actor: configuration, structure and TorchRL plumbing."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from daim_torchrl import keys
from daim_torchrl.policies import ActorConfig, layer_dims, layer_keys, make_actor


@pytest.mark.parametrize("field", ["obs_dim", "action_dim", "hidden_dim", "num_hidden_layers"])
@pytest.mark.parametrize("value", [0, -3, 2.5, True, "8"])
def test_config_rejects_bad_values_naming_the_field(field, value):
    kwargs = {"obs_dim": 16, field: value}
    with pytest.raises(ValueError, match=rf"^ActorConfig\.{field}: must be an integer >= 1, got "):
        ActorConfig(**kwargs)


def test_config_defaults_are_the_papers_shape():
    cfg = ActorConfig(obs_dim=24)
    assert (cfg.action_dim, cfg.num_hidden_layers, cfg.hidden_dim) == (3, 3, 64)


@pytest.mark.parametrize("cfg", [ActorConfig(16), ActorConfig(24, hidden_dim=8, num_hidden_layers=1)])
def test_actor_is_linear_relu_stack_with_tanh_output(cfg):
    actor = make_actor(cfg)
    net = actor.module
    assert type(net) is torch.nn.Sequential
    linears = [m for m in net if isinstance(m, torch.nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linears] == layer_dims(cfg)
    assert len(linears) == cfg.num_hidden_layers + 1
    activations = [type(m) for m in net if not isinstance(m, torch.nn.Linear)]
    assert activations == [torch.nn.ReLU] * cfg.num_hidden_layers + [torch.nn.Tanh]
    assert actor.in_keys == [keys.OBSERVATION]
    assert actor.out_keys == [keys.ACTION]


def test_layer_keys_follow_from_module_order():
    cfg = ActorConfig(16, num_hidden_layers=2)
    got = list(TensorDict.from_module(make_actor(cfg)).keys(include_nested=True, leaves_only=True))
    assert got == [key for pair in layer_keys(cfg) for key in pair]


def test_actor_maps_observation_to_bounded_action():
    actor = make_actor(ActorConfig(24))
    td = TensorDict({keys.OBSERVATION: 10 * torch.randn(4, 12, 24)}, batch_size=[4])
    action = actor(td)[keys.ACTION]
    assert action.shape == (4, 12, 3)
    assert action.abs().max() <= 1.0
