"""PH-Dreamer: R2-Dreamer plus port-Hamiltonian structure on the latent and on the body's energy.

Paper: PH-Dreamer (port-Hamiltonian world models for Dreamer), §3.1-3.3;
docs/methods/ph_dreamer.md (the card) for every value and for the gaps the paper leaves
(G1-G27), with our answers.

Stage 1 (env frames < `stage2_fraction` x budget), one backward of
    L_R2 + lambda_PH(s) L_PH + L_energy
with R2-Dreamer's Barlow-Twins objective (the same `phbench.objectives` function), the implicit
shadow transition of Eq. 3 on `h^phys` (card §1) and the explicit energy model of Eqs. 4-6 on
`qpos` (card §2-§3). Stage 2: the world model, PH module and energy model are frozen (the shared
agent skips every world-model loss) and the actor trains on L_AC plus the Lagrangian energy and
smoothness constraints of Eqs. 7-8, with projected dual ascent after each step (card §4).

The constraints act on what the agent executes at evaluation, the policy mean `tanh(mu)`,
reparameterised through the actor (G19): on a sample `a = mu + sigma eps`,
`C_energy = (g.mu)^2 + sum_j g_j^2 sigma_j^2` can be met by shrinking sigma alone, which changes
nothing that evaluation executes. The sample's values are still logged (`*_sample`).

Variants (card §7): `implicit: false` drops the shadow transition; `explicit: false` drops the
energy model and the constraints, keeping the two-stage freeze; `freeze_world_model: false`
keeps stage 2's constraints and dual ascent but trains the world model (and energy model)
throughout, separating the effect of the constraints from that of the freeze;
`ph.grad_into_rssm: true` lets L_PH shape the RSSM (G1).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig
from torch import Tensor, nn

from phbench import config_schema as rules
from phbench.agent import Batch, WorldModelAgent, WorldModelPass
from phbench.behavior import Imagination
from phbench.nets.layers import init_backbone_
from phbench.objectives import barlow_twins_loss
from phbench.ph.constraints import CONSTRAINT_NAMES, DualAscent, constraint_values
from phbench.ph.energy_model import EnergyModel, JointSpec, joint_spec_for_task
from phbench.ph.ph_rssm import ShadowTransition, scale_action

CARD = "docs/methods/ph_dreamer.md"
DEVIATIONS: tuple[str, ...] = tuple(
    f"{line}: {CARD} {ref}"
    for line, ref in (
        (
            "J, R, G of Eq. 3 are constant matrices (J_raw - J_raw^T, R_raw R_raw^T, G), not "
            "functions of x",
            "G2",
        ),
        (
            "the energy model is trained on MuJoCo energy[0] + energy[1] plus next-q and "
            "next-momentum consistency; the paper does not say how it is trained",
            "G11",
        ),
        ("q is physics.data.qpos, rootx handled translation-invariantly", "G9"),
        ("constraints are evaluated on replay posterior states with real q histories", "G18"),
        (
            "constraints are normalised by the calibration period's mean |C|, eps = Cbar / mean|C| "
            "- 0.1, multipliers capped at lambda_cap = 10",
            "G17",
        ),
        (
            "constraints act on the policy mean (what evaluation executes), not on a policy sample",
            "G19",
        ),
        ("the energy model's momentum sees k = 4 frames of q history", "G10"),
        ("stage 2 starts at 0.8 of the env-frame budget; the paper does not say when", "G16"),
        ("stage 2 keeps the replay value loss (critic only), as the R2 code base does", "§4"),
    )
)

CONFIG_RULES = {  # its keys under `method.` (phbench.config_schema)
    "barlow_lambda": rules.number(0.0),
    "implicit": rules.flag(),
    "explicit": rules.flag(),
    "stage2_fraction": rules.number(0.0, 1.0),
    "freeze_world_model": rules.flag(),
    "ph.state_dim": rules.integer(2),
    "ph.hidden": rules.integer(1),
    "ph.lambda_max": rules.number(0.0),
    "ph.anneal_fraction": rules.number(0.0, 1.0),
    "ph.grad_into_rssm": rules.flag(),
    "energy.history": rules.integer(1),
    "energy.hidden": rules.integer(1),
    "energy.tcn_channels": rules.integer(1),
    "energy.action_hidden": rules.integer(1),
    "energy.decay": rules.number(0.0, below=1.0),
    "constraints.kind": rules.one_of(*CONSTRAINT_NAMES),  # energy | action_l2
    "constraints.samples": rules.integer(1),
    "constraints.calibration_updates": rules.integer(0),
    "constraints.calibration_fraction": rules.number(0.0, 1.0),
    "constraints.dual_lr": rules.number(0.0),
    "constraints.margin": rules.number(0.0),
    "constraints.lambda_cap": rules.number(0.0),
    "constraints.log_sample_action": rules.flag(),
}


@contextmanager
def as_constants(module: nn.Module) -> Iterator[None]:
    """Graphs built inside treat `module`'s parameters as constants: no gradient from them
    reaches the module, while its own losses (built before) still train it."""
    flags = [(p, p.requires_grad) for p in module.parameters()]
    for parameter, _ in flags:
        parameter.requires_grad_(False)
    try:
        yield
    finally:
        for parameter, flag in flags:
            parameter.requires_grad_(flag)


class PHDreamer(WorldModelAgent):
    """R2-Dreamer with the implicit PH shadow transition, the energy model and stage 2.

    Args:
        barlow_lambda: off-diagonal weight of the Barlow-Twins loss (as R2-Dreamer).
        implicit: build the shadow transition (card §1).
        explicit: build the energy model and the stage-2 constraints (card §2-§4).
        stage2_fraction: budget fraction at which stage 2 begins (G16).
        freeze_world_model: freeze the world model, PH module and energy model in stage 2 (the
            paper's fine-tuning phase); false keeps training them beside the constraints.
        ph: `state_dim`, `hidden`, `lambda_max`, `anneal_fraction`, `grad_into_rssm`.
        energy: `history`, `hidden`, `tcn_channels`, `action_hidden`, `decay`.
        constraints: `kind` (energy | action_l2, `phbench.ph.constraints`), `samples`,
            `calibration_updates`, `calibration_fraction`, `dual_lr`, `margin`, `lambda_cap`,
            `log_sample_action`.
        **base: the shared `WorldModelAgent` arguments (env_spec must hold `task`, `agent_dt`).
    """

    # Logging costs of stage 2, kept small beside the update: the sample's constraint values
    # (one more Hessian-vector product) on at most this many states, and the split of the
    # actor's gradient into constraint and policy parts (one more backward through the
    # constraints) every this many constrained updates.
    LOGGED_SAMPLES = 64
    GRADIENT_SPLIT_EVERY = 10

    def __init__(
        self,
        *,
        barlow_lambda: float,
        implicit: bool,
        explicit: bool,
        stage2_fraction: float,
        freeze_world_model: bool,
        ph: DictConfig | dict,
        energy: DictConfig | dict,
        constraints: DictConfig | dict,
        **base: Any,
    ) -> None:
        super().__init__(**base)
        if not {"task", "agent_dt"} <= set(self.env_spec):
            raise ValueError(f"{self.name} needs env_spec task and agent_dt, got {self.env_spec}")
        self.barlow_lambda = barlow_lambda
        self.stage2_fraction = stage2_fraction
        self.freeze_world_model = bool(freeze_world_model)
        self.dt = float(self.env_spec["agent_dt"])  # both clocks: agent control period (G6, G12)
        self.projector = nn.Linear(self.feat_dim, self.encoder.out_dim, bias=False)  # F -> E
        init_backbone_(self.projector)

        self.lambda_max, self.anneal_fraction = ph["lambda_max"], ph["anneal_fraction"]
        self.grad_into_rssm = bool(ph["grad_into_rssm"])
        self.shadow: ShadowTransition | None = None
        if implicit:
            phys_dim = self.dynamics.deter_dim // 4  # GRU blocks 0-1 at size12M (G4)
            self.shadow = ShadowTransition(phys_dim, self.act_dim, ph["state_dim"], ph["hidden"])

        self.energy_model: EnergyModel | None = None
        self.dual: DualAscent | None = None
        self.constraint_cfg = dict(constraints)
        self.constraint_kind = str(self.constraint_cfg.get("kind", "energy"))
        if self.constraint_kind not in CONSTRAINT_NAMES:
            raise ValueError(
                f"constraints.kind={self.constraint_kind}; valid: {', '.join(CONSTRAINT_NAMES)}"
            )
        if explicit:
            joints = self.joint_spec()
            self.energy_model = EnergyModel(joints, self.act_dim, **dict(energy))
            self.dual = DualAscent(
                constraints["calibration_updates"],
                constraints["dual_lr"],
                constraints["margin"],
                constraints["lambda_cap"],
                CONSTRAINT_NAMES[self.constraint_kind],
            )
        self._constraint_values: tuple[Tensor, ...] | None = None
        # Stage 2: the constraint term's gradient on the actor (scaled as in the total loss),
        # kept until the backward so the policy loss's share can be measured beside it.
        self._constraint_grads: list[Tensor] | None = None
        self._gradient_stats: dict[str, Tensor] = {}

    def joint_spec(self) -> JointSpec:
        """Joint kinds from env_spec when the env provides them, else from the suite model."""
        if "joint_kinds" in self.env_spec:
            joints = JointSpec(tuple(self.env_spec["joint_kinds"]), self.env_spec.get("rootx"))
        else:
            joints = joint_spec_for_task(self.env_spec["task"])
        if "nq" in self.env_spec and joints.dim != int(self.env_spec["nq"]):
            raise ValueError(
                f"joint spec has {joints.dim} coordinates, env nq={self.env_spec['nq']}"
            )
        return joints

    # -- schedules -----------------------------------------------------------------------------
    def in_stage2(self) -> bool:
        """Env frames >= stage2_fraction x budget (no stage 2 without a budget)."""
        return self.budget_frames > 0 and self.progress >= self.stage2_fraction

    def world_model_frozen(self) -> bool:
        """Stage 2, unless the variant keeps training the world model (`freeze_world_model`)."""
        return self.freeze_world_model and self.in_stage2()

    def stage_start_frames(self) -> tuple[int, ...]:
        """The first env frame of stage 2 (`in_stage2`), where every run keeps its pair."""
        if self.budget_frames <= 0:
            return ()
        frames = math.ceil(self.stage2_fraction * self.budget_frames)
        while frames > 0 and min(1.0, (frames - 1) / self.budget_frames) >= self.stage2_fraction:
            frames -= 1
        while min(1.0, frames / self.budget_frames) < self.stage2_fraction:
            frames += 1
        return (frames,)

    def start_fork(self, checkpoint: dict[str, Any]) -> None:
        """A fork starts stage 2 afresh: the checkpoint's multipliers and calibration must not
        have begun, and they are replaced by this config's (its constraint kind, calibration
        length), so any constraint kind can start from the same pair."""
        if self.dual is None:
            return
        state = checkpoint["state_dict"]
        begun = int(state.get("dual.updates", torch.zeros(())))
        if begun:
            raise ValueError(
                f"the checkpoint's constraints have taken {begun} dual steps: a fork starts from "
                "a pair kept before stage 2's first update"
            )
        for key in [k for k in state if k.startswith("dual.")]:
            del state[key]
        state |= {f"dual.{k}": v.clone() for k, v in self.dual.state_dict().items()}

    def ph_weight(self) -> float:
        """`lambda_PH(s) = lambda_max min(1, s / (anneal_fraction S))` (paper: linear; G7)."""
        return self.lambda_max * min(1.0, self.progress / self.anneal_fraction)

    def calibration_over(self) -> bool:
        """True once `calibration_fraction` of the stage-2 frames have passed (G17)."""
        stage2 = 1.0 - self.stage2_fraction
        end = self.stage2_fraction + self.constraint_cfg["calibration_fraction"] * stage2
        return self.progress >= end

    # -- hooks -------------------------------------------------------------------------------
    def representation_losses(self, batch: Batch, wm: WorldModelPass) -> dict[str, Tensor]:
        projected = self.projector(wm.feat).flatten(0, 1)  # (B*T, E)
        target = wm.embed.detach().flatten(0, 1)  # detach essential: docs/methods/r2dreamer.md
        return {"barlow": barlow_twins_loss(projected, target, self.barlow_lambda)}

    def auxiliary_losses(self, batch: Batch, wm: WorldModelPass) -> dict[str, Tensor]:
        """Stage 1: `lambda_PH L_PH` (logged as `ph`) and `L_energy`, both fp32."""
        losses: dict[str, Tensor] = {}
        logged: dict[str, Tensor | float] = {}
        if self.shadow is not None:
            raw, stats = self.shadow.loss(
                wm.post.deter, batch.action, batch.is_first, self.dt, self.grad_into_rssm
            )
            weight = self.ph_weight()
            losses["ph"] = weight * raw  # the curriculum weight multiplies loss_scales.ph
            logged |= {"ph/loss_unweighted": raw.detach(), "ph/lambda": weight}
            logged |= {f"ph/{k}": v for k, v in stats.items()}
        if self.energy_model is not None:
            energy = batch.energy.sum(-1)  # potential + kinetic, (B, T+1) joules
            losses["energy"], stats = self.energy_model.loss(
                batch.qpos, energy, batch.action, batch.is_first, self.dt
            )
            logged |= {f"energy/{k}": v for k, v in stats.items()}
        self.log_train(logged)
        return losses

    def actor_losses(
        self, batch: Batch, wm: WorldModelPass, imag: Imagination
    ) -> dict[str, Tensor]:
        """Stage 2: `lambda_e (Ctilde_e - eps_e) + lambda_s (Ctilde_s - eps_s)` on replay states.

        Samples (G18): batch posterior states whose `q` history lies in one episode, at most
        `constraints.samples` of them; the action is the policy mean `pi(sg(feat))`, scaled as
        in the RSSM, with the energy model held constant, so the constraint gradient reaches
        the actor only. Draws no numbers from the global generator (the subsample and the
        logged sample's noise come from `local_generator_seed`'s generator), so the
        constraints change nothing else that the update computes.
        """
        stage = 2 if self.in_stage2() else 1
        logged: dict[str, Tensor | float] = {"ph/stage": float(stage)}
        if self.dual is not None:
            logged["constraints/calibrating"] = float(stage == 2 and self.dual.calibrating)
        self.log_train(logged)
        if self.energy_model is None or stage == 1:
            return {}
        if self.world_model_frozen():
            self.energy_model.requires_grad_(False)  # frozen: its optimiser slots stay empty
        history, valid = self.energy_model.histories(batch.qpos, batch.is_first)  # (B, T, ...)
        feat, history = wm.feat.detach()[valid], history[valid]  # (M, F), (M, k, d_q)
        if len(feat) == 0:
            return {}
        generator = torch.Generator(feat.device).manual_seed(self.local_generator_seed())
        limit = int(self.constraint_cfg["samples"])
        if len(feat) > limit:
            keep = torch.randperm(len(feat), device=feat.device, generator=generator)[:limit]
            feat, history = feat[keep], history[keep]
        policy = self.behavior.policy(feat)
        kind = self.constraint_kind
        with as_constants(self.energy_model):
            action = scale_action(policy.mean.float())  # (M, A), graph into the actor
            values = constraint_values(kind, self.energy_model, history, action, self.dt)
            penalty, stats = self.dual.penalty(*values)
            if self.constraint_cfg["log_sample_action"]:  # what a sample would have scored
                few = slice(0, self.LOGGED_SAMPLES)  # a logged estimate: a subset is enough
                mean, std = policy.mean[few].detach(), policy.stddev[few].detach()
                noise = torch.randn(mean.shape, device=feat.device, generator=generator)
                sample = scale_action((mean + std * noise).float())
                sampled = constraint_values(kind, self.energy_model, history[few], sample, self.dt)
                stats |= {
                    f"c_{name}_sample": value.detach()
                    for name, value in zip(self.dual.NAMES, sampled, strict=True)
                }
        self._constraint_values = tuple(value.detach() for value in values)
        stats |= {"samples": float(len(feat)), "action_std": policy.stddev.mean().detach()}
        if not self.dual.calibrating and self.dual.host("updates") % self.GRADIENT_SPLIT_EVERY == 0:
            actor = [p for p in self.behavior.actor.parameters() if p.requires_grad]
            scaled = self.loss_scales["constraints"] * penalty
            self._constraint_grads = list(
                torch.autograd.grad(scaled, actor, retain_graph=True, allow_unused=True)
            )
        self.log_train({f"constraints/{k}": v for k, v in stats.items()})
        return {"constraints": penalty}

    def adjust_gradients(self) -> None:
        """Stage 2: the constraint term's and the policy loss's gradient norms on the actor and
        their cosine (the actor's gradient is the sum of the two; gradients are unscaled here).
        """
        if self._constraint_grads is None:
            return
        actor = [p for p in self.behavior.actor.parameters() if p.requires_grad]
        constraint, policy = [], []
        for parameter, grad in zip(actor, self._constraint_grads, strict=True):
            total = parameter.grad if parameter.grad is not None else torch.zeros_like(parameter)
            grad = torch.zeros_like(total) if grad is None else grad.to(total.dtype)
            constraint.append(grad.flatten())
            policy.append((total - grad).flatten())
        constraint_flat, policy_flat = torch.cat(constraint).float(), torch.cat(policy).float()
        self._gradient_stats = {
            "grad_norm_constraint": constraint_flat.norm().detach(),
            "grad_norm_policy": policy_flat.norm().detach(),
            "grad_cosine": torch.nn.functional.cosine_similarity(
                constraint_flat, policy_flat, dim=0, eps=1e-30
            ).detach(),
        }
        self._constraint_grads = None

    def on_update_end(self, metrics: dict[str, Tensor]) -> None:
        """Stage 2: freeze the energy normalisers (frozen variant); one dual step from this
        batch's constraints; log the actor-gradient comparison of `adjust_gradients`."""
        if not self.in_stage2() or self.energy_model is None:
            return
        if self.world_model_frozen():
            self.energy_model.freeze()
        if self._constraint_values is not None:
            if self.calibration_over():
                self.dual.end_calibration()
            self.dual.step(*self._constraint_values)
            self._constraint_values = None
        if self._gradient_stats:  # absent from the rows of updates without the split
            self.log_train({f"constraints/{k}": v for k, v in self._gradient_stats.items()})
            self._gradient_stats = {}

    # -- probes ---------------------------------------------------------------------------------
    @torch.no_grad()
    def evaluation_probes(
        self, trace: dict[str, np.ndarray], deter: np.ndarray
    ) -> dict[str, np.ndarray]:
        """`ph_x` (T, N) and the energy alignment arrays (T,) in joules (docs/metrics.md §7).

        In the trace, `action[t]` is chosen after observation `t` and executed until `t + 1`;
        `energy_pred_next[t]` is `Hhat_{t+1}` made at `t`, NaN where the history is invalid.
        """
        probes: dict[str, np.ndarray] = {}
        device = self.device
        if self.shadow is not None:
            probes["ph_x"] = (
                self.shadow.project(torch.as_tensor(deter, device=device)).cpu().numpy()
            )
        if self.energy_model is not None:
            qpos = torch.as_tensor(trace["qpos"], device=device, dtype=torch.float32)  # (T, d_q)
            is_first = torch.as_tensor(trace["is_first"], device=device).bool()  # (T,)
            action = torch.as_tensor(trace["action"], device=device, dtype=torch.float32)
            # The trace as one window: window step w = trace step t (batch step t - 1).
            history, valid = self.energy_model.histories(qpos[None], is_first[None, 1:])
            history, valid = history[0], valid[0]  # (T-1, k, d_q), (T-1,): trace steps 1..T-1
            current = np.full(len(qpos), np.nan)
            post_action = np.full(len(qpos), np.nan)
            steps = torch.nonzero(valid).squeeze(-1)
            if len(steps):
                with torch.enable_grad():  # the field needs grad_q H
                    energy_t, energy_next, _, _ = self.energy_model.step(
                        history[steps], action[steps + 1].clamp(-1, 1), self.dt
                    )
                index = (steps + 1).cpu().numpy()
                current[index] = self.energy_model.denormalise(energy_t).detach().cpu().numpy()
                post_action[index] = (
                    self.energy_model.denormalise(energy_next).detach().cpu().numpy()
                )
            probes["energy_true"] = np.asarray(trace["energy"], dtype=np.float64).sum(-1)
            probes["energy_pred_current"] = current
            probes["energy_pred_next"] = post_action
        return probes
