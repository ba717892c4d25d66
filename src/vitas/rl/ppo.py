"""PPO (Schulman et al. 2017) on the features of a representation method: one readable file.

The paper's Eq. (8) with L_policy = L_PPO. Each minibatch runs the method ONCE,
``out = method(obs, BatchInfo(...))``; the actor, the critic and the method's auxiliary losses
all read that single forward pass, and one backward pass of

    loss = L_clip + vf_coef * L_value - ent_coef * H  +  sum(out.losses)      (Eq. 8)

updates encoders, auxiliary heads and actor-critic together. ``update_index`` (1-based) counts
minibatch updates over the whole run and is what drives the T_switch phases of Eq. (5).

Choices (documented, as in cleanrl's ``ppo_continuous_action.py``):
- Gaussian policy, state-independent log-std, no tanh: the sampled action is stored and scored
  unclipped; the environment receives it clipped to [-1, 1] (``clip_action``).
- Value loss clipped around the rollout's values (``clip_vloss=True``, PPO2 style) or plain MSE,
  both with the 0.5 factor: L_value = 0.5 * max((V - R)^2, (V_clip - R)^2).
- Gradient-norm clipping per module by default (the method's encoders / auxiliary heads and the
  actor-critic heads clipped separately to max_grad_norm), or one global norm (grad_clip).
- Advantages normalised per minibatch; rewards scaled by a running std of the discounted return
  (``RewardNormalizer``, as gymnasium's NormalizeReward); global gradient-norm clipping.
- Truncated episodes bootstrap: the trainer adds gamma * V(final_obs) to the last reward
  (as Stable-Baselines3), so GAE here only sees true terminations / episode starts.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn
from torch.distributions import Normal

from vitas.config import NonFiniteLoss
from vitas.methods.base import BatchInfo, Method


# ---------------------------------------------------------------------------------------------
# actor-critic heads
# ---------------------------------------------------------------------------------------------
def _layer(inp: int, out: int, std: float) -> nn.Linear:
    lin = nn.Linear(inp, out)
    nn.init.orthogonal_(lin.weight, std)
    nn.init.zeros_(lin.bias)
    return lin


def _mlp(inp: int, hidden: tuple[int, ...], out: int, out_std: float) -> nn.Sequential:
    layers: list[nn.Module] = []
    for h in hidden:
        layers += [_layer(inp, h, math.sqrt(2)), nn.Tanh()]
        inp = h
    layers.append(_layer(inp, out, out_std))
    return nn.Sequential(*layers)


class ActorCritic(nn.Module):
    """Actor and critic MLPs (Tanh) on method features [B, feature_dim]; Gaussian policy."""

    def __init__(
        self,
        feature_dim: int,
        action_dim: int,
        hidden_sizes: tuple[int, ...] = (256, 256),
        log_std_init: float = 0.0,
    ) -> None:
        super().__init__()
        self.actor_mean = _mlp(feature_dim, hidden_sizes, action_dim, 0.01)
        self.critic = _mlp(feature_dim, hidden_sizes, 1, 1.0)
        self.actor_logstd = nn.Parameter(torch.full((action_dim,), float(log_std_init)))

    def dist(self, features: Tensor) -> Normal:
        """Action distribution for features [B, F] (independent Normal over [B, A])."""
        mean = self.actor_mean(features)
        return Normal(mean, self.actor_logstd.expand_as(mean).exp())

    def value(self, features: Tensor) -> Tensor:
        """V(s) [B]."""
        return self.critic(features).squeeze(-1)

    @torch.no_grad()
    def act(self, features: Tensor, deterministic: bool = False) -> tuple[Tensor, Tensor, Tensor]:
        """(action [B, A] unclipped, log-prob [B], value [B]); deterministic = the mean."""
        d = self.dist(features)
        a = d.mean if deterministic else d.sample()
        return a, d.log_prob(a).sum(-1), self.value(features)


def clip_action(action: np.ndarray) -> np.ndarray:
    """What the environment receives: the Gaussian sample clipped to the [-1, 1] action box."""
    return np.clip(action, -1.0, 1.0)


# ---------------------------------------------------------------------------------------------
# GAE
# ---------------------------------------------------------------------------------------------
def compute_gae(
    rewards: Tensor,
    values: Tensor,
    starts: Tensor,
    next_value: Tensor,
    next_start: Tensor,
    gamma: float,
    gae_lambda: float,
) -> tuple[Tensor, Tensor]:
    """Generalised advantage estimation (Schulman et al. 2016); returns (advantages, returns).

    rewards, values, starts: [T, N]; ``starts[t, n] = 1`` when observation t of env n is the
    first of an episode (the previous step ended it). next_value [N] = V(obs after the rollout),
    next_start [N] = whether that observation starts a new episode. returns = advantages + values.
    """
    T = rewards.shape[0]
    adv = torch.zeros_like(rewards)
    last = torch.zeros_like(next_value)
    for t in reversed(range(T)):
        if t == T - 1:
            nonterminal = 1.0 - next_start.float()
            nv = next_value
        else:
            nonterminal = 1.0 - starts[t + 1].float()
            nv = values[t + 1]
        delta = rewards[t] + gamma * nv * nonterminal - values[t]
        last = delta + gamma * gae_lambda * nonterminal * last
        adv[t] = last
    return adv, adv + values


# ---------------------------------------------------------------------------------------------
# reward normalisation
# ---------------------------------------------------------------------------------------------
class RewardNormalizer:
    """Scale rewards by the running std of each env's discounted return (NormalizeReward).

    ret <- gamma * ret + r;  update mean/var with ret;  r' = r / sqrt(var + eps);  ret <- 0 at
    episode ends. ``clip``: r' is clipped to [-clip, clip] (SB3 VecNormalize's ``clip_reward``,
    10 there; None: no clipping, as gymnasium NormalizeReward). The state is plain floats
    (saved as JSON in checkpoints).
    """

    def __init__(
        self, num_envs: int, gamma: float, eps: float = 1e-8, clip: float | None = None
    ) -> None:
        if clip is not None and not clip > 0:
            raise ValueError(f"reward clip={clip!r} is invalid; allowed: None or > 0")
        self.gamma, self.eps, self.clip = gamma, eps, clip
        self.returns = np.zeros(num_envs, np.float64)
        self.mean, self.var, self.count = 0.0, 1.0, 1e-4

    def _update(self, x: np.ndarray) -> None:
        b_mean, b_var, b_n = float(x.mean()), float(x.var()), x.size
        delta, tot = b_mean - self.mean, self.count + b_n
        m2 = self.var * self.count + b_var * b_n + delta**2 * self.count * b_n / tot
        self.mean, self.var, self.count = self.mean + delta * b_n / tot, m2 / tot, tot

    def __call__(self, rewards: np.ndarray, dones: np.ndarray) -> np.ndarray:
        """rewards, dones: [N] -> scaled rewards [N] (float32)."""
        self.returns = self.returns * self.gamma + rewards
        self._update(self.returns)
        out = rewards / math.sqrt(self.var + self.eps)
        if self.clip is not None:
            out = np.clip(out, -self.clip, self.clip)
        self.returns[dones.astype(bool)] = 0.0
        return out.astype(np.float32)

    def state_dict(self) -> dict[str, Any]:
        return {
            "returns": self.returns.tolist(),
            "mean": self.mean,
            "var": self.var,
            "count": self.count,
            "gamma": self.gamma,
        }

    def load_state_dict(self, s: dict[str, Any]) -> None:
        if len(s["returns"]) != len(self.returns):
            raise ValueError(
                f"reward normaliser state has {len(s['returns'])} envs, "
                f"this run {len(self.returns)}"
            )
        self.returns = np.asarray(s["returns"], np.float64)
        self.mean, self.var, self.count = float(s["mean"]), float(s["var"]), float(s["count"])


class ObsNormalizer:
    """Running mean/std normalisation of chosen float observation keys (e.g. "proprio").

    Statistics are per feature (the last axis; frames share them), updated from every rollout
    step's observations; normalised values are clipped to +-clip (as SB3's VecNormalize).
    Images and touch are left to the method. The state is plain lists (JSON in checkpoints),
    and evaluation uses the saved statistics without updating them.
    """

    def __init__(
        self, keys: tuple[str, ...], dims: dict[str, int], clip: float = 10.0, eps: float = 1e-8
    ) -> None:
        self.keys = tuple(k for k in keys if k in dims)
        self.clip, self.eps = clip, eps
        self.stats = {k: [np.zeros(dims[k]), np.ones(dims[k]), 1e-4] for k in self.keys}

    def update(self, obs: dict[str, np.ndarray]) -> None:
        for k in self.keys:
            x = np.asarray(obs[k], np.float64).reshape(-1, obs[k].shape[-1])
            mean, var, count = self.stats[k]
            b_mean, b_var, b_n = x.mean(0), x.var(0), x.shape[0]
            delta, tot = b_mean - mean, count + b_n
            m2 = var * count + b_var * b_n + delta**2 * count * b_n / tot
            self.stats[k] = [mean + delta * b_n / tot, m2 / tot, tot]

    def __call__(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """A copy of ``obs`` with the chosen keys normalised (float32)."""
        out = dict(obs)
        for k in self.keys:
            mean, var, _ = self.stats[k]
            z = (np.asarray(obs[k], np.float64) - mean) / np.sqrt(var + self.eps)
            out[k] = np.clip(z, -self.clip, self.clip).astype(np.float32)
        return out

    def state_dict(self) -> dict[str, Any]:
        return {
            "keys": list(self.keys),
            "clip": self.clip,
            "stats": {k: [m.tolist(), v.tolist(), c] for k, (m, v, c) in self.stats.items()},
        }

    def load_state_dict(self, s: dict[str, Any]) -> None:
        if list(s["keys"]) != list(self.keys):
            raise ValueError(
                f"observation normaliser keys {s['keys']} differ from {list(self.keys)}"
            )
        self.clip = float(s["clip"])
        self.stats = {
            k: [np.asarray(m), np.asarray(v), float(c)] for k, (m, v, c) in s["stats"].items()
        }


# ---------------------------------------------------------------------------------------------
# the update
# ---------------------------------------------------------------------------------------------
class NonFiniteLossError(NonFiniteLoss):
    """A loss term (or the gradient norm) became NaN/inf; raised BEFORE the optimizer step
    (a ``vitas.config.NonFiniteLoss``: exit code 3)."""

    def __init__(self, term: str, value: float, update_index: int) -> None:
        super().__init__(
            f"non-finite loss term {term!r} (= {value}) at minibatch update {update_index}; "
            "training stopped before applying this update"
        )
        self.term, self.value, self.update_index = term, value, update_index


@dataclass
class PPOHyper:
    """The update's hyper-parameters (a view of TrainConfig)."""

    update_epochs: int = 10
    minibatch_size: int = 512
    clip_coef: float = 0.2
    vf_coef: float = 0.5
    ent_coef: float = 0.0
    clip_vloss: bool = True
    norm_adv: bool = True
    max_grad_norm: float = 0.5
    target_kl: float | None = None
    grad_clip: str = "per_module"  # "per_module" | "global" (see ppo_update)
    segment_length: int = 0  # Method.minibatch_segment(): 0 shuffled samples, L > 0 segments


