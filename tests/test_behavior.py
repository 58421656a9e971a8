"""The learned behavior space (issue 4): the trajectory autoencoder separates behaviors, and its contract.

The must-show: rovers scripted to head for ore A and rovers scripted to head for ore B (two ores placed far apart
by reset overrides in cooperative mining) land in separated clusters of the 2-D behavior space, measured on
*held-out* episodes from another env seed. Two statistics, both with a 95% bar:

* the 1-nearest-neighbour classifier (training descriptors as references) labels >= 95% of held-out episodes
  correctly;
* d', the distance between the two held-out centroids divided by the pooled standard deviation of the
  descriptors projected on the line through the centroids, is >= K = 2 * 1.645 = 3.29. Were the projections
  Gaussian, the midpoint threshold would misclassify Phi(-d'/2) of each cluster, so d' >= 3.29 means <= 5%
  errors: the same 95% bar as the classifier. The spread is measured along the centroid axis because the other
  latent axis also encodes nuisance variation within a behavior (spawn points, observation radii, ore jitter),
  which does not bring the clusters closer.

Both statistics can fail, as two controls show: two random halves of *one* behavior get d' < 1 and chance-level
1-NN accuracy, and the untrained encoder (random initial weights, same standardisation) does not reach the bars.
"""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict

from daim_torchrl import behavior, keys
from daim_torchrl.behavior import BehaviorConfig, BehaviorSpace
from daim_torchrl.buffers import EpisodeStore
from daim_torchrl.envs import make_env

T = 50
OBS_DIM = 16  # cooperative mining
ACTION_DIM = 3
ROVER = 0
#: Bar of both separation statistics (module docstring): d' >= 2 * z_0.95.
K_DPRIME = 2 * 1.645
MIN_ACCURACY = 0.95


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    """The fits here are small: one intra-op thread avoids oversubscribing shared CI cores (restored after)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


# ---------------------------------------------------------------------- scripted data
def scripted_trajectories(rows_per_behavior: int, seed: int, noise: float = 0.1) -> TensorDict:
    """Trajectories in the layout of ``evaluate_teams`` (B, team_size, T) of two scripted behaviors.

    Cooperative mining with two ores, A 35 units left and B 35 units right of the world centre (+-5 jitter per
    row). In the first ``rows_per_behavior`` rows every agent heads straight for ore A at full speed, in the
    others for ore B, with Gaussian action noise ``noise`` and always firing. ``("agents", "policy_id")`` holds
    the behavior label (0: ore A, 1: ore B).
    """
    B = 2 * rows_per_behavior
    env = make_env("cooperative_mining", num_envs=B, seed=seed, ore_counts=(2,))
    gen = torch.Generator().manual_seed(seed)
    c = env.config.world_size / 2
    ores = (
        torch.tensor([[c - 35.0, c], [c + 35.0, c]]).expand(B, 2, 2)
        + (torch.rand(B, 2, 2, generator=gen) - 0.5) * 10
    )
    label = torch.arange(B) // rows_per_behavior
    goal = ores[torch.arange(B), label].unsqueeze(1)  # (B, 1, 2)
    td = env.reset(TensorDict({keys.ORES: TensorDict({"position": ores}, batch_size=[B, 2])}, batch_size=[B]))
    obs, act, nxt_obs = [], [], []
    for _ in range(T):
        delta = goal - td.get(keys.AGENT_POSITION)
        move = delta / torch.linalg.vector_norm(delta, dim=-1, keepdim=True).clamp(min=env.config.max_speed)
        move = move + noise * torch.randn(move.shape, generator=gen)
        action = torch.cat([move, torch.ones_like(move[..., :1])], -1).clamp(-1, 1)
        obs.append(td.get(keys.OBSERVATION))
        act.append(action)
        td.set(keys.ACTION, action)
        td = env.step(td).get(keys.NEXT)
        nxt_obs.append(td.get(keys.OBSERVATION))
    S = env.team_size
    return TensorDict(
        {
            keys.OBSERVATION: torch.stack(obs, 2),
            keys.ACTION: torch.stack(act, 2),
            keys.NEXT_OBSERVATION: torch.stack(nxt_obs, 2),
            keys.VALID: torch.ones(B, S, T, dtype=torch.bool),
            keys.AGENT_CLASS: env.state["class"].unsqueeze(-1).expand(B, S, T),
            keys.POLICY_ID: label.view(B, 1, 1).expand(B, S, T),
        },
        batch_size=[B, S, T],
    )


def rover_episodes(trajectories: TensorDict) -> tuple[TensorDict, torch.Tensor]:
    """The rovers' episodes (n, T) through the real pipeline (:class:`EpisodeStore`), and their labels (n,)."""
    store = EpisodeStore(3)
    store.extend(trajectories)
    episodes = store.episodes(ROVER)
    # One tag per episode; the store may broadcast it over time, (n,) or (n, T).
    label = episodes.get(keys.POLICY_UID).reshape(episodes.batch_size[0], -1)[:, 0]
    return episodes, label


