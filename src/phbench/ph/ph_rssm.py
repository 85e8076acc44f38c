"""Implicit branch of PH-Dreamer: a port-Hamiltonian shadow transition on the RSSM state.

Paper: PH-Dreamer (port-Hamiltonian world models for Dreamer), §3.1, Eqs. 2-3;
docs/methods/ph_dreamer.md §1 and gaps G1-G8.

- Eq. 2: `x_t = phi_phys(h^phys_t) = W_proj h^phys_t + b_proj`, `h^phys_t` = the first
  `phys_dim` dims of the deterministic state (the first two GRU blocks at size12M, G4).
- Eq. 3: `xdot = (J - R) grad_x H(x) + G a`, with constant structure (G2):
  `J = J_raw - J_raw^T` (skew), `R = R_raw R_raw^T` (PSD), constant port `G`, MLP energy `H`.
- `L_PH = mean_{valid (b, t)} ||sg(x^post_{t+1}) - RK4(x_t, a_t, dt)||^2` over pairs whose
  successor is not an episode start (G6, G8). The transition is used for optimisation only.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from phbench.ph.integrators import rk4_step

TRUNC_STD_FACTOR = 1.1368  # undoes the variance lost by truncating a normal at +-2 std


def backbone_init_(module: nn.Module) -> None:
    """Backbone init (docs/backbone.md §4) of every Linear/Conv1d below `module`.

    Weights: truncated normal with std `1.1368 / sqrt(fan_in)`, truncated at +-2 std; biases 0.
    """
    for layer in module.modules():
        if isinstance(layer, nn.Linear | nn.Conv1d):
            fan_in = nn.init._calculate_correct_fan(layer.weight, "fan_in")
            std = TRUNC_STD_FACTOR / math.sqrt(fan_in)
            with torch.no_grad():
                nn.init.trunc_normal_(layer.weight, 0.0, std, -2 * std, 2 * std)
                if layer.bias is not None:
                    layer.bias.zero_()


def scale_action(action: Tensor) -> Tensor:
    """`a / max(|a|, 1)` with the divisor under stop-gradient (docs/backbone.md §3)."""
    return action / torch.clamp(action.abs(), min=1.0).detach()


def canonical_structure(state_dim: int) -> Tensor:
    """`J_can = [[0, I], [-I, 0]]` for coordinates `x[:n/2]` and momenta `x[n/2:]`."""
    half = state_dim // 2
    eye = torch.eye(half)
    zero = torch.zeros(half, half)
    return torch.cat([torch.cat([zero, eye], 1), torch.cat([-eye, zero], 1)], 0)


class PHField(nn.Module):
    """Port-Hamiltonian vector field `xdot = (J - R) grad H(x) + G a` (Eq. 3, G2).

    Args:
        state_dim: `N`, the phase-space dimension (even: N/2 coordinates, N/2 momenta).
        act_dim: `A`, the port input dimension.
        hidden: width of the two hidden layers of the energy MLP.
    """

    def __init__(self, state_dim: int = 32, act_dim: int = 6, hidden: int = 128) -> None:
        super().__init__()
        if state_dim % 2:
            raise ValueError(f"state_dim must be even (coordinate/momentum pairs), got {state_dim}")
        self.state_dim, self.act_dim = state_dim, act_dim
        # J_raw = 0.5 J_can gives J = J_raw - J_raw^T = J_can exactly at init.
        self.J_raw = nn.Parameter(0.5 * canonical_structure(state_dim))
        self.R_raw = nn.Parameter(0.1 * torch.eye(state_dim))  # R = 0.01 I at init
        self.G = nn.Parameter(0.01 * torch.randn(state_dim, act_dim))
        self.energy_net = nn.Sequential(
            nn.Linear(state_dim, hidden),
            nn.SiLU(),
            nn.Linear(hidden, hidden),
            nn.SiLU(),
            nn.Linear(hidden, 1, bias=False),  # an offset of H never changes grad H or L_PH
        )
        backbone_init_(self.energy_net)

    def structure(self) -> tuple[Tensor, Tensor]:
        """The interconnection and dissipation matrices. Shapes: -> J (N, N) skew, R (N, N) PSD."""
        return self.J_raw - self.J_raw.T, self.R_raw @ self.R_raw.T

    def energy(self, x: Tensor) -> Tensor:
        """The Hamiltonian `H(x)`. Shapes: x (B, N) -> (B,)."""
        return self.energy_net(x).squeeze(-1)

    def grad_energy(self, x: Tensor) -> Tensor:
        """`grad_x H(x)` by autograd with the graph kept (the losses depend on it).

        Shapes: x (B, N) -> (B, N).
        """
        with torch.enable_grad():
            if not x.requires_grad:
                x = x.detach().requires_grad_(True)
            (grad,) = torch.autograd.grad(self.energy(x).sum(), x, create_graph=True)
        return grad

    def port(self, action: Tensor) -> Tensor:
        """The input term `G a`. Shapes: action (B, A) -> (B, N)."""
        return action @ self.G.T

    def output(self, x: Tensor) -> Tensor:
        """The passive output `y = G^T grad H`, conjugate to the input. Shapes: (B, N) -> (B, A)."""
        return self.grad_energy(x) @ self.G

    def forward(self, x: Tensor, action: Tensor) -> Tensor:
        """`xdot = (J - R) grad H(x) + G a`. Shapes: x (B, N), action (B, A) -> (B, N)."""
        J, R = self.structure()
        return self.grad_energy(x) @ (J - R).T + self.port(action)


class ShadowTransition(nn.Module):
    """Projection `phi_phys` plus the PH field, trained with `L_PH` (docs/methods/ph_dreamer.md §1).

    Args:
        phys_dim: number of leading deter dims forming `h^phys` (D // 4; 512 at size12M).
        act_dim: `A`.
        state_dim: `N` (32, G3).
        hidden: width of the energy MLP.
    """

    def __init__(self, phys_dim: int, act_dim: int, state_dim: int = 32, hidden: int = 128):
        super().__init__()
        self.phys_dim = phys_dim
        self.proj = nn.Linear(phys_dim, state_dim)  # W_proj, b_proj of Eq. 2
        backbone_init_(self.proj)
        self.field = PHField(state_dim, act_dim, hidden)

    def project(self, deter: Tensor) -> Tensor:
        """`x = W_proj deter[..., :phys_dim] + b_proj` in fp32. Shapes: (..., D) -> (..., N)."""
        assert deter.shape[-1] >= self.phys_dim, (deter.shape, self.phys_dim)
        dtype = self.proj.weight.dtype
        with torch.autocast(deter.device.type, enabled=False):
            return self.proj(deter[..., : self.phys_dim].to(dtype))

    def predict(self, x: Tensor, action: Tensor, dt: float) -> Tensor:
        """One RK4 step with the (scaled) action held. Shapes: (B, N), (B, A) -> (B, N)."""
        return rk4_step(lambda state: self.field(state, action), x, dt)

    def loss(
        self,
        deter: Tensor,
        action: Tensor,
        is_first: Tensor,
        dt: float,
        grad_into_rssm: bool = False,
    ) -> tuple[Tensor, dict[str, Tensor]]:
        """`L_PH` on the posterior deter of a replay batch.

        Alignment (docs/backbone.md §2): batch `action[t]` led to step `t`, so the action applied
        between steps `t` and `t + 1` is `action[t + 1]`:

            batch step t:     0        1        2     ...   T-1
            deter:            h_0      h_1      h_2         h_{T-1}
            action[t]:        a'_0     a'_1     a'_2        a'_{T-1}   (a'_{t+1}: h_t -> h_{t+1})
            pair t:           (h_0, a'_1, h_1), (h_1, a'_2, h_2), ..., (h_{T-2}, a'_{T-1}, h_{T-1})
            valid pair:       is_first[t + 1] == 0

        Args:
            deter: posterior deterministic states.
            action: the batch actions (raw actor samples; scaled here as in the RSSM).
            is_first: episode-start flags; a pair whose successor starts an episode is masked.
            dt: latent step, the task's agent control period (G6).
            grad_into_rssm: keep the input-side graph into `deter` (G1 sensitivity switch); the
                target side is always under stop-gradient.

        Returns:
            `(L_PH, stats)` with stats `w_proj_norm` (||W_proj||_F), `x_var` (mean per-dim
            variance of x over the batch), `relative` (L_PH / trace cov(x_post), G5).

        Shapes:
            deter (B, T, D), action (B, T, A), is_first (B, T) -> scalar, dict of scalars.
        """
        B, T, _ = deter.shape
        assert action.shape[:2] == (B, T) and is_first.shape == (B, T), (
            deter.shape,
            action.shape,
            is_first.shape,
        )
        dtype = self.proj.weight.dtype
        with torch.autocast(deter.device.type, enabled=False):
            deter = deter.to(dtype)
            x = self.project(deter if grad_into_rssm else deter.detach())  # (B, T, N)
            target = self.project(deter.detach()).detach()[:, 1:]  # (B, T-1, N)
            valid = ~is_first[:, 1:].bool()  # (B, T-1)
            x_t = x[:, :-1][valid]  # (P, N)
            a_t = scale_action(action[:, 1:].to(dtype))[valid]  # (P, A)
            x_post = target[valid]  # (P, N)
            if x_t.shape[0] == 0:  # every successor starts an episode: nothing to fit
                loss = x.sum() * 0.0
                post_var = torch.ones((), dtype=dtype, device=deter.device)
            else:
                x_pred = self.predict(x_t, a_t, dt)  # (P, N)
                loss = (x_pred - x_post).pow(2).sum(-1).mean()
                post_var = x_post.var(0, unbiased=False).sum()  # trace of cov(x_post)
            with torch.no_grad():
                flat = x.detach().reshape(-1, x.shape[-1])  # (B*T, N)
                stats = {
                    "w_proj_norm": self.proj.weight.norm(),
                    "x_var": flat.var(0, unbiased=False).mean(),
                    "relative": loss.detach() / post_var.clamp_min(1e-12),
                }
        return loss, stats