@dataclass
class Rollout:
    """One rollout, flattened to B = T x N samples (on CPU; images stay uint8).

    obs: {key: [B, ...]}; actions [B, A] (unclipped); logprobs, values, advantages, returns [B];
    env_index, time_step, episode_id [B] long (for BatchInfo). ``num_envs``: N, the samples
    are ordered t * N + n (rollout step t, environment n).
    """

    obs: dict[str, Tensor]
    actions: Tensor
    logprobs: Tensor
    values: Tensor
    advantages: Tensor
    returns: Tensor
    env_index: Tensor
    time_step: Tensor
    episode_id: Tensor
    num_envs: int = 1

    @property
    def size(self) -> int:
        return self.actions.shape[0]


def minibatch_indices(
    n: int, minibatch_size: int, generator: torch.Generator | None = None,
    num_envs: int = 1, segment_length: int = 0,
) -> list[Tensor]:
    """The sample indices of one epoch's minibatches (``minibatch_size`` each; a last partial
    minibatch is dropped).

    ``segment_length`` 0: a random permutation of the ``n`` samples. L > 0: the rollout of
    T = n / num_envs steps of ``num_envs`` environments (sample t * N + e) is cut into segments of
    L consecutive steps of one environment (a last shorter one where L does not divide T), the
    segments are shuffled and concatenated, so a minibatch holds whole segments when L divides
    the minibatch size (the time-contrastive ablation's temporal neighbours).
    """
    if segment_length <= 0:
        perm = torch.randperm(n, generator=generator)
    else:
        if num_envs < 1 or n % num_envs:
            raise ValueError(f"{n} samples are not a rollout of num_envs={num_envs} environments")
        steps = torch.arange(n // num_envs) * num_envs
        segs = [
            steps[s : s + segment_length] + e
            for e in range(num_envs)
            for s in range(0, len(steps), segment_length)
        ]
        order = torch.randperm(len(segs), generator=generator)
        perm = torch.cat([segs[i] for i in order.tolist()])
    return [perm[s : s + minibatch_size] for s in range(0, n - minibatch_size + 1, minibatch_size)]


def _check_finite(name: str, value: Tensor, update_index: int) -> None:
    if not torch.isfinite(value).all():
        raise NonFiniteLossError(name, float(value.detach().float().mean()), update_index)


def ppo_update(
    method: Method,
    policy: ActorCritic,
    optimizer: torch.optim.Optimizer,
    rollout: Rollout,
    hp: PPOHyper,
    update_index: int,
    device: torch.device,
    generator: torch.Generator | None = None,
    on_minibatch: Callable[[int], None] | None = None,
) -> tuple[dict[str, float], int]:
    """Run ``hp.update_epochs`` epochs of minibatch updates over ``rollout``.

    ``update_index`` is the number of minibatch updates done so far in the run; each minibatch
    uses ``update_index + 1`` (1-based) in its BatchInfo. Returns (mean of each logged scalar
    over the minibatches, new update_index). Raises NonFiniteLossError naming the term before
    any parameter is changed by a bad minibatch.
    """
    method.train()
    policy.train()
    if hp.grad_clip not in ("per_module", "global"):
        raise ValueError(f"grad_clip={hp.grad_clip!r} is invalid; allowed: per_module | global")
    # Gradient-norm clipping. "global": one norm over every parameter. "per_module" (default):
    # the method's parameters and the actor-critic heads are clipped separately, so large
    # auxiliary-loss gradients in the encoders (e.g. L_CON with lambda = 1) cannot shrink the
    # policy head's PPO step; the released code reaches the same effect with separate optimizers.
    groups = (
        [list(method.parameters()) + list(policy.parameters())]
        if hp.grad_clip == "global"
        else [list(method.parameters()), list(policy.parameters())]
    )
    n, mb = rollout.size, hp.minibatch_size
    sums: dict[str, float] = {}
    count = 0
    clipfracs: list[float] = []
    approx_kl = torch.zeros(())
    for _epoch in range(hp.update_epochs):
        batches = minibatch_indices(n, mb, generator, rollout.num_envs, hp.segment_length)
        for idx in batches:
            update_index += 1
            obs = {k: v[idx].to(device, non_blocking=True) for k, v in rollout.obs.items()}
            info = BatchInfo(
                update_index=update_index,
                env_index=rollout.env_index[idx].to(device),
                time_step=rollout.time_step[idx].to(device),
                episode_id=rollout.episode_id[idx].to(device),
            )
            out = method(obs, info)  # the ONE encoder forward of this minibatch
            dist = policy.dist(out.features)
            act = rollout.actions[idx].to(device)
            newlogp = dist.log_prob(act).sum(-1)
            entropy = dist.entropy().sum(-1).mean()
            newv = policy.value(out.features)

            logratio = newlogp - rollout.logprobs[idx].to(device)
            ratio = logratio.exp()
            with torch.no_grad():
                old_approx_kl = (-logratio).mean()
                approx_kl = ((ratio - 1) - logratio).mean()
                clipfracs.append(float(((ratio - 1.0).abs() > hp.clip_coef).float().mean()))

            adv = rollout.advantages[idx].to(device)
            if hp.norm_adv:
                adv = (adv - adv.mean()) / (adv.std() + 1e-8)
            # clipped surrogate objective
            pg1 = -adv * ratio
            pg2 = -adv * torch.clamp(ratio, 1 - hp.clip_coef, 1 + hp.clip_coef)
            policy_loss = torch.max(pg1, pg2).mean()

            ret = rollout.returns[idx].to(device)
            if hp.clip_vloss:
                oldv = rollout.values[idx].to(device)
                v_clipped = oldv + torch.clamp(newv - oldv, -hp.clip_coef, hp.clip_coef)
                value_loss = 0.5 * torch.max((newv - ret) ** 2, (v_clipped - ret) ** 2).mean()
            else:
                value_loss = 0.5 * ((newv - ret) ** 2).mean()

            # Eq. (8): L_PPO + the method's named (already weighted) auxiliary terms
            terms = {"policy_loss": policy_loss, "value_loss": value_loss, "entropy": entropy}
            terms.update(out.losses)
            for name, val in terms.items():
                _check_finite(name, val, update_index)
            loss = (
                policy_loss - hp.ent_coef * entropy + hp.vf_coef * value_loss + out.total_aux_loss
            )

            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            norms = [nn.utils.clip_grad_norm_(g, hp.max_grad_norm) for g in groups if g]
            grad_norm = torch.stack(norms).pow(2).sum().sqrt()  # norm over all, before clipping
            _check_finite("grad_norm", grad_norm, update_index)
            optimizer.step()

            logged = {
                **{k: float(v.detach()) for k, v in terms.items()},
                **{k: float(v.detach()) for k, v in out.metrics.items()},
                "total_loss": float(loss.detach()),
                "approx_kl": float(approx_kl),
                "old_approx_kl": float(old_approx_kl),
                "grad_norm": float(grad_norm),
                "grad_norm_heads": float(norms[-1]),
                "log_std": float(policy.actor_logstd.detach().mean()),
            }
            for k, v in logged.items():
                sums[k] = sums.get(k, 0.0) + v
            count += 1
            if on_minibatch is not None:
                on_minibatch(update_index)
        if hp.target_kl is not None and float(approx_kl) > hp.target_kl:
            break
    stats = {k: v / max(count, 1) for k, v in sums.items()}
    stats["clipfrac"] = float(np.mean(clipfracs)) if clipfracs else 0.0
    var_y = float(rollout.returns.var())
    stats["explained_variance"] = (
        float("nan")
        if var_y == 0
        else 1.0 - float((rollout.returns - rollout.values).var()) / var_y
    )
    stats["minibatch_updates"] = float(count)
    return stats, update_index
