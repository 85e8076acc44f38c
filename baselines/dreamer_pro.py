"""DreamerPro: prototypical representations from augmented views, without reconstruction.

Paper: Deng, Jang, Ahn, "DreamerPro: Reconstruction-Free Model-Based Reinforcement Learning with
Prototypical Representations" (ICML 2022), as reproduced in the R2-Dreamer code base
(NM512/r2dreamer, `rep_loss: dreamerpro`); values from docs/methods/dreamer_pro.md. Implemented:

- SwAV swapped-prediction loss between two random-shift views (paper Eq. 3-4, `swav`);
- temporal loss, the latent feature of a view predicting that view's EMA assignment (Eq. 5, `temp`);
- unit-norm penalties on both projections (`norm`);
- Sinkhorn-Knopp targets (eps 0.05, 3 iterations) from an EMA encoder and EMA projection.

KL, reward, continue, actor-critic and repval losses use the unaugmented batch (the card); the
augmented 2B pass runs inside `representation_losses` through the shared encoder and RSSM. The
original TF agent differs (whole world model on the augmented batch, DreamerV2 backbone, Sinkhorn
eps 0.0125 on DMC); docs/methods/dreamer_pro.md lists those and they are deliberately not used.
"""

from __future__ import annotations

import copy
import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from phbench.agent import Batch, WorldModelAgent, WorldModelPass
from phbench.config_schema import EMA_RATE, integer, number
from phbench.nets.layers import ema_update_
from phbench.nets.rssm import State

DEVIATIONS: tuple[str, ...] = (
    "follows the R2-Dreamer reproduction, not the original TF2 agent: R2-Dreamer's backbone "
    "instead of DreamerV2's, and only the prototype losses see the augmented 2B batch (KL, "
    "reward, continue and actor-critic use the clean batch): docs/methods/dreamer_pro.md, "
    "Deviations",
    "Sinkhorn eps 0.05 (R2-Dreamer's reproduction) instead of the original DMC config's 0.0125: "
    "docs/methods/dreamer_pro.md, Deviations",
)


def random_shift(image: Tensor, offset: Tensor, pad: int) -> Tensor:
    """Translate each sequence by an integer offset: replicate-pad, then crop, bilinearly sampled.

    `offset` holds (dy, dx) in {0..2*pad} per sequence; `pad` is the identity. The same offset
    applies at every time step of a sequence (DreamerPro's `same_across_time`). Sampling is
    bilinear at pixel centres, which for integer offsets reproduces the padded pixels exactly.
    Shapes: image (B, T, C, H, W) float, offset (B, 2) -> (B, T, C, H, W).
    """
    B, T, C, H, W = image.shape
    assert offset.shape == (B, 2), offset.shape
    padded = F.pad(image.reshape(B * T, C, H, W), (pad, pad, pad, pad), mode="replicate")
    Hp, Wp = H + 2 * pad, W + 2 * pad
    # Output pixel (i, j) reads padded pixel (i + dy, j + dx); grid_sample wants that pixel's
    # centre in [-1, 1] coordinates (align_corners=False): (2 * index + 1) / size - 1.
    rows = torch.arange(H, device=image.device, dtype=image.dtype)
    cols = torch.arange(W, device=image.device, dtype=image.dtype)
    offset = offset.to(image.dtype).repeat_interleave(T, 0)  # (B*T, 2), constant over time
    y = (2 * (rows[None, :] + offset[:, :1]) + 1) / Hp - 1  # (B*T, H)
    x = (2 * (cols[None, :] + offset[:, 1:]) + 1) / Wp - 1  # (B*T, W)
    grid = torch.stack(torch.broadcast_tensors(x[:, None, :], y[:, :, None]), -1)  # (B*T, H, W, 2)
    shifted = F.grid_sample(
        padded, grid, mode="bilinear", padding_mode="zeros", align_corners=False
    )
    return shifted.reshape(B, T, C, H, W)


@torch.no_grad()
def sinkhorn(scores: Tensor, eps: float, iters: int) -> Tensor:
    """Equal-partition soft assignments of n samples to K prototypes (Sinkhorn-Knopp).

    Starts from a softmax over all K*n entries of scores / eps, then `iters` times makes every
    prototype's total 1/K and every sample's total 1/n; finally scales samples to sum to 1.
    Computed in log space and fp32 (scores / 0.05 overflows exp otherwise).
    Shapes: scores (n, K) -> Q (n, K), rows summing to 1, columns to about n/K.
    """
    n, K = scores.shape
    log_q = F.log_softmax((scores.float() / eps).flatten(), 0).reshape(n, K)
    for _ in range(iters):
        log_q = log_q - torch.logsumexp(log_q, 0, keepdim=True) - math.log(K)  # prototypes
        log_q = log_q - torch.logsumexp(log_q, 1, keepdim=True) - math.log(n)  # samples
    return torch.exp(log_q + math.log(n))


CONFIG_RULES = {  # its keys under `method.` (phbench.config_schema)
    "num_prototypes": integer(1),
    "proto_dim": integer(1),
    "temperature": number(above=0.0),
    "sinkhorn_eps": number(above=0.0),
    "sinkhorn_iters": integer(1),
    "ema_fraction": EMA_RATE,
    "freeze_prototypes_updates": integer(0),
    "warm_up": integer(0),
    "shift_pad": integer(0),
}


