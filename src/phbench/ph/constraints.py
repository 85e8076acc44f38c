"""Stage 2 of PH-Dreamer: energy and smoothness constraints with projected dual ascent.

Paper: PH-Dreamer, §3.3, Eqs. 7-8 and the dual update; methods.md §2.6.4 and G17-G21.

    C_energy = 1/N sum_i (grad_{a_i} Hhat_i^T a_i)^2
    C_smooth = 1/N sum_i a_i^T (grad^2_{a_i} Hhat_i) a_i
    L_total  = L_AC + lambda_e (Ctilde_e - eps_e) + lambda_s (Ctilde_s - eps_s)   (no hinge)
    lambda  <- max(0, lambda + eta (Ctilde - eps))                               (after the step)

with `Ctilde = C / max(|Cbar|, 1e-8)` and `eps = sign(Cbar) - 0.1`, where `Cbar` is the mean of
`C` over a calibration period that runs with both multipliers at 0 (G17).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from phbench.ph.energy_model import EnergyModel


def energy_constraints(
    energy_model: EnergyModel, q_hist: Tensor, action: Tensor, dt: float
) -> tuple[Tensor, Tensor]:
    """`(C_energy, C_smooth)` of Eqs. 7-8 over N independent samples, graphs kept.

    `g = grad_a sum_i Hhat_i` is the per-sample action gradient because the energy model has no
    batch-coupled op. `u = (grad^2 Hhat) a` is the VJP of `g` with cotangent `a` itself; the
    cotangent stays attached, so differentiating `C_smooth` gives the exact total derivative
    `(2 grad^2 Hhat a + grad^3 Hhat[a, a]) / N` (methods.md §2.6.4).

    Args:
        energy_model: the (frozen at stage 2) explicit energy model.
        q_hist: real coordinate histories `q_{t-k+1..t}` from the replay.
        action: actor samples scaled as in the RSSM, with their graph into the actor.
        dt: the task's agent control period.

    Returns:
        `C_energy`, `C_smooth` as scalars carrying gradients into `action`.

    Shapes:
        q_hist (N, k, d_q), action (N, A) -> (), ().
    """
    dtype = energy_model.tcn_out.weight.dtype
    with torch.autocast(action.device.type, enabled=False), torch.enable_grad():
        action = action.to(dtype)
        if not action.requires_grad:
            action = action.detach().requires_grad_(True)
        _, energy_next, _, _ = energy_model.step(q_hist, action, dt)  # (N,)
        (grad,) = torch.autograd.grad(energy_next.sum(), action, create_graph=True)  # (N, A)
        (hvp,) = torch.autograd.grad(grad, action, grad_outputs=action, create_graph=True)
        c_energy = (grad * action).sum(-1).pow(2).mean()
        c_smooth = (action * hvp).sum(-1).mean()
    return c_energy, c_smooth


class DualAscent(nn.Module):
    """Lagrange multipliers of the two constraints, with calibration and normalisation (G17).

    All state lives in buffers, so it is saved and restored with the agent's checkpoint.

    Args:
        calibration_updates: updates at the start of stage 2 with both multipliers at 0 that
            only record `Cbar` (at most 1000; `end_calibration` ends it earlier, at 10% of
            the stage-2 frames, when the update count of stage 2 is not known in advance).
        lr: `eta_lambda`, the dual step size.
        margin: requested relative improvement; `eps = sign(Cbar) - margin`.
    """

    def __init__(self, calibration_updates: int, lr: float = 0.01, margin: float = 0.1) -> None:
        super().__init__()
        self.lr, self.margin = lr, margin
        self.register_buffer("calibration_updates", torch.tensor(calibration_updates))
        self.register_buffer("lambda_energy", torch.zeros(()))
        self.register_buffer("lambda_smooth", torch.zeros(()))
        self.register_buffer("mean_energy", torch.zeros(()))  # Cbar_e
        self.register_buffer("mean_smooth", torch.zeros(()))  # Cbar_s
        self.register_buffer("updates", torch.zeros((), dtype=torch.long))

    @property
    def calibrating(self) -> bool:
        """True while fewer than `calibration_updates` dual steps have been taken."""
        return int(self.updates) < int(self.calibration_updates)

    def end_calibration(self) -> None:
        """End calibration now (after at least one recorded update); checkpointed."""
        if self.calibrating and int(self.updates) > 0:
            self.calibration_updates.copy_(self.updates)

    def normalised(self, c_energy: Tensor, c_smooth: Tensor) -> tuple[Tensor, Tensor]:
        """`Ctilde - eps` for both constraints (graphs kept). Shapes: (), () -> (), ()."""
        out = []
        for value, mean in ((c_energy, self.mean_energy), (c_smooth, self.mean_smooth)):
            threshold = torch.sign(mean) - self.margin
            out.append(value / mean.abs().clamp_min(1e-8) - threshold)
        return out[0], out[1]

    def penalty(self, c_energy: Tensor, c_smooth: Tensor) -> tuple[Tensor, dict[str, Tensor]]:
        """The term added to the actor loss, `lambda_e (Ctilde_e - eps_e) + lambda_s (...)`.

        During calibration the multipliers are 0 and the term is an exact zero that still
        carries the constraints' graph (so the backward sees the same graph in both phases).

        Returns:
            `(penalty, stats)`: stats hold `C`, `Ctilde`, `Ctilde - eps` (`margin_*`) and `lambda`.
        """
        stats = {
            "c_energy": c_energy.detach(),
            "c_smooth": c_smooth.detach(),
            "lambda_energy": self.lambda_energy.clone(),
            "lambda_smooth": self.lambda_smooth.clone(),
            "calibrating": torch.tensor(float(self.calibrating)),
        }
        if self.calibrating:
            return 0.0 * (c_energy + c_smooth), stats
        violation_e, violation_s = self.normalised(c_energy, c_smooth)
        stats |= {"margin_energy": violation_e.detach(), "margin_smooth": violation_s.detach()}
        stats |= {  # Ctilde itself, = margin + eps
            "ctilde_energy": c_energy.detach() / self.mean_energy.abs().clamp_min(1e-8),
            "ctilde_smooth": c_smooth.detach() / self.mean_smooth.abs().clamp_min(1e-8),
        }
        penalty = self.lambda_energy * violation_e + self.lambda_smooth * violation_s
        return penalty, stats

    @torch.no_grad()
    def step(self, c_energy: Tensor, c_smooth: Tensor) -> None:
        """One dual update after the primal step, from the same batch's (detached) values.

        Calibration: running mean of `C`. Afterwards:
        `lambda <- max(0, lambda + eta (Ctilde - eps))`.
        """
        c_energy, c_smooth = c_energy.detach(), c_smooth.detach()
        if self.calibrating:
            count = self.updates.to(self.mean_energy.dtype) + 1
            self.mean_energy.add_((c_energy - self.mean_energy) / count)
            self.mean_smooth.add_((c_smooth - self.mean_smooth) / count)
        else:
            violation_e, violation_s = self.normalised(c_energy, c_smooth)
            self.lambda_energy.copy_((self.lambda_energy + self.lr * violation_e).clamp_min(0))
            self.lambda_smooth.copy_((self.lambda_smooth + self.lr * violation_s).clamp_min(0))
        self.updates.add_(1)
