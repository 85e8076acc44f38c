"""HRSSM: spatio-temporally masked inputs, latent reconstruction and bisimulation.

Paper: Sun et al., "Learning Latent Dynamic Robust Representations for World Models" (ICML 2024,
"Hybrid RSSM"; code bit1029public/HRSSM). The paper's text was not available beyond its
abstract, so what is implemented is the code's behaviour as specified in docs/methods/hrssm.md:

- cube masking of the online input: 6x6 cells, blocks of 4 time steps, half of the cells per
  block, one mask for the whole batch (item 2);
- target encoder, target RSSM and target continuous head `Wbar_c`, EMA copies (items 1, 4, 8);
- latent reconstruction `L_mbr = || n(W_c feat) - n(Wbar_c featbar) ||^2` (item 5, `mbr`);
- SimSR bisimulation `Huber(D - sg(T))` with `D_ij = 1 - u_i . ubar_j` and
  `T_ij = |r_i - r_j| + gamma (1 - p_i . pbar_j)` (item 6, `simsr`);
- imagination (and the replay write-back) from the target posteriors (item 9).

As docs/methods/hrssm.md prescribes, only HRSSM's representation learning is ported; the backbone
(size, LaProp, REINFORCE actor, repval, KL scales 1.0/0.1) is the shared one. HRSSM's own
backbone values (`dyn_scale 0.5`, deter 512, Adam, dynamics-backprop actor, ...) are listed there
and deliberately not used.
"""

from __future__ import annotations

import copy

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from phbench.agent import Batch, WorldModelAgent, WorldModelPass
from phbench.config_schema import EMA_RATE, integer, number
from phbench.nets.layers import ema_update_, init_backbone_
from phbench.nets.rssm import State

DEVIATIONS: tuple[str, ...] = (
    "backbone swap: HRSSM's representation learning on R2-Dreamer's backbone (block GRU, "
    "LaProp, REINFORCE actor, repval) instead of its dreamerv3-torch one (deter 512, Adam, "
    "dynamics-backprop actor): docs/methods/hrssm.md, Deviations",
    "KL dyn scale 1.0 (the shared backbone's) instead of HRSSM's 0.5: "
    "docs/methods/hrssm.md, Deviations",
    "a window starts from the latent stored in the replay (zeros at episode starts), not from "
    "HRSSM's learned initial state tanh(W): docs/methods/hrssm.md, Deviations",
    "SimSR's pairwise cosine matrices are computed inside the update's autocast region (bf16 / "
    "fp16 matmuls under mixed precision, fp32 inputs): docs/methods/hrssm.md, Deviations",
    "the target posteriors (imagination start states) are the latents written back to the "
    "replay: docs/methods/hrssm.md, Deviations",
)


