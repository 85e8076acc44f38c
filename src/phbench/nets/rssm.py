"""Recurrent state-space model with a block GRU and discrete latents (docs/backbone.md §4).

State: deter h (B, D) and stoch z (B, S, K) one-hot. feat = [flatten(z), h], F = S*K + D.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from phbench.nets.layers import MLP, BlockLinear, RMSNorm, init_backbone_, trunc_normal_


@dataclass
class State:
    """A latent state; leading dims are free: deter (..., D), stoch (..., S, K)."""

    deter: Tensor
    stoch: Tensor

    def detach(self) -> State:
        return State(self.deter.detach(), self.stoch.detach())

    def flatten(self) -> State:
        """Merge all leading dims: (B, T, ...) -> (B*T, ...)."""
        return State(
            self.deter.reshape(-1, self.deter.shape[-1]),
            self.stoch.reshape(-1, *self.stoch.shape[-2:]),
        )


def _vectorised_exponential_is_exact() -> bool:
    """Whether `-log1p(-U)` of float64 uniforms U reproduces CPU `exponential_` bit for bit.

    PyTorch's CPU `exponential_` draws one float64 uniform per element, in order, from the
    generator and returns `-log1p(-u)`, computed serially; the same numbers come out of one
    vectorised `uniform_` and `log1p` ~4x faster (6.4 -> 1.5 ms for the imagination's 256 x 32
    x 16 draw). Checked once, at import, on a private generator (no global draws), so another
    PyTorch version that draws differently falls back to `exponential_`."""
    draws = []
    for vectorised in (False, True):
        generator = torch.Generator().manual_seed(20_240_611)
        if vectorised:
            uniform = torch.empty(65_536, dtype=torch.float64).uniform_(generator=generator)
            draws.append(uniform.neg_().log1p_().neg_().float())
        else:
            draws.append(torch.empty(65_536).exponential_(generator=generator))
    return torch.equal(*draws)


VECTORISED_EXPONENTIAL = _vectorised_exponential_is_exact()


def exponential_noise(like: Tensor) -> Tensor:
    """Standard exponential numbers shaped like `like` (contiguous): the numbers
    `torch.empty_like(like).exponential_()` draws, from the same generator state, and leaving it
    in the same state; for float32 on CPU computed by the vectorised equivalent when exact (in
    float64 the vectorised log1p can differ from the serial one in the last bit)."""
    if like.device.type == "cpu" and like.dtype == torch.float32 and VECTORISED_EXPONENTIAL:
        uniform = torch.empty(like.shape, dtype=torch.float64).uniform_()
        return uniform.neg_().log1p_().neg_().float()
    return torch.empty_like(like, memory_format=torch.contiguous_format).exponential_()


def scale_action(action: Tensor) -> Tensor:
    """a / max(|a|, 1) with the divisor under stop-gradient (docs/backbone.md §3)."""
    return action / action.abs().clamp(min=1.0).detach()


class RSSM(nn.Module):
    """Block-GRU RSSM with straight-through Gumbel-softmax categorical latents and 1% unimix."""

    def __init__(
        self,
        embed_dim: int,
        act_dim: int,
        *,
        stoch: int,
        classes: int,
        deter: int,
        hidden: int,
        blocks: int,
        img_layers: int,
        obs_layers: int,
        unimix: float,
    ) -> None:
        super().__init__()
        self.stoch, self.classes, self.deter_dim, self.blocks = stoch, classes, deter, blocks
        self.unimix = unimix
        self.feat_dim = stoch * classes + deter
        # GRU input projections of h, z, a (each Linear -> RMSNorm -> SiLU to `hidden`).
        self.in_deter = MLP(deter, hidden, 1)
        self.in_stoch = MLP(stoch * classes, hidden, 1)
        self.in_action = MLP(act_dim, hidden, 1)
        per_block = deter // blocks + 3 * hidden
        self.gru_hidden = BlockLinear(blocks * per_block, deter, blocks)
        self.gru_norm = RMSNorm(deter)
        self.gru_gates = BlockLinear(deter, 3 * deter, blocks)
        self.prior_net = MLP(deter, hidden, img_layers, stoch * classes)
        # The posterior's first layer acts on [h, e]; it is split into an h part and an e part
        # so the e part can be applied to the whole sequence at once, outside the time loop.
        self.post_deter = nn.Linear(deter, hidden)
        self.post_embed = nn.Linear(embed_dim, hidden, bias=False)
        for layer in (self.post_deter, self.post_embed):
            trunc_normal_(layer.weight, deter + embed_dim)  # fan-in of the concatenated layer
        nn.init.zeros_(self.post_deter.bias)
        self.post_rest = nn.Sequential(RMSNorm(hidden), nn.SiLU())
        self.post_extra = MLP(hidden, hidden, obs_layers - 1)
        self.post_out = nn.Linear(hidden, stoch * classes)
        init_backbone_(self.post_out)

    # -- state helpers -----------------------------------------------------------------------
    def initial(self, batch: int, device: torch.device | None = None) -> State:
        """Zero initial state (the reference's effective initial state, docs/backbone.md §4)."""
        return State(
            torch.zeros(batch, self.deter_dim, device=device),
            torch.zeros(batch, self.stoch, self.classes, device=device),
        )

    @staticmethod
    def feat(state: State) -> Tensor:
        """(..., S, K) + (..., D) -> (..., F)."""
        return torch.cat([state.stoch.flatten(-2).to(state.deter.dtype), state.deter], -1)

    def sample(self, logits: Tensor) -> Tensor:
        """Straight-through Gumbel-softmax sample of unimix probabilities. (..., S, K).

        `F.gumbel_softmax(log p, tau=1, hard=True)` written out: the same exponential numbers E
        (`exponential_noise`), `log p - log E` for its `(log p + (-log E)) / 1` (equal in IEEE
        arithmetic), then the straight-through one-hot `y_hard - sg(y_soft) + y_soft`.
        """
        probs = F.softmax(logits.float(), -1)
        probs = (1 - self.unimix) * probs + self.unimix / self.classes
        noise = exponential_noise(probs)
        y_soft = (torch.log(probs) - torch.log(noise)).softmax(-1)
        index = y_soft.argmax(-1, keepdim=True)  # the first maximum, as max(dim) picks
        y_hard = torch.zeros_like(y_soft).scatter_(-1, index, 1.0)
        return y_hard - y_soft.detach() + y_soft

    # -- transitions ---------------------------------------------------------------------------
    def core(self, deter: Tensor, stoch: Tensor, action: Tensor) -> Tensor:
        """h_t = f(h_{t-1}, z_{t-1}, a_{t-1}). Shapes: (N, D), (N, S, K), (N, A) -> (N, D).

        Block g of the GRU's hidden layer sees [h_g, shared] with shared = the three input
        projections, the same for every block. Its weight rows split accordingly: the h_g rows
        act per block (a batched matmul over blocks), the shared rows of all blocks form one
        (3*hidden, D) matrix, so the shared input is multiplied once instead of being copied
        next to every block. The gates stay in block-major (G, N, .) layout until the output.
        """
        N, G = deter.shape[0], self.blocks
        shared = torch.cat(
            [
                self.in_deter(deter),
                self.in_stoch(stoch.flatten(-2).to(deter.dtype)),
                self.in_action(scale_action(action)),
            ],
            -1,
        )  # (N, 3*hidden)
        weight, bias = self.gru_hidden.weight, self.gru_hidden.bias  # (G, D/G + 3*hidden, D/G)
        own = deter.shape[-1] // G
        deter_blocks = deter.reshape(N, G, own).transpose(0, 1)  # (G, N, D/G)
        if not torch.is_autocast_enabled(deter.device.type):  # autocast casts the matmuls
            dtype = torch.promote_types(deter.dtype, shared.dtype)  # as [h_g, shared] would be
            weight, bias, shared = weight.to(dtype), bias.to(dtype), shared.to(dtype)
            deter_blocks = deter_blocks.to(dtype)
        shared_weight = weight[:, own:].transpose(0, 1).reshape(shared.shape[-1], -1)
        hidden = torch.addmm(bias, shared, shared_weight)  # (N, D)
        own_part = torch.bmm(deter_blocks, weight[:, :own]).transpose(0, 1)  # (N, G, D/G)
        hidden = hidden.reshape(N, G, -1) + own_part  # (N, G, D/G)
        x = F.silu(self.gru_norm(hidden.reshape(N, -1)))  # (N, D)
        gates = self.gru_gates.block_major(x)  # (G, N, 3*D/G): reset, cand, update of block g
        reset, cand, update = gates.chunk(3, -1)
        cand = torch.tanh(torch.sigmoid(reset) * cand)
        update = torch.sigmoid(update - 1.0)
        new = update * cand + (1 - update) * deter_blocks  # (G, N, D/G)
        return new.transpose(0, 1).reshape(N, -1)

    def prior_logits(self, deter: Tensor) -> Tensor:
        """(..., D) -> (..., S, K)."""
        return self.prior_net(deter).reshape(*deter.shape[:-1], self.stoch, self.classes)

    def post_logits(self, deter: Tensor, embed_proj: Tensor) -> Tensor:
        """Posterior logits from h and the pre-projected embedding. (..., D), (..., hidden)."""
        x = self.post_extra(self.post_rest(self.post_deter(deter) + embed_proj))
        return self.post_out(x).reshape(*deter.shape[:-1], self.stoch, self.classes)

    def observe(
        self, embed: Tensor, action: Tensor, is_first: Tensor, state: State
    ) -> tuple[State, Tensor]:
        """Filter a sequence from `state`.

        `action[:, t]` is the action that led to observation t (replay alignment, docs/backbone.md
        §2); at `is_first[:, t]` state and action are reset to zero before the step.
        Shapes: embed (B, T, E), action (B, T, A), is_first (B, T), state (B, ...) ->
        posterior State with deter (B, T, D), stoch (B, T, S, K); post logits (B, T, S, K).
        """
        B, T, _ = embed.shape
        assert action.shape[:2] == (B, T) and is_first.shape == (B, T), (
            action.shape,
            is_first.shape,
        )
        embed_proj = self.post_embed(embed)  # (B, T, hidden), hoisted out of the time loop
        keep = (~is_first.bool()).to(embed_proj.dtype)[..., None]  # (B, T, 1)
        deter, stoch = state.deter, state.stoch
        deters, stochs, logits = [], [], []
        for t in range(T):
            mask = keep[:, t]
            deter = self.core(deter * mask, stoch * mask[..., None], action[:, t] * mask)
            logit = self.post_logits(deter, embed_proj[:, t])
            stoch = self.sample(logit).to(deter.dtype)
            deters.append(deter)
            stochs.append(stoch)
            logits.append(logit)
        post = State(torch.stack(deters, 1), torch.stack(stochs, 1))
        return post, torch.stack(logits, 1)

    def obs_step(self, state: State, action: Tensor, embed: Tensor, is_first: Tensor) -> State:
        """One filtering step for acting. Shapes: (N, ...), action (N, A), embed (N, E), (N,)."""
        post, _ = self.observe(embed[:, None], action[:, None], is_first[:, None], state)
        return State(post.deter[:, 0], post.stoch[:, 0])

    def img_step(self, state: State, action: Tensor) -> State:
        """One prior step (imagination). Shapes: state (N, ...), action (N, A) -> State (N, ...)."""
        deter = self.core(state.deter, state.stoch, action)
        stoch = self.sample(self.prior_logits(deter)).to(deter.dtype)
        return State(deter, stoch)


def categorical_kl(logits_p: Tensor, logits_q: Tensor) -> Tensor:
    """KL(p || q) of categoricals from raw logits, summed over groups. (..., S, K) -> (...)."""
    log_p = F.log_softmax(logits_p.float(), -1)
    log_q = F.log_softmax(logits_q.float(), -1)
    return (log_p.exp() * (log_p - log_q)).sum((-2, -1))
