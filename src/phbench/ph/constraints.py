"""Stage 2 of PH-Dreamer: energy and smoothness constraints with projected dual ascent.

Paper: PH-Dreamer, §3.3, Eqs. 7-8 and the dual update; docs/methods/ph_dreamer.md §4 and G17-G21.

    C_energy = 1/N sum_i (grad_{a_i} Hhat_i^T a_i)^2
    C_smooth = 1/N sum_i a_i^T (grad^2_{a_i} Hhat_i) a_i
    L_total  = L_AC + lambda_e (Ctilde_e - eps_e) + lambda_s (Ctilde_s - eps_s)   (no hinge)
    lambda  <- max(0, lambda + eta (Ctilde - eps))                               (after the step)

with `Ctilde = C / s`, `s = max(mean |C|, 1e-8)` and `eps = Cbar / s - 0.1`, where `Cbar` and
`mean |C|` are taken over a calibration period that runs with both multipliers at 0 (G17), and
the multipliers capped at `lambda_cap`. For `C_energy >= 0` this is `Ctilde = C / Cbar`,
`eps = 0.9`. `C_smooth` is sign-indefinite (to first order in dt it is the action MLP's
curvature signed by the direction of motion), so `Cbar_s` can be ~0 while each batch's `C_s` is
not: dividing by `|Cbar_s|` would turn batch noise into large violations, while `mean |C_s|` is
at least of the order of that noise. Either way the violation is `(C - Cbar) / s + 0.1`: the
constraint asks for a 10 % (of the typical magnitude) improvement over the calibration mean.

`constraints.kind: action_l2` replaces both by one physics-free constraint on the same states,
through the same calibration, normalisation, margin and dual ascent,

    C_action = 1/N sum_i ||a_i||^2

(`a_i` the executed policy mean): a saving it makes comes from smaller actions alone, against
which the energy model's share of the `energy` kind's saving can be told apart.
"""

from __future__ import annotations

import torch
from torch import Tensor

from phbench.host_mirror import HostMirroredBuffers
from phbench.ph.energy_model import EnergyModel


