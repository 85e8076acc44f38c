"""Actor-critic learned in imagination (docs/backbone.md §7-§8).

Imagination runs entirely without a graph (the reference's "frozen views"): no actor-critic loss
can push gradient into the world model, and the actor/critic losses re-evaluate their nets on the
detached imagined features.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from phbench.nets.dists import BoundedNormal, TwoHot
from phbench.nets.layers import MLP, ema_update_
from phbench.nets.rssm import RSSM, State


def lambda_returns(reward: Tensor, cont: Tensor, value: Tensor, gamma: float, lam: float) -> Tensor:
    """TD(lambda) returns of an imagined trajectory, bootstrapped with the last value.

    R_tau = r_{tau+1} + gamma c_{tau+1} [(1 - lam) v_{tau+1} + lam R_{tau+1}], R_L := v_L.
    Shapes: reward, cont, value (N, L+1) for states s_0..s_L -> returns (N, L) for tau = 0..L-1.
    """
    discount = gamma * cont[:, 1:]  # (N, L)
    next_return = value[:, -1]
    returns = []
    for tau in reversed(range(reward.shape[1] - 1)):
        next_return = reward[:, tau + 1] + discount[:, tau] * (
            (1 - lam) * value[:, tau + 1] + lam * next_return
        )
        returns.append(next_return)
    return torch.stack(returns[::-1], 1)


class ReturnNormalizer(nn.Module):
    """EMA of the 5% / 95% return quantiles; scale = max(1, q95 - q05) (docs/backbone.md §7.6)."""

    def __init__(self, decay: float = 0.99, low: float = 0.05, high: float = 0.95) -> None:
        super().__init__()
        self.decay = decay
        self.register_buffer("quantiles", torch.zeros(2))
        self.register_buffer("levels", torch.tensor([low, high]), persistent=False)

    @torch.no_grad()
    def update(self, returns: Tensor) -> Tensor:
        """Update with a batch of returns (any shape); return the current scale (scalar)."""
        q = torch.quantile(returns.float().flatten(), self.levels)
        self.quantiles.mul_(self.decay).add_((1 - self.decay) * q)
        return (self.quantiles[1] - self.quantiles[0]).clamp(min=1.0)


@dataclass
class Imagination:
    """An imagined rollout of L+1 states from N start states.

    Shapes: feat (N, L+1, F), action (N, L+1, A) (the last is sampled and unused),
    reward/cont/value/slow_value (N, L+1), returns (N, L), weight (N, L).
    """

    feat: Tensor
    state: State
    action: Tensor
    reward: Tensor
    cont: Tensor
    value: Tensor
    slow_value: Tensor
    returns: Tensor
    weight: Tensor


class ActorCritic(nn.Module):
    """Bounded-normal actor, two-hot critic with a slow EMA target, and their losses."""

    def __init__(
        self,
        feat_dim: int,
        act_dim: int,
        *,
        units: int,
        actor_layers: int = 3,
        critic_layers: int = 3,
        horizon: int = 15,
        gamma_horizon: float = 333.0,
        lam: float = 0.95,
        entropy: float = 3e-4,
        slow_fraction: float = 0.02,
        min_std: float = 0.1,
        max_std: float = 1.0,
    ) -> None:
        super().__init__()
        self.actor = MLP(feat_dim, units, actor_layers, 2 * act_dim, outscale=0.01)
        self.critic = MLP(feat_dim, units, critic_layers, 255, outscale=0.0)
        self.slow_critic = copy.deepcopy(self.critic).requires_grad_(False)
        self.twohot = TwoHot()
        self.return_norm = ReturnNormalizer()
        self.horizon, self.lam, self.entropy_scale = horizon, lam, entropy
        self.gamma = 1.0 - 1.0 / gamma_horizon
        self.slow_fraction = slow_fraction
        self.min_std, self.max_std = min_std, max_std

    def policy(self, feat: Tensor) -> BoundedNormal:
        return BoundedNormal(self.actor(feat), self.min_std, self.max_std)

    def critic_log_probs(self, feat: Tensor) -> Tensor:
        """The critic's log bin probabilities (..., 255) in fp32: `TwoHot.log_prob(logits, y)`
        is `(encode(y) * critic_log_probs).sum(-1)`; both critic losses score two targets
        against one log-softmax."""
        return F.log_softmax(self.critic(feat).float(), -1)

    @torch.no_grad()
    def update_slow_critic(self) -> None:
        """theta_slow <- f theta + (1 - f) theta_slow, once per update (at its start)."""
        ema_update_(self.slow_critic, self.critic, self.slow_fraction)

    @torch.no_grad()
    def imagine(
        self, dynamics: RSSM, start: State, reward_head: nn.Module, continue_head: nn.Module
    ) -> Imagination:
        """Roll out the actor in the prior from `start` (N, ...) for `horizon` steps, no graph."""
        state = start.detach()
        feats, states, actions = [], [], []
        for tau in range(self.horizon + 1):
            feat = dynamics.feat(state)
            action = self.policy(feat).rsample()
            feats.append(feat)
            states.append(state)
            actions.append(action)
            if tau < self.horizon:
                state = dynamics.img_step(state, action)
        feat = torch.stack(feats, 1)  # (N, L+1, F)
        stacked = State(
            torch.stack([s.deter for s in states], 1), torch.stack([s.stoch for s in states], 1)
        )
        reward = self.twohot.mean(reward_head(feat))
        cont = torch.sigmoid(continue_head(feat).squeeze(-1).float())
        value = self.twohot.mean(self.critic(feat))
        slow_value = self.twohot.mean(self.slow_critic(feat))
        returns = lambda_returns(reward, cont, value, self.gamma, self.lam)  # (N, L)
        # w_tau = prod_{j<=tau} gamma c_j (the reference includes j = 0; docs/backbone.md §7.5).
        weight = torch.cumprod(self.gamma * cont, 1)[:, :-1]
        return Imagination(
            feat, stacked, torch.stack(actions, 1), reward, cont, value, slow_value, returns, weight
        )

    def losses(self, imag: Imagination) -> tuple[dict[str, Tensor], dict[str, Tensor]]:
        """REINFORCE policy loss and two-hot critic loss on the rollout; (losses, metrics)."""
        feat = imag.feat[:, :-1]  # (N, L, F), already detached
        scale = self.return_norm.update(imag.returns)
        advantage = (imag.returns - imag.value[:, :-1]) / scale
        policy = self.policy(feat)
        log_prob = policy.log_prob(imag.action[:, :-1])
        entropy = policy.entropy()
        policy_loss = -(imag.weight * (log_prob * advantage + self.entropy_scale * entropy)).mean()
        log_probs = self.critic_log_probs(feat)
        value_loss = -(
            imag.weight
            * (
                (self.twohot.encode(imag.returns) * log_probs).sum(-1)
                + (self.twohot.encode(imag.slow_value[:, :-1]) * log_probs).sum(-1)
            )
        ).mean()
        metrics = {
            "ac/return_scale": scale,
            "ac/entropy": entropy.mean().detach(),
            "ac/imag_reward": imag.reward.mean(),
            "ac/imag_return": imag.returns.mean(),
            "ac/action_std": policy.stddev.mean().detach(),
        }
        return {"policy": policy_loss, "value": value_loss}, metrics

    def replay_value_loss(
        self, feat: Tensor, reward: Tensor, is_last: Tensor, is_terminal: Tensor, bootstrap: Tensor
    ) -> Tensor:
        """Replay-feature critic loss, lambda-returns over the real sequence (docs/backbone.md §8).

        `feat` keeps its graph, so the world model receives this gradient. `bootstrap` is R_0 of
        the imagination started at each batch step. Shapes: feat (B, T, F), reward, is_last,
        is_terminal, bootstrap (B, T) -> scalar.
        """
        with torch.no_grad():
            not_terminal = 1.0 - is_terminal.float()
            lam = self.lam * (1.0 - is_last.float())
            target = bootstrap[:, -1]
            targets = []
            for t in reversed(range(feat.shape[1] - 1)):
                target = reward[:, t + 1] + self.gamma * not_terminal[:, t + 1] * (
                    (1 - lam[:, t + 1]) * bootstrap[:, t + 1] + lam[:, t + 1] * target
                )
                targets.append(target)
            targets = torch.stack(targets[::-1], 1)  # (B, T-1)
            slow = self.twohot.mean(self.slow_critic(feat[:, :-1].detach()))
        log_probs = self.critic_log_probs(feat[:, :-1])
        mask = 1.0 - is_last[:, :-1].float()
        loss = -(
            (self.twohot.encode(targets) * log_probs).sum(-1)
            + (self.twohot.encode(slow) * log_probs).sum(-1)
        )
        return (mask * loss).mean()