def synthetic_episodes(n: int, seed: int = 0, valid_steps: int = T) -> TensorDict:
    gen = torch.Generator().manual_seed(seed)
    valid = torch.zeros(n, T, dtype=torch.bool)
    valid[:, :valid_steps] = True
    return TensorDict(
        {
            keys.OBSERVATION: torch.rand(n, T, OBS_DIM, generator=gen),
            keys.ACTION: torch.rand(n, T, ACTION_DIM, generator=gen) * 2 - 1,
            keys.NEXT_OBSERVATION: torch.rand(n, T, OBS_DIM, generator=gen),
            keys.VALID: valid,
        },
        batch_size=[n, T],
    )


#: Small and quick: for the contract tests, where separation is not the point.
SMALL = BehaviorConfig(hidden_dim=16, epochs=3, batch_size=32)


def small_space(seed: int = 0, **overrides) -> BehaviorSpace:
    cfg = BehaviorConfig(**{**SMALL.__dict__, **overrides})
    return BehaviorSpace(OBS_DIM, ACTION_DIM, T, cfg, seed=seed)


# ---------------------------------------------------------------------- separation statistics
def dprime(z: torch.Tensor, y: torch.Tensor) -> float:
    """Centroid distance over the pooled std of the projections on the centroid axis (module docstring)."""
    c0, c1 = z[y == 0].mean(0), z[y == 1].mean(0)
    axis = (c1 - c0) / torch.linalg.vector_norm(c1 - c0)
    p = z @ axis
    pooled = torch.sqrt(0.5 * (p[y == 0].var() + p[y == 1].var()))
    return float((p[y == 1].mean() - p[y == 0].mean()) / pooled)


def one_nn_accuracy(z_ref, y_ref, z, y) -> float:
    return float((y_ref[torch.cdist(z, z_ref).argmin(1)] == y).float().mean())


@pytest.fixture(scope="module")
def behaviors():
    """Training episodes (env seed 0) and held-out episodes (env seed 1): 256 rover episodes per behavior each."""
    train, y_train = rover_episodes(scripted_trajectories(64, seed=0))
    test, y_test = rover_episodes(scripted_trajectories(64, seed=1))
    return train, y_train, test, y_test


@pytest.fixture(scope="module")
def fitted(behaviors):
    """The default configuration (latent_dim 2), fitted on the training episodes."""
    train = behaviors[0]
    space = BehaviorSpace(OBS_DIM, ACTION_DIM, T, BehaviorConfig(), seed=0)
    info = space.fit(train)
    return space, info


# ---------------------------------------------------------------------- must show: separation
def test_scripted_data_has_both_behaviors(behaviors):
    for y in (behaviors[1], behaviors[3]):
        assert int((y == 0).sum()) == int((y == 1).sum()) == 256


def test_autoencoder_separates_behaviors_on_held_out_episodes(behaviors, fitted):
    train, y_train, test, y_test = behaviors
    space, info = fitted
    assert info["loss"] < info["first_epoch_loss"]
    z_train, z_test = space.encode(train), space.encode(test)
    assert z_test.shape == (512, 2)
    accuracy = one_nn_accuracy(z_train, y_train, z_test, y_test)
    separation = abs(dprime(z_test, y_test))
    assert accuracy >= MIN_ACCURACY, f"held-out 1-NN accuracy {accuracy:.3f}"
    assert separation >= K_DPRIME, f"held-out d' {separation:.2f} < {K_DPRIME:.2f}"


def test_control_one_behavior_split_in_two_is_not_separated(behaviors, fitted):
    """The statistics are not satisfied by any two groups: random halves of one behavior fail both bars."""
    train, y_train, test, y_test = behaviors
    space, _ = fitted
    gen = torch.Generator().manual_seed(0)
    a_train, a_test = space.encode(train[y_train == 0]), space.encode(test[y_test == 0])
    half_train = torch.randperm(len(a_train), generator=gen) % 2
    half_test = torch.randperm(len(a_test), generator=gen) % 2
    assert abs(dprime(a_test, half_test)) < 1.0
    assert one_nn_accuracy(a_train, half_train, a_test, half_test) < 0.7


