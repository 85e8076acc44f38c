"""Explicit branch of PH-Dreamer: a kinematics-aware port-Hamiltonian energy model.

Paper: PH-Dreamer, §3.2, Eqs. 4-6; docs/methods/ph_dreamer.md §2-§3 and gaps G9-G15.

From a history of generalized coordinates `q_{t-k+1..t}` (MuJoCo `qpos`, G9) a temporal conv
net infers the momentum `p_t`; the energy is `H(q, p) = V(q) + 1/2 p^T M^{-1}(q) p` with
`M^{-1} = L L^T` (Eq. 4); the powers are `P_work = qdot^T G(q) atilde` and
`P_diss = qdot^T D(q, p) qdot` (Eq. 5); the induced port-Hamiltonian field (G11)

    qdot = grad_p H,    pdot = -grad_q H - D(q, p) grad_p H + G(q) atilde

has `dH/dt = P_work - P_diss` exactly, and one RK4 step of it with `atilde = phi(a)` held gives
`(q_{t+1}, p_{t+1})` and `Hhat_{t+1} = H(q_{t+1}, p_{t+1})` (Eq. 6), differentiable in `a`.

Every op acts on one sample at a time (no batch norm, no batch statistics in the forward
pass), so `grad_a sum_i Hhat_i` is the per-sample gradient the constraints (card §4) need.
Energies are in running-normalised units; `denormalise` maps them to joules (G15).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from phbench.host_mirror import HostMirroredBuffers
from phbench.ph.integrators import rk4_step
from phbench.ph.ph_rssm import backbone_init_

HINGE, SLIDE = "hinge", "slide"


@dataclass(frozen=True)
class JointSpec:
    """Kind of every generalized coordinate and the index of the horizontal root slide.

    Attributes:
        kinds: per `q` index, "hinge" (an angle) or "slide" (a length).
        rootx: index of the slide joint named `rootx` (horizontal position), or None (reacher).
    """

    kinds: tuple[str, ...]
    rootx: int | None = None

    def __post_init__(self) -> None:
        if any(kind not in (HINGE, SLIDE) for kind in self.kinds):
            raise ValueError(f"joint kinds must be {HINGE!r} or {SLIDE!r}, got {self.kinds}")
        if self.rootx is not None and self.kinds[self.rootx] != SLIDE:
            raise ValueError(f"rootx must index a slide joint, got {self.kinds[self.rootx]}")

    @property
    def dim(self) -> int:
        """`d_q`, the number of generalized coordinates."""
        return len(self.kinds)

    @property
    def slides(self) -> list[int]:
        """Slide indices entering the configuration features (rootx excluded: G9)."""
        return [i for i, k in enumerate(self.kinds) if k == SLIDE and i != self.rootx]

    @property
    def hinges(self) -> list[int]:
        """Hinge indices (features sin and cos)."""
        return [i for i, k in enumerate(self.kinds) if k == HINGE]

    @property
    def feature_dim(self) -> int:
        """Size of `c(q)`: raw slides without rootx plus (sin, cos) of each hinge."""
        return len(self.slides) + 2 * len(self.hinges)

    @classmethod
    def from_physics(cls, physics: Any) -> JointSpec:
        """Read the joint kinds in `qpos` order from a dm_control `Physics`.

        Every joint of the tasks used here is a 1-dof hinge or slide, so `nq = nv = njnt`; other
        joint types (free, ball) are refused rather than silently mis-featurised.
        """
        import mujoco

        model = physics.model
        kinds: list[str | None] = [None] * model.nq
        rootx = None
        for joint in range(model.njnt):
            kind = int(model.jnt_type[joint])
            address = int(model.jnt_qposadr[joint])
            if kind == mujoco.mjtJoint.mjJNT_HINGE:
                kinds[address] = HINGE
            elif kind == mujoco.mjtJoint.mjJNT_SLIDE:
                kinds[address] = SLIDE
                if model.id2name(joint, "joint") == "rootx":
                    rootx = address
            else:
                raise ValueError(
                    f"joint {model.id2name(joint, 'joint')} has unsupported type {kind}"
                )
        if any(kind is None for kind in kinds):
            raise ValueError(f"qpos entries without a 1-dof joint: {kinds}")
        return cls(tuple(kinds), rootx)


def joint_spec_for_task(task: str) -> JointSpec:
    """The JointSpec of a DMC task id such as `walker_walk` (loads the suite model, no render)."""
    from dm_control import suite

    domain, name = task.split("_", 1)
    return JointSpec.from_physics(suite.load(domain, name).physics)


def _mlp(in_dim: int, hidden: tuple[int, ...], out_dim: int) -> nn.Sequential:
    """Linear -> SiLU blocks, then a linear output; SiLU so that third derivatives exist (G14)."""
    layers: list[nn.Module] = []
    for width in hidden:
        layers += [nn.Linear(in_dim, width), nn.SiLU()]
        in_dim = width
    layers.append(nn.Linear(in_dim, out_dim))
    return nn.Sequential(*layers)


class EnergyModel(HostMirroredBuffers):
    """Energy world model on `(q, p)` with momentum inferred from a `q` history (card §2).

    Args:
        joints: kinds of the generalized coordinates and the rootx index.
        act_dim: `A`.
        history: `k`, frames of `q` ending at `t` (the TCN's receptive field is 4, G10).
        hidden: width of the `V`, `L`, `G`, `D` networks.
        tcn_channels: channels of the momentum TCN.
        action_hidden: width of the action transform `phi`.
        decay: EMA rate of the running normalisers.
    """

    def __init__(
        self,
        joints: JointSpec,
        act_dim: int,
        history: int = 4,
        hidden: int = 128,
        tcn_channels: int = 64,
        action_hidden: int = 64,
        decay: float = 0.99,
    ) -> None:
        super().__init__()
        if history != 4:
            raise ValueError(f"the momentum TCN has receptive field 4 (G10), got history={history}")
        self.joints, self.act_dim, self.history, self.decay = joints, act_dim, history, decay
        dq, dc = joints.dim, joints.feature_dim
        self.register_buffer("_slides", torch.tensor(joints.slides, dtype=torch.long), False)
        self.register_buffer("_hinges", torch.tensor(joints.hinges, dtype=torch.long), False)
        rows, cols = torch.tril_indices(dq, dq)  # row-wise fill of the lower triangle
        self.register_buffer("_tril_rows", rows, False)
        self.register_buffer("_tril_cols", cols, False)
        self.register_buffer("_tril_diag", (rows == cols).nonzero().squeeze(-1), False)

        # p_t = f_p(q_{t-3..t}): per frame [q_tau - q_t, c(q_tau)]; causal convs, dilation 1, 2.
        self.tcn = nn.Sequential(
            nn.Conv1d(dq + dc, tcn_channels, kernel_size=2),
            nn.SiLU(),
            nn.Conv1d(tcn_channels, tcn_channels, kernel_size=2, dilation=2),
            nn.SiLU(),
        )
        self.tcn_out = nn.Linear(tcn_channels, dq)
        self.potential_net = _mlp(dc, (hidden, hidden), 1)  # V(q)
        self.mass_net = _mlp(dc, (hidden, hidden), dq * (dq + 1) // 2)  # L(q)
        self.port_net = _mlp(dc, (hidden,), dq * act_dim)  # G(q)
        self.damping_net = _mlp(dc + dq, (hidden,), dq)  # D(q, p)
        self.action_net = _mlp(act_dim, (action_hidden,), act_dim)  # atilde = phi(a)
        backbone_init_(self)

        # Running normalisers (G15): energy mean/var, per-dim var of q_{t+1} - q_t.
        self.register_buffer("energy_mean", torch.zeros(()))
        self.register_buffer("energy_var", torch.ones(()))
        self.register_buffer("dq_var", torch.ones(dq))
        self.register_mirrored("initialised", False, torch.bool)
        self.register_mirrored("frozen", False, torch.bool)

    # -- components of the card's §2 ----------------------------------------------------------
    def features(self, q: Tensor) -> Tensor:
        """Configuration features `c(q)`: slides raw (no rootx), hinges as (sin, cos).

        Shapes: q (..., d_q) -> (..., d_c).
        """
        angles = q[..., self._hinges]
        return torch.cat([q[..., self._slides], angles.sin(), angles.cos()], -1)

    def momentum(self, q_hist: Tensor) -> Tensor:
        """`p_t = f_p(q_{t-k+1..t})`, translation-invariant in every coordinate difference.

        Shapes: q_hist (N, k, d_q) -> (N, d_q).
        """
        assert q_hist.shape[1:] == (self.history, self.joints.dim), q_hist.shape
        relative = q_hist - q_hist[:, -1:]  # rootx only ever enters as q^rootx_tau - q^rootx_t
        frames = torch.cat([relative, self.features(q_hist)], -1)  # (N, k, d_q + d_c)
        hidden = self.tcn(frames.transpose(1, 2))  # (N, C, 1): receptive field = k
        return self.tcn_out(hidden[..., -1])

    def potential(self, q: Tensor) -> Tensor:
        """`V(q)`. Shapes: q (N, d_q) -> (N,)."""
        return self.potential_net(self.features(q)).squeeze(-1)

    def inverse_mass_factor(self, q: Tensor) -> Tensor:
        """Triangular `L(q)`, diagonal `softplus + 1e-3`. Shapes: (N, d_q) -> (N, d_q, d_q)."""
        entries = self.mass_net(self.features(q))  # (N, d_q (d_q + 1) / 2)
        diag = self._tril_diag
        entries = entries.index_copy(-1, diag, F.softplus(entries[..., diag]) + 1e-3)
        dq = self.joints.dim
        factor = entries.new_zeros(*entries.shape[:-1], dq, dq)
        factor[..., self._tril_rows, self._tril_cols] = entries
        return factor

    def inverse_mass(self, q: Tensor) -> Tensor:
        """`M^{-1}(q) = L L^T`, positive definite. Shapes: (N, d_q) -> (N, d_q, d_q)."""
        factor = self.inverse_mass_factor(q)
        return factor @ factor.transpose(-1, -2)

    def input_port(self, q: Tensor) -> Tensor:
        """`G(q)`. Shapes: q (N, d_q) -> (N, d_q, A)."""
        return self.port_net(self.features(q)).unflatten(-1, (self.joints.dim, self.act_dim))

    def damping(self, q: Tensor, p: Tensor) -> Tensor:
        """Diagonal of `D(q, p)`, `softplus + 1e-4 > 0`. Shapes: (N, d_q), (N, d_q) -> (N, d_q)."""
        return F.softplus(self.damping_net(torch.cat([self.features(q), p], -1))) + 1e-4

    def transform_action(self, action: Tensor) -> Tensor:
        """`atilde = phi(a)`. Shapes: (N, A) -> (N, A)."""
        return self.action_net(action)

    # -- energy, velocity, powers, field ----------------------------------------------------
    def hamiltonian(self, q: Tensor, p: Tensor) -> Tensor:
        """`H = V(q) + 1/2 p^T L L^T p` (Eq. 4). Shapes: (N, d_q), (N, d_q) -> (N,)."""
        lt_p = (self.inverse_mass_factor(q).transpose(-1, -2) @ p.unsqueeze(-1)).squeeze(-1)
        return self.potential(q) + 0.5 * lt_p.pow(2).sum(-1)

    def velocity(self, q: Tensor, p: Tensor) -> Tensor:
        """`qdot = grad_p H = M^{-1}(q) p`, closed form. Shapes: (N, d_q), (N, d_q) -> (N, d_q)."""
        return (self.inverse_mass(q) @ p.unsqueeze(-1)).squeeze(-1)

    def grad_q_hamiltonian(self, q: Tensor, p: Tensor) -> Tensor:
        """`grad_q H(q, p)` by autograd, graph kept. Shapes: (N, d_q), (N, d_q) -> (N, d_q)."""
        with torch.enable_grad():
            if not q.requires_grad:
                q = q.detach().requires_grad_(True)
            (grad,) = torch.autograd.grad(self.hamiltonian(q, p).sum(), q, create_graph=True)
        return grad

    def powers(self, q: Tensor, p: Tensor, atilde: Tensor) -> tuple[Tensor, Tensor]:
        """`(P_work, P_diss) = (qdot^T G atilde, qdot^T D qdot)` (Eq. 5).

        Shapes: q (N, d_q), p (N, d_q), atilde (N, A) -> (N,), (N,).
        """
        qdot = self.velocity(q, p)
        force = (self.input_port(q) @ atilde.unsqueeze(-1)).squeeze(-1)  # (N, d_q)
        return (qdot * force).sum(-1), (self.damping(q, p) * qdot.pow(2)).sum(-1)

    def field(self, q: Tensor, p: Tensor, atilde: Tensor) -> tuple[Tensor, Tensor]:
        """The induced PH dynamics (G11): `qdot = grad_p H`, `pdot = -grad_q H - D qdot + G atilde`.

        Shapes: q (N, d_q), p (N, d_q), atilde (N, A) -> qdot (N, d_q), pdot (N, d_q).
        """
        qdot = self.velocity(q, p)
        force = (self.input_port(q) @ atilde.unsqueeze(-1)).squeeze(-1)  # (N, d_q)
        pdot = -self.grad_q_hamiltonian(q, p) - self.damping(q, p) * qdot + force
        return qdot, pdot

    def step(
        self, q_hist: Tensor, action: Tensor, dt: float
    ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """Current energy and one RK4 step of the field with `atilde = phi(a)` held (Eq. 6).

        The integration runs with rootx relative to `q^rootx_t` (V, L, G, D never see it, so
        the dynamics are translation invariant) and `q_next` is shifted back to absolute rootx.

        Args:
            q_hist: `q_{t-k+1..t}`.
            action: the executed action `a_t` (its graph is kept: the step is differentiable).
            dt: the task's agent control period (G12).

        Returns:
            `(H_t, Hhat_{t+1}, q_{t+1}, p_{t+1})`, energies in normalised units.

        Shapes:
            q_hist (N, k, d_q), action (N, A) -> (N,), (N,), (N, d_q), (N, d_q).
        """
        assert action.shape == (q_hist.shape[0], self.act_dim), (q_hist.shape, action.shape)
        dtype = self.tcn_out.weight.dtype
        with torch.autocast(q_hist.device.type, enabled=False):
            q_hist, action = q_hist.to(dtype), action.to(dtype)
            q_t = q_hist[:, -1]
            offset = torch.zeros_like(q_t)
            if self.joints.rootx is not None:
                offset[:, self.joints.rootx] = q_t[:, self.joints.rootx]
            q_t = q_t - offset
            p_t = self.momentum(q_hist)
            atilde = self.transform_action(action)
            q_next, p_next = rk4_step(lambda s: self.field(s[0], s[1], atilde), (q_t, p_t), dt)
            energy_t = self.hamiltonian(q_t, p_t)
            energy_next = self.hamiltonian(q_next, p_next)
        return energy_t, energy_next, q_next + offset, p_next

    # -- normalisers ---------------------------------------------------------------------------
    def energy_std(self) -> Tensor:
        """Running std of the MuJoCo energy (joules)."""
        return self.energy_var.clamp_min(1e-12).sqrt()

    def normalise(self, energy: Tensor) -> Tensor:
        """Joules -> model units, `(E - mu_E) / sigma_E`."""
        return (energy - self.energy_mean) / self.energy_std()

    def denormalise(self, energy: Tensor) -> Tensor:
        """Model units -> joules, `H sigma_E + mu_E`."""
        return energy * self.energy_std() + self.energy_mean

    @torch.no_grad()
    def update_normalisers(self, energy: Tensor, dq: Tensor) -> None:
        """EMA (rate `decay`) of energy mean/var and per-dim var of `q_{t+1} - q_t`.

        The first call sets the statistics to the batch's, so early updates do not fit a bias
        towards the zero/one initial values. A frozen model (stage 2) keeps its statistics.

        Shapes: energy (M,), dq (M, d_q).
        """
        if self.host("frozen") or energy.numel() < 2:
            return
        mean, var, dq_var = energy.mean(), energy.var(unbiased=False), dq.var(0, unbiased=False)
        if not self.host("initialised"):
            self.energy_mean.copy_(mean)
            self.energy_var.copy_(var)
            self.dq_var.copy_(dq_var)
            self.set_mirrored("initialised", True)
            return
        self.energy_mean.lerp_(mean, 1 - self.decay)
        self.energy_var.lerp_(var, 1 - self.decay)
        self.dq_var.lerp_(dq_var, 1 - self.decay)

    def freeze(self, frozen: bool = True) -> None:
        """Stop (or resume) normaliser updates; checkpointed with the buffers."""
        self.set_mirrored("frozen", frozen)

    # -- stage-1 objective of the card's §3 -----------------------------------------------------
    def samples(
        self, qpos: Tensor, energy: Tensor, action: Tensor, is_first: Tensor
    ) -> dict[str, Tensor]:
        """Cut a replay window into per-step samples with a valid history and successor.

        Alignment (docs/backbone.md §2): the window holds the context step plus the T batch steps,
        and batch `action[t]` is the action chosen at window step `t` (it led to window `t+1`):

            window step w:       0 (context)  1         2      ...   T
            batch step t:        -            0         1            T-1
            qpos / energy:       q'_0         q'_1      q'_2         q'_T      (index w)
            is_first:            (unknown)    if[0]     if[1]        if[T-1]   (batch index w-1)
            action after w:      action[0]    action[1] action[2]    -         (batch index w)

            sample at w (w = k-1 .. T-1):  history q'_{w-k+1..w}, action[w], successor q'_{w+1}
            valid iff no window step in w-k+2 .. w+1 is an episode start (the history may
            begin at an episode start; the context step's flag is never needed)

        The shifted history `q'_{w-k+2..w+1}` (target of the momentum consistency) lies in
        the same range, so the same mask covers it.

        Returns:
            dict with `history` (M, k, d_q), `history_next` (M, k, d_q), `q_next` (M, d_q),
            `action` (M, A), `energy` (M,), `energy_next` (M,) for the M valid samples.

        Shapes:
            qpos (B, T+1, d_q), energy (B, T+1), action (B, T, A), is_first (B, T).
        """
        B, W, dq = qpos.shape
        T, k = W - 1, self.history
        assert energy.shape == (B, W) and action.shape[:2] == (B, T), (energy.shape, action.shape)
        assert is_first.shape == (B, T) and dq == self.joints.dim, (is_first.shape, qpos.shape)
        first = torch.cat([is_first.new_zeros(B, 1), is_first], 1).bool()  # (B, T+1), by w
        windows = qpos.unfold(1, k + 1, 1).transpose(-1, -2)  # (B, T+1-k, k+1, d_q), w = s+k-1
        valid = ~first.unfold(1, k + 1, 1)[..., 1:].any(-1)  # (B, T+1-k)
        energies = energy.unfold(1, k + 1, 1)  # (B, T+1-k, k+1)
        return {
            "history": windows[:, :, :k][valid],
            "history_next": windows[:, :, 1:][valid],
            "q_next": windows[:, :, k][valid],
            "action": action[:, k - 1 :][valid],
            "energy": energies[..., k - 1][valid],
            "energy_next": energies[..., k][valid],
        }

    def histories(self, qpos: Tensor, is_first: Tensor) -> tuple[Tensor, Tensor]:
        """The `q` history ending at every batch step, and whether it lies in one episode.

        Batch step `t` is window step `w = t + 1` (see `samples`); its history is window steps
        `w-k+1 .. w`, valid when `w >= k - 1` and no step in `w-k+2 .. w` starts an episode.

        Shapes: qpos (B, T+1, d_q), is_first (B, T) -> history (B, T, k, d_q), valid (B, T).
        """
        B, T = is_first.shape
        k = self.history
        assert qpos.shape[:2] == (B, T + 1), (qpos.shape, is_first.shape)
        first = torch.cat([is_first.new_zeros(B, 1), is_first], 1).bool()  # (B, T+1), by w
        pad = k - 2  # batch steps t < k - 2 would need frames before the context step
        history = qpos.unfold(1, k, 1).transpose(-1, -2)  # (B, T+2-k, k, d_q), t = k-2 .. T-1
        crossing = first.unfold(1, k, 1)[..., 1:].any(-1)  # (B, T+2-k)
        filler = history[:, :1].expand(B, pad, k, qpos.shape[-1])  # masked out below
        history = torch.cat([filler, history], 1)  # (B, T, k, d_q)
        valid = torch.cat([crossing.new_ones(B, pad), crossing], 1).logical_not()  # (B, T)
        return history, valid

    def loss(
        self, qpos: Tensor, energy: Tensor, action: Tensor, is_first: Tensor, dt: float
    ) -> tuple[Tensor, dict[str, Tensor]]:
        """`L_energy = L_H + L_q + L_p` on a replay batch (card §3), fp32 outside autocast.

        Updates the running normalisers first (unless frozen), then
        `L_H = mean[(H_t - Etilde_t)^2 + (Hhat_{t+1} - Etilde_{t+1})^2]`,
        `L_q = mean ||(qhat_{t+1} - q_{t+1}) / s_q||^2 / d_q`,
        `L_p = mean ||phat_{t+1} - sg(f_p(q_{t-k+2..t+1}))||^2 / d_q`.

        Args:
            qpos: `q` at window steps 0..T (context step included).
            energy: MuJoCo potential + kinetic energy (joules) at window steps 0..T.
            action: the batch actions (raw samples; clipped here to the executed control).
            is_first: batch episode-start flags (batch step t = window step t + 1).
            dt: the task's agent control period.

        Returns:
            `(L_energy, stats)` with the three terms, the number of samples, the normaliser
            state and the batch Pearson r of `H_t` against the energy target.

        Shapes:
            qpos (B, T+1, d_q), energy (B, T+1), action (B, T, A), is_first (B, T) -> scalar.
        """
        dtype = self.tcn_out.weight.dtype
        with torch.autocast(qpos.device.type, enabled=False):
            batch = self.samples(
                qpos.detach().to(dtype),
                energy.detach().to(dtype),
                action.detach().to(dtype).clamp(-1, 1),  # MuJoCo clamps ctrl to [-1, 1] (G13)
                is_first,
            )
            dq = self.joints.dim
            delta = batch["q_next"] - batch["history"][:, -1]  # (M, d_q), rootx relative
            self.update_normalisers(torch.cat([batch["energy"], batch["energy_next"]]), delta)
            if len(delta) == 0:
                zero = sum(p.sum() for p in self.parameters()) * 0.0
                return zero, {"samples": torch.zeros(())}
            energy_t, energy_next, q_next, p_next = self.step(batch["history"], batch["action"], dt)
            target_t, target_next = (
                self.normalise(batch["energy"]),
                self.normalise(batch["energy_next"]),
            )
            loss_h = ((energy_t - target_t).pow(2) + (energy_next - target_next).pow(2)).mean()
            # floor 1e-4 (m or rad per agent step): a joint that has not moved yet must not get
            # an unbounded weight in L_q
            scale = self.dq_var.sqrt().clamp_min(1e-4)
            loss_q = ((q_next - batch["q_next"]) / scale).pow(2).sum(-1).mean() / dq
            p_target = self.momentum(batch["history_next"]).detach()
            loss_p = (p_next - p_target).pow(2).sum(-1).mean() / dq
            with torch.no_grad():
                stats = {
                    "energy_h": loss_h.detach(),
                    "energy_q": loss_q.detach(),
                    "energy_p": loss_p.detach(),
                    "samples": torch.tensor(float(len(delta))),
                    "energy_mean": self.energy_mean.clone(),
                    "energy_std": self.energy_std(),
                    "pearson_current": _pearson(energy_t.detach(), target_t),
                }
        return loss_h + loss_q + loss_p, stats


def _pearson(x: Tensor, y: Tensor) -> Tensor:
    """Pearson correlation of two 1-d tensors (0 when either is constant)."""
    x, y = x - x.mean(), y - y.mean()
    denominator = (x.pow(2).sum() * y.pow(2).sum()).sqrt()
    return (x * y).sum() / denominator.clamp_min(1e-12)