def cube_mask(length: int, height: int, width: int, grid: int, block: int, ratio: float) -> Tensor:
    """Spatio-temporal cube mask: per block of `block` steps, int(ratio * grid^2) cells of a
    grid x grid partition of the image, upsampled (nearest) to pixels; 1 = masked.

    A trailing partial block (length not a multiple of `block`) gets a mask of its own.
    Shapes: -> (length, height, width) float in {0, 1}.
    """
    blocks = -(-length // block)
    cells = grid * grid
    chosen = torch.rand(blocks, cells).argsort(-1)[:, : int(ratio * cells)]  # exact count
    mask = torch.zeros(blocks, cells).scatter_(1, chosen, 1.0).reshape(blocks, 1, grid, grid)
    mask = F.interpolate(mask, size=(height, width), mode="nearest")[:, 0]  # (blocks, H, W)
    return mask.repeat_interleave(block, 0)[:length]


def unit(x: Tensor) -> Tensor:
    """n(x) = x / max(||x||, 1e-3) over the last dim (HRSSM's normalisation)."""
    return F.normalize(x.float(), dim=-1, eps=1e-3)


def cosine_distance(x: Tensor, y: Tensor) -> Tensor:
    """1 - n(x_i) . n(y_j) for all pairs. Shapes: (N, F), (M, F) -> (N, M)."""
    return 1.0 - unit(x) @ unit(y).T


@torch.no_grad()
def simsr_target(
    next_prior: Tensor, next_target_prior: Tensor, reward: Tensor, discount: float
) -> Tensor:
    """T_ij = |r_i - r_j| + gamma (1 - p_i . pbar_j). Shapes: (N, F), (N, F), (N,) -> (N, N)."""
    reward = reward.float()
    return (reward[:, None] - reward[None, :]).abs() + discount * cosine_distance(
        next_prior, next_target_prior
    )


def simsr_loss(
    feat: Tensor,
    target_feat: Tensor,
    next_prior: Tensor,
    next_target_prior: Tensor,
    reward: Tensor,
    discount: float,
) -> Tensor:
    """mean_ij Huber_1(D_ij - sg(T_ij)), D_ij = 1 - u_i . ubar_j; only `feat` needs gradient.

    Shapes: feat, target_feat, next_prior, next_target_prior (N, F), reward (N,) -> scalar.
    """
    distance = cosine_distance(feat, target_feat.detach())  # (N, N)
    target = simsr_target(next_prior, next_target_prior, reward, discount)
    return F.huber_loss(distance, target, delta=1.0)


CONFIG_RULES = {  # its keys under `method.` (phbench.config_schema)
    "mask_ratio": number(0.0, below=1.0),
    "patch_size": integer(1),
    "mask_block": integer(1),
    "cont_dim": integer(1),
    "ema_fraction": EMA_RATE,
    "simsr_discount": number(0.0, below=1.0),
}


class HRSSM(WorldModelAgent):
    """World model trained on masked inputs against an EMA target branch on clean inputs."""

    def __init__(
        self,
        *,
        mask_ratio: float,
        patch_size: int,
        mask_block: int,
        cont_dim: int,
        ema_fraction: float,
        simsr_discount: float,
        **base,
    ) -> None:
        super().__init__(**base)
        self.mask_ratio, self.mask_block = mask_ratio, mask_block
        self.mask_grid = self.obs_shape[1] // patch_size  # 64 // 10 = 6 cells per side
        self.ema_fraction, self.simsr_discount = ema_fraction, simsr_discount
        # W_c: the continuous part of the hybrid state, the latent-reconstruction space.
        self.continuous_head = nn.Linear(self.feat_dim, cont_dim, bias=False)
        init_backbone_(self.continuous_head)
        self.target_encoder = copy.deepcopy(self.encoder).requires_grad_(False)
        self.target_dynamics = copy.deepcopy(self.dynamics).requires_grad_(False)
        self.target_continuous_head = copy.deepcopy(self.continuous_head).requires_grad_(False)

    # -- hooks -----------------------------------------------------------------------------------
    def online_images(self, batch: Batch) -> Tensor:
        """Cube-masked images for the online encoder. (B, T, C, H, W) float in 0..255.

        Masked pixels take HRSSM's value 0 in its centred image space, i.e. 0.5 in [0, 1]: 127.5
        in the 0..255 range the encoder expects (it divides by 255 itself).
        """
        _, T, _, H, W = batch.image.shape
        mask = cube_mask(T, H, W, self.mask_grid, self.mask_block, self.mask_ratio)
        mask = mask.to(batch.image.device)[None, :, None]  # (1, T, 1, H, W): same for all B
        return batch.image.float() * (1 - mask) + 127.5 * mask

    @torch.no_grad()
    def target_branch(self, batch: Batch, wm: WorldModelPass) -> dict[str, Tensor | State]:
        """Target posterior and one-step target prior on clean images, cached in wm.extras.

        ```
        target posterior  zbar_t  ~ qbar(. | h_t, Enc_bar(o_t))        h_t: online posterior
        target prior      hbar_t  = fbar(h_{t-1}, zbar_{t-1}, action[:, t])   (zeros at is_first)
                          zpbar_t ~ pbar(. | hbar_t)
        ```
        `action[:, t]` led to o_t (replay alignment), the same input the online core used.
        Shapes: -> target_post State (B, T, ...), target_feat, target_prior_feat (B, T, F).
        """
        if "target_post" in wm.extras:
            return wm.extras
        target = self.target_dynamics
        deter = wm.post.deter.detach()  # (B, T, D)
        embed = self.target_encoder(batch.image)  # (B, T, E), clean images
        stoch = target.sample(target.post_logits(deter, target.post_embed(embed))).to(deter.dtype)
        post = State(deter, stoch)
        # The state before step 0 is the stored context latent, as in the online rollout.
        prev_deter = torch.cat([batch.init.deter[:, None].to(deter.dtype), deter[:, :-1]], 1)
        prev_stoch = torch.cat([batch.init.stoch[:, None].to(deter.dtype), stoch[:, :-1]], 1)
        keep = (~batch.is_first.bool()).to(deter.dtype)[..., None]  # (B, T, 1)
        prior_deter = target.core(
            (prev_deter * keep).flatten(0, 1),
            (prev_stoch * keep[..., None]).flatten(0, 1),
            (batch.action * keep).flatten(0, 1),
        ).reshape(deter.shape)  # (B, T, D)
        prior_stoch = target.sample(target.prior_logits(prior_deter)).to(deter.dtype)
        wm.extras.update(
            target_post=post,
            target_feat=target.feat(post),
            target_prior_feat=target.feat(State(prior_deter, prior_stoch)),
        )
        return wm.extras

    def representation_losses(self, batch: Batch, wm: WorldModelPass) -> dict[str, Tensor]:
        extras = self.target_branch(batch, wm)
        target_feat, target_prior_feat = extras["target_feat"], extras["target_prior_feat"]
        with torch.no_grad():  # online prior sample z^p_t ~ p(. | h_t): only enters sg(T)
            prior_stoch = self.dynamics.sample(wm.prior_logits).to(wm.feat.dtype)
            prior_feat = self.dynamics.feat(State(wm.post.deter, prior_stoch))  # (B, T, F)
            target_cont = unit(self.target_continuous_head(target_feat))
        mbr = (unit(self.continuous_head(wm.feat)) - target_cont).square().sum(-1).mean()
        # Pairs over t = 0..T-2: state t with its successor's priors and the reward of step t.
        simsr = simsr_loss(
            wm.feat[:, :-1].flatten(0, 1),
            target_feat[:, :-1].flatten(0, 1),
            prior_feat[:, 1:].flatten(0, 1),
            target_prior_feat[:, 1:].flatten(0, 1),
            batch.reward[:, :-1].flatten(),
            self.simsr_discount,
        )
        return {"mbr": mbr, "simsr": simsr}

    def imagination_start(self, batch: Batch, wm: WorldModelPass) -> State:
        # HRSSM imagines from the clean-input target posteriors (zbar_t, h_t); they are also the
        # latents written back to the replay, being closest to what acting sees.
        return self.target_branch(batch, wm)["target_post"]

    @torch.no_grad()
    def on_update_end(self, metrics: dict[str, Tensor]) -> None:
        ema_update_(self.target_encoder, self.encoder, self.ema_fraction)
        ema_update_(self.target_dynamics, self.dynamics, self.ema_fraction)
        ema_update_(self.target_continuous_head, self.continuous_head, self.ema_fraction)