def test_control_untrained_encoder_does_not_separate(behaviors):
    """A vanishing step size leaves the seed's random initial weights (standardisation stats still fitted)."""
    train, y_train, test, y_test = behaviors
    space = BehaviorSpace(OBS_DIM, ACTION_DIM, T, BehaviorConfig(epochs=1, lr=1e-12), seed=0)
    space.fit(train)
    z_train, z_test = space.encode(train), space.encode(test)
    assert abs(dprime(z_test, y_test)) < K_DPRIME
    assert one_nn_accuracy(z_train, y_train, z_test, y_test) < MIN_ACCURACY


# ---------------------------------------------------------------------- determinism, refits, checkpoints
def test_same_seed_same_descriptors_and_global_rng_untouched(behaviors):
    train = behaviors[0][:96]
    rng = torch.get_rng_state()
    a, b, c = small_space(seed=3), small_space(seed=3), small_space(seed=4)
    for space in (a, b, c):
        space.fit(train)
    assert torch.equal(torch.get_rng_state(), rng)
    assert torch.equal(a.encode(train), b.encode(train))
    assert not torch.allclose(a.encode(train), c.encode(train))


def test_refit_continues_training_and_moves_the_space(behaviors):
    train = behaviors[0][:96]
    space = small_space(epochs=5)
    first = space.fit(train)
    before = space.encode(train)
    second = space.fit(train)
    assert space.version == 2
    # Continuing from the trained weights, the refit starts where the first fit ended, not from scratch.
    assert second["first_epoch_loss"] < first["first_epoch_loss"]
    assert second["loss"] < first["loss"]
    assert not torch.allclose(space.encode(train), before)  # stored descriptors are stale after a refit


def test_state_dict_round_trip_resumes_exactly(behaviors):
    train = behaviors[0][:96]
    a = small_space(seed=0)
    a.fit(train)
    b = small_space(seed=7)
    b.load_state_dict(a.state_dict())
    assert b.fitted and b.version == a.version
    assert torch.equal(a.encode(train), b.encode(train))
    assert torch.equal(a.features(train), b.features(train))
    # Optimizer moments and minibatch order were restored too: the next fits agree exactly.
    a.fit(train)
    b.fit(train)
    assert torch.equal(a.encode(train), b.encode(train))
    with pytest.raises(ValueError, match="latent_dim"):
        small_space(latent_dim=3).load_state_dict(a.state_dict())


# ---------------------------------------------------------------------- padding
def test_invalid_steps_do_not_change_features_fit_or_descriptors():
    episodes = synthetic_episodes(64, seed=0)
    valid = episodes.get(keys.VALID).clone()
    valid[:, 30:] = False
    valid[::3, 10:] = False  # some episodes end earlier
    episodes.set(keys.VALID, valid)
    other = episodes.clone()
    pad = ~valid
    for key, value in ((keys.OBSERVATION, 1e6), (keys.ACTION, float("nan")), (keys.NEXT_OBSERVATION, -3.0)):
        x = other.get(key).clone()
        x[pad] = value
        other.set(key, x)
    a, b = small_space(), small_space()
    a.fit(episodes)
    b.fit(other)  # statistics and loss ignore pad steps, so training is identical
    assert torch.equal(a.mean, b.mean) and torch.equal(a.std, b.std)
    assert torch.equal(a.features(episodes), a.features(other))
    assert torch.equal(a.encode(episodes), a.encode(other))
    assert torch.equal(a.encode(episodes), b.encode(other))
    feats = a.features(episodes).view(64, -1, 2 * OBS_DIM + ACTION_DIM)
    kept_pad = pad[:, a.kept_steps]
    assert bool((feats[kept_pad] == 0).all())


# ---------------------------------------------------------------------- sizes and layouts
@pytest.mark.parametrize("latent_dim", [1, 5])
def test_latent_dims(latent_dim):
    episodes = synthetic_episodes(48)
    space = small_space(latent_dim=latent_dim, epochs=5)
    info = space.fit(episodes)
    z = space.encode(episodes)
    assert z.shape == (48, latent_dim)
    assert bool(torch.isfinite(z).all())
    assert info["loss"] < info["first_epoch_loss"]


def test_feature_layout_and_stride():
    space = small_space(stride=1)
    assert space.feature_dim == T * (2 * OBS_DIM + ACTION_DIM)
    assert small_space(stride=3).feature_dim == math.ceil(T / 3) * (2 * OBS_DIM + ACTION_DIM)
    episodes = synthetic_episodes(4)
    space.fit(episodes)
    feats = space.features(episodes).view(4, T, -1)
    raw = torch.cat([episodes.get(k) for k in behavior.EPISODE_KEYS[:3]], -1)
    assert torch.allclose(feats, (raw - space.mean) / space.std)


