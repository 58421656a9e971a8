"""The learned behavior space of an island: a trajectory autoencoder (paper section 3.2, Algorithm 4 line 2).

Each island trains an autoencoder on the whole single-agent episodes its class collected on the mainland
(section 3.2 "Diversity Search"). Following section 4.4.2, one episode is the vector of the transition tuples
``(s_t, a_t, s_{t+1})`` across the episode, where ``s_t`` is the agent's partial observation and ``a_t`` its
action. The encoder's low-dimensional latent code is the policy's *behavior descriptor*: the coordinates the
elite and novelty archives catalogue policies by, and the space the novelty objective psi (equation 1) is
measured in.

Feature vector of one episode (:meth:`BehaviorSpace.features`):

1. keep every ``stride``-th step ``t = 0, stride, 2 * stride, ...`` (``ceil(T / stride)`` steps);
2. per kept step, concatenate ``(s_t, a_t, s_{t+1})`` (``2 * obs_dim + action_dim`` channels);
3. standardise each channel with the mean and std measured at fit time over the *valid* kept steps of the
   dataset (one statistic per channel, shared across time: late steps, often padding, still get a good one);
4. set every invalid step (after the episode ended) to zero, i.e. to the channel mean, *after* standardising,
   so padding is neutral: whatever a pad step holds (zeros, stale values, NaN) the feature vector is the same.
   The reconstruction loss is masked to the valid steps, so the decoder never learns padding either.

The autoencoder is an MLP ``features -> hidden -> ... -> latent_dim -> hidden -> ... -> features`` trained with
a masked mean-squared reconstruction error (:meth:`BehaviorSpace.fit`).

Staleness (Algorithm 4 line 2, ``update_projection``): every call to :meth:`BehaviorSpace.fit` moves the whole
latent space, so after a refit **every stored descriptor is stale**, including those of policies whose episodes
were not in the new dataset. Archives therefore keep each policy's episode, not only its descriptor, and call
:meth:`BehaviorSpace.encode` on all their stored episodes again after each refit. :attr:`BehaviorSpace.version`
counts the fits, so an archive can tell that its descriptors belong to an older space.

No value below is given by the paper, which specifies neither the autoencoder's architecture nor its training;
every default of :class:`BehaviorConfig` is our choice and its field docstring gives the reason.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.modules import MLP

from daim_torchrl import keys
from daim_torchrl.validation import Validated, param

#: Keys :class:`BehaviorSpace` reads from an episode TensorDict (batch dims ``(..., T)``).
EPISODE_KEYS = (keys.OBSERVATION, keys.ACTION, keys.NEXT_OBSERVATION, keys.VALID)

#: Channels whose fit-time std is below this are divided by 1 instead (a channel that never varies, such as an
#: ore kind a class never senses, must not blow up into noise).
_STD_FLOOR = 1e-6
#: Episodes per chunk in :meth:`BehaviorSpace.encode`, so that re-projecting a large archive stays bounded in
#: memory (4096 CIM episodes are ~20 MB of features).
_ENCODE_CHUNK = 4096


@dataclass
class BehaviorConfig(Validated):
    """Autoencoder architecture and training schedule. The paper gives none of these values (section 3.2)."""

    latent_dim: int = param(2, ge=1)
    """Size of the behavior descriptor. 2 so that the behavior space can be plotted as in Figure 6; any size
    >= 1 works (the archives' kNN novelty is dimension-agnostic)."""
    hidden_dim: int = param(128, ge=1)
    """Width of every hidden layer. The input is 875 (CM) or 1275 (CIM) features at the default stride, so 128
    compresses ~7-10x in the first layer; an epoch over a full 4096-episode store is ~0.5 s on one CPU thread.
    64 separated the scripted behaviors of ``tests/test_behavior.py`` less reliably (held-out d' down to 3.0
    against 4.0 over 5 seeds)."""
    depth: int = param(2, ge=1)
    """Hidden layers in the encoder and (mirrored) in the decoder. 2 is the smallest depth that makes the code a
    non-linear function of the trajectory on both sides (1 hidden layer per side already is; 2 gives the
    decoder room to bend a 2-D code back into a high-dimensional trajectory). ReLU activations, as the paper's
    actor and critic (section 4.4.2)."""
    stride: int = param(2, ge=1)
    """Keep every ``stride``-th step. 2 is light subsampling that loses no state: the kept tuples
    ``(s_t, a_t, s_{t+1})`` for even ``t`` contain every observation ``s_0 ... s_{T-1}`` (T even), only the odd
    steps' actions (and ``s_T``) are dropped, and the input is half as wide. 1 keeps the full flattened
    episode."""
    epochs: int = param(20, ge=1)
    """Passes over the dataset per :meth:`BehaviorSpace.fit` (so each fit costs in proportion to the data: 20
    passes over a full 4096-episode store are 640 Adam steps, ~10 s on one CPU thread). Refits continue from the
    current weights, so training accumulates across island iterations. More is not better on small datasets:
    on 256 scripted episodes the held-out separation of two behaviors peaked near 20 epochs (d' 4.3) and decayed
    slowly after (3.0 at 50, 2.6 at 100) while the training loss kept falling: the code starts fitting noise."""
    batch_size: int = param(128, ge=1)
    """Episodes per gradient step. Small enough for several steps per epoch on the first, small datasets (one
    mainland generation gives ~130 episodes per class), large enough that an epoch is few steps."""
    lr: float = param(1e-3, gt=0)
    """Adam step size: Adam's own default (Kingma & Ba, 2015), which suits standardised inputs."""
    weight_decay: float = param(0.0, ge=0)
    """L2 penalty in Adam. 0: the bottleneck already regularises, and descriptors are only ever compared within
    one fitted space (see the module docstring), so the growth of the latent scale over long training does not
    change novelty rankings. Large values are harmful: 1e-2 collapsed the code of the scripted behaviors
    (held-out d' 0.5). A small value (~1e-3) keeps the scale bounded over very many refits."""
    standardize: bool = True
    """Standardise each (s, a, s') channel by its fit-time mean and std over valid steps. On: observation
    channels are 1/d or v/d (gold ores weigh 20 against 5 in CIM) and actions lie in [-1, 1]; without it the
    largest-valued channels dominate the reconstruction error and therefore the code. Off: raw values (pad
    steps are still zeroed)."""


class BehaviorSpace:
    """Trajectory autoencoder whose latent code is the behavior descriptor of a policy (section 3.2).

    One instance per island (agent class). :meth:`fit` trains on the class's episode store (Algorithm 4 line 2,
    ``update_projection``); :meth:`encode` maps episodes to descriptors ``(n, latent_dim)``. After every
    :meth:`fit` all previously computed descriptors are stale and must be recomputed (module docstring).

    Args:
        obs_dim: observation size (CM 16, CIM 24).
        action_dim: action size (3 in both problems).
        max_steps: episode length T of the episodes it will see (50 in the paper).
        cfg: architecture and schedule; ``BehaviorConfig()`` by default.
        device: device of the networks; episodes are moved to it.
        seed: seeds the initial weights and the minibatch order (its own generator: the global torch RNG is
            neither read nor advanced), so that the same seed gives the same descriptors on CPU.
        step_keys: the episodes' keys of ``(s_t, a_t, s_{t+1})`` (default the mining env's nested keys).
        valid_key: the key of the (..., T) bool valid-step mask, or None (every step valid).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> n, T = 8, 50
        >>> episodes = TensorDict(
        ...     {
        ...         ("agents", "observation"): torch.rand(n, T, 16),
        ...         ("agents", "action"): torch.rand(n, T, 3) * 2 - 1,
        ...         ("next", "agents", "observation"): torch.rand(n, T, 16),
        ...         "valid": torch.ones(n, T, dtype=torch.bool),
        ...     },
        ...     batch_size=[n, T],
        ... )
        >>> space = BehaviorSpace(16, 3, T, BehaviorConfig(epochs=2), seed=0)
        >>> space.feature_dim  # ceil(50 / 2) kept steps x (16 + 3 + 16)
        875
        >>> info = space.fit(episodes)
        >>> space.fitted, space.version, info["epochs"]
        (True, 1, 2)
        >>> space.encode(episodes).shape
        torch.Size([8, 2])
    """

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        max_steps: int,
        cfg: BehaviorConfig | None = None,
        *,
        device: torch.device | str = "cpu",
        seed: int = 0,
        step_keys: tuple = (keys.OBSERVATION, keys.ACTION, keys.NEXT_OBSERVATION),
        valid_key: str | tuple | None = keys.VALID,
    ) -> None:
        if len(step_keys) != 3:
            raise ValueError(f"BehaviorSpace: step_keys must name (s_t, a_t, s_t+1), got {step_keys!r}")
        #: The episode keys of s_t, a_t and s_{t+1}, and of the valid-step mask (None: every step is valid).
        self.step_keys, self.valid_key = tuple(step_keys), valid_key
        for name, value in (("obs_dim", obs_dim), ("action_dim", action_dim), ("max_steps", max_steps)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"BehaviorSpace: {name} must be an integer >= 1, got {value!r}")
        if cfg is None:
            cfg = BehaviorConfig()
        if not isinstance(cfg, BehaviorConfig):
            raise TypeError(f"BehaviorSpace: cfg must be a BehaviorConfig, got {type(cfg).__name__}")
        if isinstance(seed, bool) or not isinstance(seed, int):
            raise TypeError(f"BehaviorSpace: seed must be an int, got {seed!r}")
        self.obs_dim = obs_dim
        self.action_dim = action_dim
        self.max_steps = max_steps
        self.cfg = cfg
        self.device = torch.device(device)
        self.seed = seed
        self.step_dim = 2 * obs_dim + action_dim
        self.kept_steps = torch.arange(0, max_steps, cfg.stride)
        self.feature_dim = len(self.kept_steps) * self.step_dim

        # Initial weights from a forked RNG seeded here: reproducible without touching the caller's global RNG.
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            hidden = [cfg.hidden_dim] * cfg.depth
            self.encoder = MLP(
                in_features=self.feature_dim,
                out_features=cfg.latent_dim,
                num_cells=hidden,
                activation_class=nn.ReLU,
            )
            self.decoder = MLP(
                in_features=cfg.latent_dim,
                out_features=self.feature_dim,
                num_cells=hidden,
                activation_class=nn.ReLU,
            )
        self.encoder.to(self.device)
        self.decoder.to(self.device)
        self.optimizer = torch.optim.Adam(
            [*self.encoder.parameters(), *self.decoder.parameters()], lr=cfg.lr, weight_decay=cfg.weight_decay
        )
        # Minibatch order: a CPU generator (randperm on CPU is deterministic and device independent).
        self._generator = torch.Generator().manual_seed(seed + 1)
        self.mean = torch.zeros(self.step_dim, device=self.device)
        self.std = torch.ones(self.step_dim, device=self.device)
        self._version = 0

    # ------------------------------------------------------------------ status
    @property
    def fitted(self) -> bool:
        """True once :meth:`fit` has completed at least once (weights and normalisation stats are set)."""
        return self._version > 0

    @property
    def version(self) -> int:
        """Number of completed fits. Descriptors computed under an older version are stale."""
        return self._version

    @property
    def latent_dim(self) -> int:
        return self.cfg.latent_dim

    # ------------------------------------------------------------------ features
    def _raw(self, episodes: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        """Kept-step tuples and their validity, with the leading dims flattened.

        Returns:
            x: (n, kept, step_dim) raw ``(s_t, a_t, s_{t+1})``; valid: (n, kept) bool.
        """
        _check_tensordict(episodes)
        present = set(episodes.keys(True))
        needed = [*self.step_keys, *([] if self.valid_key is None else [self.valid_key])]
        missing = [k for k in needed if k not in present]
        if missing:
            raise KeyError(self._missing_keys_message(missing, episodes))
        if episodes.batch_dims < 1 or not 1 <= episodes.batch_size[-1] <= self.max_steps:
            raise ValueError(
                f"BehaviorSpace: episodes must have batch dims (..., T) with 1 <= T <= max_steps = {self.max_steps}, "
                f"got batch size {tuple(episodes.batch_size)}"
            )
        lead = episodes.batch_size[:-1]
        n, T = lead.numel(), episodes.batch_size[-1]
        parts = []
        for key, dim in zip(self.step_keys, (self.obs_dim, self.action_dim, self.obs_dim), strict=True):
            value = episodes.get(key)
            if value.shape != torch.Size((*lead, T, dim)):
                raise ValueError(
                    f"BehaviorSpace: {key} must have shape {(*lead, T, dim)}, got {tuple(value.shape)}"
                )
            parts.append(value.reshape(n, T, dim))
        valid = None if self.valid_key is None else episodes.get(self.valid_key).reshape(n, T)
        return self._kept(torch.cat(parts, -1), valid)

    def _missing_keys_message(self, missing: list, episodes: TensorDictBase) -> str:
        """What :meth:`_raw` raises for ``missing`` keys: those missing, those present, the argument to pass."""
        leaves = sorted(episodes.keys(True, True), key=str)
        fixes = []
        if self.valid_key is not None and self.valid_key in missing:
            masks = [k for k in leaves if (k[-1] if isinstance(k, tuple) else k) in ("mask", "valid")]
            fixes.append(
                "valid_key=None (every step valid, e.g. a TorchRL rollout without a mask)"
                + "".join(f" or valid_key={k!r}" for k in masks)
                + " or valid_key=<the key of a (..., T) bool valid-step mask>"
            )
        if any(k in missing for k in self.step_keys):
            fixes.append("step_keys=(<key of s_t>, <key of a_t>, <key of s_t+1>) naming the episodes' keys")
        return (
            f"BehaviorSpace: episodes lack the key(s) {missing}; present: {leaves}. "
            f"Pass BehaviorSpace(..., {'; and '.join(fixes)})"
        )

    def _kept(self, x: torch.Tensor, valid: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        """(n, T, step_dim) steps and (n, T) mask (None: all valid), T <= max_steps, padded to max_steps with
        invalid steps, at the kept steps: x (n, kept, step_dim) float32, valid (n, kept) bool."""
        n, T = x.shape[:2]
        valid = torch.ones(n, T, dtype=torch.bool, device=x.device) if valid is None else valid
        if T < self.max_steps:
            x = torch.cat([x, x.new_zeros(n, self.max_steps - T, x.shape[2])], 1)
            valid = torch.cat([valid.to(torch.bool), valid.new_zeros(n, self.max_steps - T, dtype=torch.bool)], 1)
        kept = self.kept_steps.to(self.device)
        x = x.to(self.device, torch.float32)[:, kept]
        valid = valid.to(self.device, torch.bool)[:, kept]
        # Non-finite values are an error at valid kept steps only; pad and skipped steps may hold anything.
        bad = ~torch.isfinite(x).all(-1) & valid
        if bool(bad.any()):
            raise ValueError(f"BehaviorSpace: episodes hold NaN or inf at {int(bad.sum())} valid step(s)")
        return x, valid

    def _standardized(self, x: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """Standardise and zero the pad steps: (n, kept, step_dim) -> (n, feature_dim)."""
        z = (x - self.mean) / self.std
        z = torch.where(valid.unsqueeze(-1), z, 0.0)
        return z.reshape(z.shape[0], -1)

    def features(self, episodes: TensorDictBase) -> torch.Tensor:
        """The autoencoder's input vector of each episode (module docstring, steps 1-4).

        Args:
            episodes: batch dims (..., T) with ``("agents", "observation")`` (..., T, obs_dim),
                ``("agents", "action")`` (..., T, action_dim), ``("next", "agents", "observation")``
                (..., T, obs_dim) and ``"valid"`` (..., T) bool.

        Returns:
            (..., feature_dim) float32, kept step major, ``(s_t, a_t, s_{t+1})`` within a step, standardised
            with the last fit's statistics, zero at every invalid step.

        Raises:
            RuntimeError: before the first :meth:`fit` (the standardisation statistics do not exist yet).
        """
        self._check_fitted("features")
        x, valid = self._raw(episodes)
        return self._standardized(x, valid).reshape(*episodes.batch_size[:-1], self.feature_dim)

    def _check_fitted(self, what: str) -> None:
        if not self.fitted:
            raise RuntimeError(
                f"BehaviorSpace.{what} called before fit: call fit(episodes) first (the latent space and the "
                f"standardisation statistics are learned from data)"
            )

    # ------------------------------------------------------------------ fit / encode
    def fit(self, episodes: TensorDictBase) -> dict:
        """Train the autoencoder on ``episodes`` (Algorithm 4 line 2: the projection that archives re-apply).

        Training continues from the current weights and optimizer state (a refit is more training, not a fresh
        start); the standardisation statistics are recomputed on this dataset. Each epoch visits the episodes in
        a seeded random order in minibatches of ``cfg.batch_size`` and minimises the mean squared
        reconstruction error over the valid steps. Every stored descriptor is stale afterwards.

        Args:
            episodes: batch dims (n, T) (or any (..., T), flattened) with the keys of :meth:`features`.

        Returns:
            ``{"loss": mean loss of the last epoch, "first_epoch_loss": mean loss of the first epoch,
            "epochs": ..., "steps": gradient steps, "num_episodes": n}``.

        Raises:
            TypeError: ``episodes`` is not a TensorDict.
            KeyError: a key of ``step_keys`` or ``valid_key`` (default :data:`EPISODE_KEYS`) is missing; the
                message lists the keys present and the argument to pass (``valid_key=None`` for episodes
                without a valid-step mask, such as a TorchRL rollout; ``step_keys=...`` for other names).
            ValueError: no episode, no valid step, wrong shapes, or NaN/inf at a valid kept step.
            FloatingPointError: the loss became NaN or inf; names the epoch and step. The space is restored to
                its state before this call, so a failed refit leaves the previous projection usable.
        """
        return self._fit_checked(*self._raw(episodes))

    def fit_steps(self, x: torch.Tensor, mask: torch.Tensor | None = None) -> dict:
        """:meth:`fit` on plain tensors: ``x`` (n, T, 2 * obs_dim + action_dim) steps ``(s_t, a_t, s_{t+1})``,
        T <= max_steps, and ``mask`` (n, T) bool valid steps (None: all)."""
        return self._fit_checked(*self._kept(self._check_steps(x, mask), mask))

    @torch.no_grad()
    def encode_steps(self, x: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        """:meth:`encode` on plain tensors (as :meth:`fit_steps`): (n, latent_dim) descriptors."""
        self._check_fitted("encode_steps")
        return self.encoder(self._standardized(*self._kept(self._check_steps(x, mask), mask)))

    def _check_steps(self, x: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
        if not isinstance(x, torch.Tensor) or x.dim() != 3 or x.shape[2] != self.step_dim or not 1 <= x.shape[1] <= self.max_steps:
            shape = tuple(x.shape) if isinstance(x, torch.Tensor) else type(x).__name__
            raise ValueError(f"BehaviorSpace: x must have shape (n, T <= {self.max_steps}, {self.step_dim}), got {shape}")
        if mask is not None and (not isinstance(mask, torch.Tensor) or mask.shape != x.shape[:2]):
            raise ValueError(f"BehaviorSpace: mask must be a bool tensor of shape {tuple(x.shape[:2])}")
        return x

    def _fit_checked(self, x: torch.Tensor, valid: torch.Tensor) -> dict:
        n = x.shape[0]
        if n == 0:
            raise ValueError("BehaviorSpace.fit: the dataset is empty (0 episodes)")
        if not bool(valid.any()):
            raise ValueError(
                f"BehaviorSpace.fit: none of the {n} episodes has a valid step at the kept (subsampled) steps"
            )
        backup = self.state_dict()
        try:
            return self._fit(x, valid)
        except FloatingPointError:
            self.load_state_dict(backup)
            raise

    def _fit(self, x: torch.Tensor, valid: torch.Tensor) -> dict:
        cfg = self.cfg
        n = x.shape[0]
        if cfg.standardize:
            keep = valid.unsqueeze(-1)  # (n, kept, 1)
            count = keep.sum((0, 1)).to(x.dtype)
            self.mean = torch.where(keep, x, 0.0).sum((0, 1)) / count
            var = torch.where(keep, x - self.mean, 0.0).pow(2).sum((0, 1)) / count
            std = var.sqrt()
            self.std = torch.where(std < _STD_FLOOR, torch.ones_like(std), std)
        z = self._standardized(x, valid)  # (n, feature_dim)
        mask = valid.unsqueeze(-1).expand(-1, -1, self.step_dim).reshape(n, -1).to(z.dtype)

        self.encoder.train()
        self.decoder.train()
        epoch_losses = []
        steps = 0
        for epoch in range(cfg.epochs):
            order = torch.randperm(n, generator=self._generator).to(self.device)
            total, weight = 0.0, 0.0
            for start in range(0, n, cfg.batch_size):
                idx = order[start : start + cfg.batch_size]
                zb, mb = z[idx], mask[idx]
                recon = self.decoder(self.encoder(zb))
                entries = mb.sum()
                if float(entries) == 0:  # a minibatch of pad-only episodes carries no signal
                    continue
                loss = (((recon - zb) ** 2) * mb).sum() / entries
                value = float(loss.detach())
                if not math.isfinite(value):
                    raise FloatingPointError(
                        f"BehaviorSpace.fit: non-finite reconstruction loss ({value}) at epoch {epoch} "
                        f"(of {cfg.epochs}), step {steps}; lower BehaviorConfig.lr or check the episodes"
                    )
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                self.optimizer.step()
                steps += 1
                total += value * float(entries)
                weight += float(entries)
            epoch_losses.append(total / weight)
        self.encoder.eval()
        self.decoder.eval()
        self._version += 1
        return {
            "loss": epoch_losses[-1],
            "first_epoch_loss": epoch_losses[0],
            "epochs": cfg.epochs,
            "steps": steps,
            "num_episodes": n,
        }

    @torch.no_grad()
    def encode(self, episodes: TensorDictBase) -> torch.Tensor:
        """Behavior descriptors of ``episodes`` in the current space (no grad, in chunks of 4096 episodes).

        Args:
            episodes: batch dims (n, T), or any (..., T) such as the ``(num_teams, E, team_size, T)``
                trajectories of :func:`daim_torchrl.rollout.evaluate_teams`; keys as for :meth:`features`.

        Returns:
            (n, latent_dim) (or (..., latent_dim)) float32 on ``device``. Data at invalid steps has no effect.

        Raises:
            RuntimeError: before the first :meth:`fit`.
            TypeError, KeyError, ValueError: as for :meth:`fit`.
        """
        self._check_fitted("encode")
        _check_tensordict(episodes)
        lead = episodes.batch_size[:-1]
        flat = episodes.reshape(-1, episodes.batch_size[-1]) if episodes.batch_dims != 2 else episodes
        out = []
        for start in range(0, flat.batch_size[0], _ENCODE_CHUNK):
            x, valid = self._raw(flat[start : start + _ENCODE_CHUNK])
            out.append(self.encoder(self._standardized(x, valid)))
        codes = torch.cat(out) if out else torch.zeros(0, self.latent_dim, device=self.device)
        return codes.reshape(*lead, self.latent_dim)

    # ------------------------------------------------------------------ checkpointing
    def state_dict(self) -> dict:
        """Weights, optimizer, normalisation statistics, minibatch RNG state and fit count (deep copies)."""
        return {
            "dims": (self.obs_dim, self.action_dim, self.max_steps, self.cfg.latent_dim, self.feature_dim),
            "encoder": copy.deepcopy(self.encoder.state_dict()),
            "decoder": copy.deepcopy(self.decoder.state_dict()),
            "optimizer": copy.deepcopy(self.optimizer.state_dict()),
            "mean": self.mean.clone(),
            "std": self.std.clone(),
            "generator": self._generator.get_state(),
            "version": self._version,
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore a :meth:`state_dict`.

        Raises:
            ValueError: the state was saved by a space of other dimensions.
        """
        dims = (self.obs_dim, self.action_dim, self.max_steps, self.cfg.latent_dim, self.feature_dim)
        if tuple(state["dims"]) != dims:
            raise ValueError(
                "BehaviorSpace.load_state_dict: state has (obs_dim, action_dim, max_steps, latent_dim, "
                f"feature_dim) = {tuple(state['dims'])}, this space has {dims}"
            )
        self.encoder.load_state_dict(state["encoder"])
        self.decoder.load_state_dict(state["decoder"])
        self.optimizer.load_state_dict(copy.deepcopy(state["optimizer"]))
        self.mean = state["mean"].to(self.device).clone()
        self.std = state["std"].to(self.device).clone()
        self._generator.set_state(state["generator"])
        self._version = int(state["version"])


def _check_tensordict(episodes) -> None:
    if not isinstance(episodes, TensorDictBase):
        raise TypeError(f"BehaviorSpace: episodes must be a TensorDict, got {type(episodes).__name__}")