def energy_constraints(
    energy_model: EnergyModel, q_hist: Tensor, action: Tensor, dt: float
) -> tuple[Tensor, Tensor]:
    """`(C_energy, C_smooth)` of Eqs. 7-8 over N independent samples, graphs kept.

    `g = grad_a sum_i Hhat_i` is the per-sample action gradient because the energy model has no
    batch-coupled op. `u = (grad^2 Hhat) a` is the VJP of `g` with cotangent `a` itself; the
    cotangent stays attached, so differentiating `C_smooth` gives the exact total derivative
    `(2 grad^2 Hhat a + grad^3 Hhat[a, a]) / N` (docs/methods/ph_dreamer.md §4).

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


CONSTRAINT_NAMES: dict[str, tuple[str, ...]] = {
    "energy": ("energy", "smooth"),  # Eqs. 7-8 through the energy model
    "action_l2": ("action",),  # the physics-free control
}
"""The constraints of each `constraints.kind`, in the order `constraint_values` returns them."""


def action_l2_constraint(action: Tensor) -> Tensor:
    """`C_action = mean_i ||a_i||^2`, graph kept. Shapes: action (N, A) -> ()."""
    return action.float().pow(2).sum(-1).mean()


def constraint_values(
    kind: str, energy_model: EnergyModel, q_hist: Tensor, action: Tensor, dt: float
) -> tuple[Tensor, ...]:
    """The constraints of `kind` (`CONSTRAINT_NAMES`) on N states, graphs into `action` kept."""
    if kind == "energy":
        return energy_constraints(energy_model, q_hist, action, dt)
    if kind == "action_l2":
        return (action_l2_constraint(action),)
    raise ValueError(f"unknown constraints.kind '{kind}'; valid: {', '.join(CONSTRAINT_NAMES)}")


class DualAscent(HostMirroredBuffers):
    """Lagrange multipliers of the constraints, with calibration and normalisation (G17).

    All state lives in buffers, so it is saved and restored with the agent's checkpoint.

    Args:
        calibration_updates: updates at the start of stage 2 with both multipliers at 0 that
            only record `Cbar`, `mean |C|` and `std C` (at most 1000; `end_calibration` ends it
            earlier, at 10% of the stage-2 frames, when the update count of stage 2 is not
            known in advance).
        lr: `eta_lambda`, the dual step size.
        margin: requested improvement over the calibration mean, in units of `mean |C|`.
        lambda_cap: upper bound of both multipliers (projected ascent onto `[0, lambda_cap]`).
        names: the constraints, one multiplier each (`CONSTRAINT_NAMES` of the kind).
    """

    def __init__(
        self,
        calibration_updates: int,
        lr: float = 0.01,
        margin: float = 0.1,
        lambda_cap: float = 10.0,
        names: tuple[str, ...] = CONSTRAINT_NAMES["energy"],
    ) -> None:
        super().__init__()
        self.lr, self.margin, self.lambda_cap = lr, margin, lambda_cap
        self.NAMES = tuple(names)
        self.register_mirrored("calibration_updates", calibration_updates, torch.long)
        for name in self.NAMES:
            self.register_buffer(f"lambda_{name}", torch.zeros(()))
            self.register_buffer(f"mean_{name}", torch.zeros(()))  # Cbar
            self.register_buffer(f"mean_abs_{name}", torch.zeros(()))  # mean |C|: the scale
            self.register_buffer(f"sq_dev_{name}", torch.zeros(()))  # Welford's sum of squares
        self.register_mirrored("updates", 0, torch.long)

    @property
    def calibrating(self) -> bool:
        """True while fewer than `calibration_updates` dual steps have been taken."""
        return self.host("updates") < self.host("calibration_updates")

    def end_calibration(self) -> None:
        """End calibration now (after at least one recorded update); checkpointed."""
        if self.calibrating and self.host("updates") > 0:
            self.set_mirrored("calibration_updates", self.host("updates"))

    def scale(self, name: str) -> Tensor:
        """`s = max(mean |C|, 1e-8)` of the calibration period."""
        return getattr(self, f"mean_abs_{name}").clamp_min(1e-8)

    def threshold(self, name: str) -> Tensor:
        """`eps = Cbar / s - margin` on the normalised constraint."""
        return getattr(self, f"mean_{name}") / self.scale(name) - self.margin

    def calibration_std(self, name: str) -> Tensor:
        """Sample std of the calibration period's `C` (0 before two updates)."""
        count = min(self.host("updates"), self.host("calibration_updates"))
        return (getattr(self, f"sq_dev_{name}") / max(count - 1, 1)).sqrt()

    def normalised(self, *values: Tensor) -> tuple[Tensor, ...]:
        """`Ctilde - eps` for each constraint (graphs kept). Shapes: () each -> () each."""
        return tuple(
            value / self.scale(name) - self.threshold(name)
            for name, value in zip(self.NAMES, values, strict=True)
        )

    def penalty(self, *values: Tensor) -> tuple[Tensor, dict[str, Tensor]]:
        """The term added to the actor loss, `sum_c lambda_c (Ctilde_c - eps_c)`, from the
        constraints' values in `NAMES` order (energy kind: `lambda_e (Ctilde_e - eps_e) +
        lambda_s (...)`).

        During calibration the multipliers are 0 and the term is an exact zero that still
        carries the constraints' graph (so the backward sees the same graph in both phases).

        Returns:
            `(penalty, stats)`: stats hold `C`, the multipliers, the calibration statistics
            (`cbar_*`, `mean_abs_*`, `std_*`) and, after calibration, `Ctilde` and
            `Ctilde - eps` (`margin_*`).
        """
        named = dict(zip(self.NAMES, values, strict=True))
        stats: dict[str, Tensor | float] = {"calibrating": float(self.calibrating)}
        for name, value in named.items():
            stats |= {
                f"c_{name}": value.detach(),
                f"lambda_{name}": getattr(self, f"lambda_{name}").clone(),
                f"cbar_{name}": getattr(self, f"mean_{name}").clone(),
                f"mean_abs_{name}": getattr(self, f"mean_abs_{name}").clone(),
                f"std_{name}": self.calibration_std(name),
            }
        if self.calibrating:
            return 0.0 * sum(values), stats
        violations = dict(zip(self.NAMES, self.normalised(*values), strict=True))
        stats |= {f"margin_{name}": v.detach() for name, v in violations.items()}
        for name, value in named.items():  # Ctilde itself, = margin + eps
            stats[f"ctilde_{name}"] = value.detach() / self.scale(name)
        penalty = sum(getattr(self, f"lambda_{name}") * v for name, v in violations.items())
        return penalty, stats

    @torch.no_grad()
    def step(self, *constraints: Tensor) -> None:
        """One dual update after the primal step, from the same batch's (detached) values.

        Calibration: running mean of `C` and `|C|`, Welford's sum of squared deviations.
        Afterwards: `lambda <- clip(lambda + eta (Ctilde - eps), 0, lambda_cap)`.
        """
        values = dict(zip(self.NAMES, (c.detach() for c in constraints), strict=True))
        if self.calibrating:
            count = self.host("updates") + 1
            for name, value in values.items():
                mean = getattr(self, f"mean_{name}")
                delta = value - mean
                mean.add_(delta / count)
                getattr(self, f"sq_dev_{name}").add_(delta * (value - mean))
                getattr(self, f"mean_abs_{name}").add_(
                    (value.abs() - getattr(self, f"mean_abs_{name}")) / count
                )
        else:
            violations = dict(zip(self.NAMES, self.normalised(*values.values()), strict=True))
            for name, violation in violations.items():
                multiplier = getattr(self, f"lambda_{name}")
                multiplier.copy_((multiplier + self.lr * violation).clamp(0, self.lambda_cap))
        self.set_mirrored("updates", self.host("updates") + 1)