def test_encode_keeps_leading_dims_and_chunks(monkeypatch):
    episodes = synthetic_episodes(12)
    space = small_space()
    space.fit(episodes)
    flat = space.encode(episodes)
    nested = space.encode(episodes.reshape(2, 2, 3, T))  # e.g. (num_teams, E, team_size, T)
    assert nested.shape == (2, 2, 3, 2)
    assert torch.allclose(nested.reshape(12, 2), flat, atol=1e-6)
    monkeypatch.setattr(behavior, "_ENCODE_CHUNK", 5)
    assert torch.allclose(space.encode(episodes), flat, atol=1e-6)


def test_fit_reports_epochs_and_gradient_steps():
    space = small_space(epochs=2, batch_size=40)
    info = space.fit(synthetic_episodes(100))
    assert (info["epochs"], info["steps"], info["num_episodes"]) == (2, 6, 100)


# ---------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("latent_dim", 0),
        ("latent_dim", -1),
        ("latent_dim", 1.5),
        ("hidden_dim", 0),
        ("depth", 0),
        ("stride", 0),
        ("epochs", 0),
        ("batch_size", 0),
        ("lr", 0.0),
        ("lr", float("nan")),
        ("weight_decay", -1e-3),
        ("standardize", 1),
    ],
)
def test_config_rejects_out_of_range_fields(field, value):
    with pytest.raises(ValueError, match=rf"^BehaviorConfig\.{field}: must be .+, got "):
        BehaviorConfig(**{field: value})


def test_constructor_rejects_bad_sizes():
    with pytest.raises(ValueError, match="obs_dim"):
        BehaviorSpace(0, ACTION_DIM, T)
    with pytest.raises(ValueError, match="max_steps"):
        BehaviorSpace(OBS_DIM, ACTION_DIM, 0)
    with pytest.raises(TypeError, match="BehaviorConfig"):
        BehaviorSpace(OBS_DIM, ACTION_DIM, T, {"latent_dim": 2})


def test_encode_and_features_before_fit_raise():
    space = small_space()
    assert not space.fitted
    with pytest.raises(RuntimeError, match=r"encode called before fit"):
        space.encode(synthetic_episodes(2))
    with pytest.raises(RuntimeError, match=r"features called before fit"):
        space.features(synthetic_episodes(2))


def test_fit_rejects_empty_and_malformed_datasets():
    space = small_space()
    with pytest.raises(ValueError, match="empty"):
        space.fit(synthetic_episodes(0))
    with pytest.raises(ValueError, match="valid step"):
        space.fit(synthetic_episodes(4, valid_steps=0))
    with pytest.raises(ValueError, match="max_steps"):  # longer than max_steps (shorter is padded, issue 12)
        BehaviorSpace(OBS_DIM, ACTION_DIM, T - 10, SMALL).fit(synthetic_episodes(4))
    wrong = synthetic_episodes(4)
    wrong.set(keys.OBSERVATION, torch.zeros(4, T, OBS_DIM + 1))
    with pytest.raises(ValueError, match="observation"):
        space.fit(wrong)
    with pytest.raises(KeyError, match="valid"):
        space.fit(synthetic_episodes(4).exclude(keys.VALID))
    nan = synthetic_episodes(4)
    nan.get(keys.ACTION)[1, 4] = float("nan")  # a valid kept step (stride 2)
    with pytest.raises(ValueError, match="NaN"):
        space.fit(nan)
    with pytest.raises(TypeError, match="TensorDict"):
        space.fit(torch.zeros(4, T, 35))
    assert not space.fitted


def test_non_finite_loss_names_component_and_epoch_and_restores_the_space():
    episodes = synthetic_episodes(64)
    space = small_space()
    space.fit(episodes)
    before = space.encode(episodes)
    for group in space.optimizer.param_groups:  # a diverging step size for the refit
        group["lr"] = 1e30
    with pytest.raises(FloatingPointError, match=r"BehaviorSpace.*epoch \d+"):
        space.fit(episodes)
    assert space.version == 1
    assert torch.equal(space.encode(episodes), before)
    fresh = small_space(lr=1e30)
    with pytest.raises(FloatingPointError, match="BehaviorSpace"):
        fresh.fit(episodes)
    assert not fresh.fitted


@pytest.mark.gpu
def test_cuda_fit_and_encode_match_shapes_and_device():
    episodes = synthetic_episodes(32)
    space = BehaviorSpace(OBS_DIM, ACTION_DIM, T, SMALL, device="cuda", seed=0)
    space.fit(episodes)
    z = space.encode(episodes)
    assert z.shape == (32, 2) and z.device.type == "cuda"
    cpu = small_space(seed=0)
    cpu.fit(episodes)
    assert torch.allclose(z.cpu(), cpu.encode(episodes), atol=1e-3)