class DreamerPro(WorldModelAgent):
    """World model trained by matching prototype assignments of two augmented views."""

    def __init__(
        self,
        *,
        num_prototypes: int,
        proto_dim: int,
        temperature: float,
        sinkhorn_eps: float,
        sinkhorn_iters: int,
        ema_fraction: float,
        freeze_prototypes_updates: int,
        warm_up: int,
        shift_pad: int,
        **base,
    ) -> None:
        super().__init__(**base)
        self.temperature, self.sinkhorn_eps, self.sinkhorn_iters = (
            temperature,
            sinkhorn_eps,
            sinkhorn_iters,
        )
        self.ema_fraction, self.freeze_prototypes_updates = ema_fraction, freeze_prototypes_updates
        self.warm_up, self.shift_pad = warm_up, shift_pad
        # Prototypes ~ N(0, 1), unit rows from the start so that re-normalising at the end of
        # each update equals the reference's re-normalisation at the start of the next.
        self.prototypes = nn.Parameter(F.normalize(torch.randn(num_prototypes, proto_dim), dim=-1))
        # PyTorch default init for both projections, not the backbone's (see the card).
        self.obs_proj = nn.Linear(self.encoder.out_dim, proto_dim)
        self.feat_proj = nn.Linear(self.feat_dim, proto_dim)
        # The copies made here are the reference's hard copy at its first update (both copy the
        # same initial weights); after that, EMA steps at the end of every update.
        self.ema_encoder = copy.deepcopy(self.encoder).requires_grad_(False)
        self.ema_obs_proj = copy.deepcopy(self.obs_proj).requires_grad_(False)
        # Counts EMA updates including that first hard copy (the reference's counter reads n + 1
        # during update n); a buffer, so the prototype freeze survives checkpoints.
        self.register_mirrored("ema_updates", 1, torch.long)

    # -- augmentation and targets --------------------------------------------------------------
    @torch.no_grad()
    def augment(self, batch: Batch) -> Tensor:
        """Two independently shifted copies of every sequence: views 1 and 2 are the halves.

        Shapes: batch.image (B, T, C, H, W) uint8 -> (2B, T, C, H, W) float in 0..255 (the
        encoder divides by 255, so no re-quantisation is needed).
        """
        image = batch.image.float().repeat(2, 1, 1, 1, 1)
        offset = torch.randint(0, 2 * self.shift_pad + 1, (image.shape[0], 2), device=image.device)
        return random_shift(image, offset, self.shift_pad)

    def prototype_log_probs(self, x: Tensor, prototypes: Tensor) -> Tensor:
        """log softmax over prototypes of cosine scores / tau. (N, P), (K, P) -> (N, K)."""
        return F.log_softmax(F.normalize(x, dim=-1) @ prototypes.T / self.temperature, -1)

    # -- hooks -----------------------------------------------------------------------------------
    def representation_losses(self, batch: Batch, wm: WorldModelPass) -> dict[str, Tensor]:
        B, T = batch.shape
        image = self.augment(batch)  # (2B, T, C, H, W)
        action, is_first = batch.action.repeat(2, 1, 1), batch.is_first.repeat(2, 1)
        init = State(batch.init.deter.repeat(2, 1), batch.init.stoch.repeat(2, 1, 1))
        embed = self.encoder(image)  # (2B, T, E), with gradient
        post, _ = self.dynamics.observe(embed, action, is_first, init)
        feat = self.dynamics.feat(post)  # (2B, T, F)
        obs_proj = self.obs_proj(embed).float()  # (2B, T, P)
        feat_proj = self.feat_proj(feat).float()
        with torch.no_grad():
            target = F.normalize(self.ema_obs_proj(self.ema_encoder(image)).float(), dim=-1)

        # Scores drop the first `warm_up` steps, whose latent has seen little context.
        w = self.warm_up
        prototypes = F.normalize(self.prototypes.float(), dim=-1)
        obs_logp = self.prototype_log_probs(obs_proj[:, w:].flatten(0, 1), prototypes)  # (2n, K)
        feat_logp = self.prototype_log_probs(feat_proj[:, w:].flatten(0, 1), prototypes)
        target_scores = target[:, w:].flatten(0, 1) @ prototypes.detach().T  # (2n, K)
        view1, view2 = target_scores.chunk(2)  # rows are (sequence, time): first B are view 1
        q1 = sinkhorn(view1, self.sinkhorn_eps, self.sinkhorn_iters)  # one Sinkhorn per view
        q2 = sinkhorn(view2, self.sinkhorn_eps, self.sinkhorn_iters)
        obs_logp1, obs_logp2 = obs_logp.chunk(2)
        swav = -0.5 * (q2 * obs_logp1).sum(-1).mean() - 0.5 * (q1 * obs_logp2).sum(-1).mean()
        temp = -(torch.cat([q1, q2]) * feat_logp).sum(-1).mean()
        # The norm penalties cover every step, warm-up included (as in the reference).
        norm = (obs_proj.norm(dim=-1) - 1).square().mean() + (
            feat_proj.norm(dim=-1) - 1
        ).square().mean()
        assert obs_logp.shape[0] == 2 * B * (T - w), obs_logp.shape
        return {"swav": swav, "temp": temp, "norm": norm}

    def prototypes_frozen(self) -> bool:
        """True during the first `freeze_prototypes_updates` updates (prototype gradient zeroed)."""
        return self.host("ema_updates") < self.freeze_prototypes_updates

    def adjust_gradients(self) -> None:
        # Zeroed, not removed: the prototypes stay in the optimiser so LaProp's step count and
        # moments evolve as in the reference (docs/methods/dreamer_pro.md).
        if self.prototypes_frozen() and self.prototypes.grad is not None:
            self.prototypes.grad.zero_()

    @torch.no_grad()
    def on_update_end(self, metrics: dict[str, Tensor]) -> None:
        self.prototypes.copy_(F.normalize(self.prototypes, dim=-1))
        ema_update_(self.ema_encoder, self.encoder, self.ema_fraction)
        ema_update_(self.ema_obs_proj, self.obs_proj, self.ema_fraction)
        self.set_mirrored("ema_updates", self.host("ema_updates") + 1)