# ---------------------------------------------------------------------------------------------- issue 12: drop-in
def _plain_steps(n=12, T=20, obs=4, act=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(n, T, 2 * obs + act, generator=g), torch.rand(n, T, generator=g) < 0.8


def test_plain_tensor_fit_equals_the_tensordict_fit_with_other_keys():
    """fit_steps on (n, T, 2 obs + act) equals fit on a TensorDict with caller-named keys and mask."""
    from tensordict import TensorDict

    from daim_torchrl.behavior import BehaviorConfig, BehaviorSpace

    x, mask = _plain_steps()
    td = TensorDict({"s": x[..., :4], "a": x[..., 4:6], "s2": x[..., 6:], "ok": mask}, batch_size=[12, 20])
    cfg = BehaviorConfig(epochs=3, batch_size=4)
    a = BehaviorSpace(4, 2, 20, cfg, seed=3, step_keys=("s", "a", "s2"), valid_key="ok")
    b = BehaviorSpace(4, 2, 20, cfg, seed=3)
    assert a.fit(td) == b.fit_steps(x, mask)
    assert torch.equal(a.encode(td), b.encode_steps(x, mask))


def test_shorter_episodes_are_padded_with_invalid_steps_and_no_mask_means_all_valid():
    from daim_torchrl.behavior import BehaviorConfig, BehaviorSpace

    x, _ = _plain_steps(T=13)
    padded = torch.cat([x, torch.full((12, 7, x.shape[2]), 123.0)], 1)  # garbage at the padded steps
    mask = torch.arange(20).expand(12, 20) < 13
    a, b = (BehaviorSpace(4, 2, 20, BehaviorConfig(epochs=2, stride=3), seed=1) for _ in range(2))
    assert a.fit_steps(x) == b.fit_steps(padded, mask)
    assert torch.equal(a.encode_steps(x), b.encode_steps(padded, mask))
    with pytest.raises(ValueError, match="T <= 20"):
        a.fit_steps(torch.zeros(2, 21, x.shape[2]))


# ---------------------------------------------------------------------- key errors name the argument (issue 28)
def test_a_torchrl_rollout_without_a_mask_names_valid_key_none():
    """A TorchRL rollout has no "valid" mask: the KeyError names the missing key, the keys present and
    ``valid_key=None``, which then works."""
    env = make_env("cooperative_mining", num_envs=2, seed=0, coupling=1, team_size=3)
    td = env.rollout(10, break_when_any_done=False)  # (2, 10), per-agent leaves (2, 10, 3, ...)
    step_keys = (keys.OBSERVATION, keys.ACTION, keys.NEXT_OBSERVATION)
    episodes = TensorDict({k: td.get(k).transpose(1, 2) for k in step_keys}, batch_size=[2, 3, 10])  # (.., T)
    space = BehaviorSpace(OBS_DIM, ACTION_DIM, 10, SMALL)
    with pytest.raises(KeyError) as err:
        space.fit(episodes)
    message = str(err.value)
    assert "lack the key(s) ['valid']" in message and "valid_key=None" in message
    assert "('agents', 'observation')" in message.split("present:")[1]  # the keys present are listed
    with pytest.raises(KeyError, match=r"present: .*'done'.*valid_key=None"):
        space.fit(td)  # the rollout as it comes: its own keys listed
    info = BehaviorSpace(OBS_DIM, ACTION_DIM, 10, SMALL, valid_key=None).fit(episodes)
    assert info["num_episodes"] == 6


def test_key_errors_suggest_a_mask_present_and_step_keys():
    episodes = synthetic_episodes(4).exclude(keys.VALID)
    episodes.set(("collector", "mask"), torch.ones(4, T, dtype=torch.bool))  # as TorchRL's split_trajectories
    with pytest.raises(KeyError, match=r"valid_key=None .* or valid_key=\('collector', 'mask'\)"):
        small_space().fit(episodes)
    masked = BehaviorSpace(OBS_DIM, ACTION_DIM, T, SMALL, valid_key=("collector", "mask"))
    assert masked.fit(episodes)["num_episodes"] == 4
    renamed = synthetic_episodes(4).rename_key_(keys.ACTION, "act")
    with pytest.raises(KeyError, match=r"lack the key\(s\) \[\('agents', 'action'\)\].*step_keys=") as err:
        small_space().fit(renamed)
    assert "valid_key=None" not in str(err.value)  # the mask is there: only the argument that helps
