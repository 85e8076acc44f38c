"""WorldModelAgent: the one training step and acting policy that every method shares.

Read this file top-down: the hooks a method may override come first, the shared machinery
(world-model pass, losses, imagination, optimisation, acting) after. Spec: docs/backbone.md.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from typing import Any

import lightning as L
import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from torch import Tensor

from phbench.batch import Batch
from phbench.behavior import ActorCritic, Imagination
from phbench.host_mirror import HostMirroredBuffers, refresh_all_host_copies
from phbench.loggers import MetricMeans
from phbench.nets.dists import TwoHot, bernoulli_log_prob
from phbench.nets.encoder import ConvEncoder
from phbench.nets.layers import MLP
from phbench.nets.rssm import RSSM, State, categorical_kl
from phbench.optim import LaProp, adaptive_clip_

__all__ = ["Batch", "NonFiniteLossError", "State", "WorldModelAgent", "WorldModelPass"]


class NonFiniteLossError(RuntimeError):
    """The summed loss was NaN or infinite. Checked at every update (`state_restored`: the
    agent's state is then the one before that update, `WorldModelAgent.training_step`), or,
    with `check_finite_every_update` off, when the metrics are next read (the agent's state is
    then not restored; the last checkpoint, written after a finite read, is)."""

    def __init__(self, message: str, state_restored: bool = True) -> None:
        super().__init__(message)
        self.state_restored = state_restored


@dataclass
class WorldModelPass:
    """What the posterior rollout over a batch produced.

    Shapes: embed (B, T, E); post State (B, T, D), (B, T, S, K); post_logits, prior_logits
    (B, T, S, K); feat (B, T, F). `extras` holds method-specific tensors (e.g. target branches).
    """

    embed: Tensor
    post: State
    post_logits: Tensor
    prior_logits: Tensor
    feat: Tensor
    extras: dict[str, Any] = field(default_factory=dict)


@dataclass
class ActState:
    """Acting state of N envs: the latent after the last observation and the last action."""

    latent: State
    action: Tensor


class WorldModelAgent(L.LightningModule, HostMirroredBuffers, abc.ABC):
    """Encoder -> RSSM -> heads, with an actor-critic learned in imagination.

    Subclasses implement `representation_losses` and may override the other hooks below.
    Optimisation (one LaProp step over the summed scaled losses, with AGC), acting
    (`act`: image (N, C, H, W) uint8 -> action (N, A)), metric names and checkpoint contents
    are shared. Losses come back named and unscaled; `loss_scales[name]` weights each one.
    """

    def __init__(
        self,
        *,
        name: str,
        display_name: str,
        obs_shape: tuple[int, int, int],
        act_dim: int,
        model: DictConfig,
        optim: DictConfig,
        loss_scales: dict[str, float],
        kl_free: float = 1.0,
        env_spec: dict[str, Any] | None = None,
        budget_frames: int = 0,
    ) -> None:
        super().__init__()
        self.automatic_optimization = False  # one LaProp step per batch, with AGC
        self.name, self.display_name = name, display_name
        self.obs_shape, self.act_dim = tuple(obs_shape), act_dim
        self.model_cfg = model
        self.optim_cfg = optim
        self.loss_scales = dict(
            OmegaConf.to_container(loss_scales)
            if isinstance(loss_scales, DictConfig)
            else loss_scales
        )
        self.kl_free = kl_free
        self.env_spec = dict(env_spec or {})
        self.budget_frames = int(budget_frames)
        # Env frames seen so far; the loop sets it (`set_env_frames`), schedules read it (on the
        # host: `frames_seen`), checkpoints keep it.
        self.register_mirrored("env_frames", 0, torch.long)
        # Off: the loss's finiteness is read with the metrics (no host sync in an update; the
        # train command turns it off on CUDA). On: read before each optimiser step, which on
        # CPU costs nothing (CPU kernels have finished when they return).
        self.check_finite_every_update = True

        self.encoder = ConvEncoder(self.obs_shape, **model.encoder)  # (B, T, C, H, W) -> (B, T, E)
        self.dynamics = self.build_dynamics(model)
        self.feat_dim = self.dynamics.feat_dim
        self.reward_head = MLP(self.feat_dim, model.units, 1, 255, outscale=0.0)
        self.continue_head = MLP(self.feat_dim, model.units, 1, 1, outscale=1.0)
        self.twohot = TwoHot()
        self.behavior = ActorCritic(
            self.feat_dim, act_dim, units=model.units, **model.get("behavior", {})
        )
        self._grad_norm = torch.zeros(())
        # Training metrics: this update's (`log_train`), then their running sums on the device;
        # the loop writes their means to the loggers (`flush_train_metrics`).
        self._update_logs: dict[str, Tensor | float] = {}
        self.train_metrics = MetricMeans()

    # -- hooks a method may override ---------------------------------------------------------
    def build_dynamics(self, model: DictConfig) -> RSSM:
        """The latent dynamics; methods that change the RSSM override this."""
        return RSSM(self.encoder.out_dim, self.act_dim, **model.rssm)

    @abc.abstractmethod
    def representation_losses(self, batch: Batch, wm: WorldModelPass) -> dict[str, Tensor]:
        """The objective that shapes the latent space, as named unscaled losses."""

    def auxiliary_losses(self, batch: Batch, wm: WorldModelPass) -> dict[str, Tensor]:
        """Extra world-side losses (e.g. PH-Dreamer's shadow transition). Default: none."""
        return {}

    def actor_losses(
        self, batch: Batch, wm: WorldModelPass, imag: Imagination
    ) -> dict[str, Tensor]:
        """Extra actor-side losses (e.g. PH-Dreamer's energy constraints). Default: none."""
        return {}

    def on_update_end(self, metrics: dict[str, Tensor]) -> None:
        """Called after the optimiser step (EMA targets, dual ascent, ...). Default: nothing."""

    def adjust_gradients(self) -> None:
        """Called between backward (unscaled gradients) and AGC, e.g. to freeze a parameter
        that must stay in the optimiser (DreamerPro's prototypes). Default: nothing."""

    def online_images(self, batch: Batch) -> Tensor:
        """Images the online encoder sees in training (HRSSM masks them). (B, T, C, H, W),
        uint8 or float in the 0..255 range (the encoder divides by 255)."""
        return batch.image

    def imagination_start(self, batch: Batch, wm: WorldModelPass) -> State:
        """Start states of imagination, also written back to the replay. (B, T, ...)."""
        return wm.post

    def evaluation_probes(
        self, trace: dict[str, np.ndarray], deter: np.ndarray
    ) -> dict[str, np.ndarray]:
        """Method-specific arrays for probes.npz from the final evaluation's first episode.

        `trace` holds per agent step (T, ...) arrays: qpos, qvel, energy, action, is_first, ...;
        `deter` (T, D) the posterior deter after each observation. Default: none.
        """
        return {}

    def world_model_frozen(self) -> bool:
        """True while the world model must not change (PH-Dreamer's stage 2)."""
        return False

    def stage_start_frames(self) -> tuple[int, ...]:
        """Env frames at which a later training stage begins; every run keeps its checkpoint
        pair there (phbench.loop), so forks can start from it. Default: none."""
        return ()

    def start_fork(self, checkpoint: dict[str, Any]) -> None:
        """Adapt another run's checkpoint (its `state_dict`) before a fork of this config loads
        it (phbench.fork), e.g. to state a stage has not begun to use. Default: nothing."""

    # -- shared machinery; methods do not override below this line -----------------------
    def world_model_pass(self, batch: Batch) -> WorldModelPass:
        """Encode the batch and filter it through the RSSM from the stored context latents."""
        embed = self.encoder(self.online_images(batch))  # (B, T, E)
        post, post_logits = self.dynamics.observe(embed, batch.action, batch.is_first, batch.init)
        prior_logits = self.dynamics.prior_logits(post.deter)  # same h_t as the posterior
        return WorldModelPass(embed, post, post_logits, prior_logits, self.dynamics.feat(post))

    def world_model_losses(self, batch: Batch, wm: WorldModelPass) -> dict[str, Tensor]:
        """KL dyn/rep with free bits, reward and continue likelihoods (docs/backbone.md §6)."""
        kl_dyn = categorical_kl(wm.post_logits.detach(), wm.prior_logits)  # (B, T)
        kl_rep = categorical_kl(wm.post_logits, wm.prior_logits.detach())
        # The KL before free bits: `loss/dyn` is clipped at kl_free, so it cannot tell a posterior
        # that carries less than kl_free nats beyond the prior (a collapsed one) from one at it.
        self.log_train({"wm/kl_raw": kl_dyn.detach().mean()})
        reward_logits = self.reward_head(wm.feat)
        cont_logits = self.continue_head(wm.feat).squeeze(-1)
        return {
            "dyn": kl_dyn.clamp(min=self.kl_free).mean(),  # clamp: no gradient below free bits
            "rep": kl_rep.clamp(min=self.kl_free).mean(),
            "reward": -self.twohot.log_prob(reward_logits, batch.reward).mean(),
            "cont": -bernoulli_log_prob(cont_logits, 1.0 - batch.is_terminal.float()).mean(),
        }

    def training_step(self, batch: Batch, batch_idx: int) -> dict[str, Tensor]:
        """One update: all losses from the pre-update parameters, one backward, one step.

        A non-finite loss leaves the agent as it was before the call: some state changes before
        the loss exists (the slow critic's EMA step, the return normaliser's quantiles, method
        normalisers), so every such tensor is copied first and put back before the error
        propagates. The copy uses no RNG and changes nothing a finite update computes.
        """
        saved = self.state_changed_outside_optimizer()
        snapshot = [t.clone() for t in saved]
        try:
            return self.update_step(batch)
        except NonFiniteLossError:
            with torch.no_grad():
                torch._foreach_copy_(saved, snapshot)
            refresh_all_host_copies(self)  # counters and flags the update may have moved
            raise

    def state_changed_outside_optimizer(self) -> list[Tensor]:
        """Every tensor an update may change before its optimiser step: all buffers and the
        parameters the optimiser does not train (slow critic, EMA/target copies). Trainable
        parameters change only in the step, which a non-finite loss never reaches."""
        return [*self.buffers(), *(p for p in self.parameters() if not p.requires_grad)]

    def update_step(self, batch: Batch) -> dict[str, Tensor]:
        """The body of `training_step` (which restores the state if it raises)."""
        self.behavior.update_slow_critic()
        losses, metrics, start = self.update_losses(batch)
        metrics |= self.optimize(losses)
        self.on_update_end(metrics)
        self.log_metrics(losses, metrics)
        return {"latent": start.detach()}

    def update_losses(self, batch: Batch) -> tuple[dict[str, Tensor], dict[str, Tensor], State]:
        """Every loss of one update, from the pre-update parameters, with the actor-critic's
        metrics and the imagination start states: the part `phbench.compiled` compiles, its
        backward included."""
        frozen = self.world_model_frozen()
        losses: dict[str, Tensor] = {}
        # Mixed precision (precision=bf16-mixed | 16-mixed) is applied around this method by
        # Lightning's precision plugin, which also scales and unscales fp16 gradients.
        with torch.set_grad_enabled(not frozen):
            wm = self.world_model_pass(batch)
        if not frozen:
            losses |= self.world_model_losses(batch, wm)
            losses |= self.representation_losses(batch, wm)
            losses |= self.auxiliary_losses(batch, wm)
        start = self.imagination_start(batch, wm)  # (B, T, ...)
        imag = self.behavior.imagine(
            self.dynamics, start.flatten(), self.reward_head, self.continue_head
        )
        ac_losses, metrics = self.behavior.losses(imag)
        losses |= ac_losses
        bootstrap = imag.returns[:, 0].reshape(batch.shape)  # R_0 from each batch state
        feat = wm.feat.detach() if frozen else wm.feat  # frozen: repval trains the critic only
        losses["repval"] = self.behavior.replay_value_loss(
            feat, batch.reward, batch.is_last, batch.is_terminal, bootstrap
        )
        losses |= self.actor_losses(batch, wm, imag)
        return losses, metrics, start

    def scaled_total(self, losses: dict[str, Tensor]) -> Tensor:
        missing = sorted(set(losses) - set(self.loss_scales))
        if missing:
            raise KeyError(
                f"{self.name}: no loss scale for {missing}; add them to loss_scales in "
                f"configs/method/{self.name}.yaml (known: {sorted(self.loss_scales)})"
            )
        return sum(self.loss_scales[k] * v.float() for k, v in losses.items())

    # Under fp16 AMP (precision=16-mixed) this many skipped updates in a row (a non-finite loss
    # or gradients) stop the run, at the next train.csv row; fewer are only skipped.
    MAX_FP16_SKIPS_IN_A_ROW = 20

    def optimize(self, losses: dict[str, Tensor]) -> dict[str, Tensor]:
        """Scaled sum -> one backward -> (unscale) -> adjust_gradients, AGC -> LaProp step.

        Under fp32 and bf16 a non-finite loss raises `NonFiniteLossError` here when
        `check_finite_every_update` is on (one host read), else when the metrics are next read.
        Under fp16 AMP an overflow is expected now and then and nothing is read on the host: the
        loss scaler finds non-finite gradients and lowers its scale, LaProp skips its step on
        the device (also for a non-finite loss with finite gradients), the update is counted as
        `opt/fp16_skipped` in train.csv and in LaProp's warm-up, and `MAX_FP16_SKIPS_IN_A_ROW`
        skips in a row stop the run when the metrics are next read (`check_fp16_skips`)."""
        total = self.scaled_total(losses)
        scaler = self.fp16_scaler()
        if scaler is None and self.check_finite_every_update and not torch.isfinite(total):
            bad = sorted(k for k, v in losses.items() if not torch.isfinite(v))
            raise NonFiniteLossError(
                f"{self.name}: non-finite loss {bad} at env frame {self.frames_seen}"
            )
        optimizer = self.optimizers()
        optimizer.zero_grad(set_to_none=True)
        self.manual_backward(total)
        if scaler is not None:  # skipped too where the gradients happen to be finite
            optimizer.optimizer.also_skip = ~torch.isfinite(total.detach())
        optimizer.step()  # Lightning (un)scales, calls on_before_optimizer_step, steps, counts
        metrics = {"opt/loss_total": total.detach(), "opt/grad_norm": self._grad_norm}
        if scaler is not None:
            optimizer.optimizer.also_skip = None
            metrics |= self.count_fp16_step(optimizer.optimizer.last_step_skipped)
        return metrics

    def fp16_scaler(self) -> torch.amp.GradScaler | None:
        """The loss scaler of Lightning's fp16 precision plugin; None under fp32/bf16."""
        plugin = getattr(self._trainer, "precision_plugin", None)
        scaler = getattr(plugin, "scaler", None)
        return scaler if scaler is not None and scaler.is_enabled() else None

    def count_fp16_step(self, skipped: Tensor) -> dict[str, Tensor]:
        """Count an fp16 update, skipped (1.0) or not (0.0), on the device (see `optimize`):
        the current run of skips in a row and the longest since the metrics were last read."""
        run = (getattr(self, "_fp16_skip_run", 0) + 1) * skipped
        longest = getattr(self, "_fp16_longest_skip_run", None)
        self._fp16_skip_run = run
        self._fp16_longest_skip_run = run if longest is None else torch.maximum(longest, run)
        return {"opt/fp16_skipped": skipped}

    def check_fp16_skips(self) -> None:
        """Raise once `MAX_FP16_SKIPS_IN_A_ROW` fp16 updates in a row were skipped (one host
        read, when the metrics are read); a skipped update changed the agent's other state
        (critic EMA, normalisers), which is not undone."""
        longest = getattr(self, "_fp16_longest_skip_run", None)
        if longest is None:
            return
        self._fp16_longest_skip_run = None
        if (count := int(longest)) >= self.MAX_FP16_SKIPS_IN_A_ROW:
            raise NonFiniteLossError(
                f"{self.name}: {count} fp16 updates in a row with a non-finite loss or "
                f"gradients, the last before env frame {self.frames_seen}; their changes are "
                "not undone",
                state_restored=False,
            )

    def on_before_optimizer_step(self, optimizer: torch.optim.Optimizer) -> None:
        """Gradients are final and unscaled here: method adjustments, then per-tensor AGC.
        Under fp16 they are unscaled here: LaProp takes the loss scaler's overflow flag itself
        (`LaProp._step_supports_amp_scaling`), so Lightning leaves the unscaling to the step."""
        if (scaler := self.fp16_scaler()) is not None:
            scaler.unscale_(optimizer)  # non-finite values are found here, on the device
        self.adjust_gradients()
        self._grad_norm = adaptive_clip_(
            self.parameters(), self.optim_cfg.agc, self.optim_cfg.agc_pmin
        )

    def log_train(self, metrics: dict[str, Tensor | float]) -> None:
        """Metrics of the update in progress, logged as `train/<name>`; hooks call this. Only
        stored here (no host read, also under torch.compile); `log_metrics` sums them."""
        self._update_logs |= {f"train/{k}": v for k, v in metrics.items()}

    def log_metrics(self, losses: dict[str, Tensor], metrics: dict[str, Tensor]) -> None:
        """The update's losses, metrics and hook metrics into the device-side sums."""
        self.log_train({f"loss/{k}": v.detach() for k, v in losses.items()} | metrics)
        self.train_metrics.add(self._update_logs)
        self.train_metrics.end_update()
        self._update_logs = {}

    def flush_train_metrics(self, step: int) -> dict[str, float]:
        """Write the means since the last flush as one row to every logger at `step` (the last
        update's index) and return them; nothing when no update ran since. The one host read of
        the training metrics (one copy per device), so the update itself never waits on it."""
        means = self.train_metrics.flush()
        if not means:
            return means
        means["env_frames"] = float(self.frames_seen)
        for logger in self._trainer.loggers if self._trainer is not None else ():
            logger.log_metrics(means, step=step)
        self.check_fp16_skips()  # after the row is logged, which shows the skips
        fp16 = self.fp16_scaler() is not None  # a non-finite fp16 loss was a skipped update
        if not fp16 and not np.isfinite(means.get("train/opt/loss_total", 0.0)):  # unchecked
            raise NonFiniteLossError(
                f"{self.name}: non-finite loss in the updates logged at step {step} (env frame "
                f"{self.frames_seen}); their changes are not undone",
                state_restored=False,
            )
        return means

    def set_env_frames(self, frames: int) -> None:
        """The env-frame clock, on the device (checkpoints keep it) and on the host."""
        self.set_mirrored("env_frames", frames)

    @property
    def frames_seen(self) -> int:
        """The env-frame clock as a Python int (no device read)."""
        return self.host("env_frames")

    fork_start = False  # phbench-train sets it when this agent starts a fork from a checkpoint
    # A fork's stream seed (phbench.fork.stream_seed), for generators a method seeds itself;
    # None in a run from frame 0.
    fork_stream: int | None = None

    def local_generator_seed(self) -> int:
        """The seed of a generator a method draws from at this update without touching the
        global one: the env-frame clock, mixed with a fork's stream seed in a fork (so two
        forks of one pair draw apart, and a run from frame 0 draws as it always has)."""
        if self.fork_stream is None:
            return self.frames_seen
        state = np.random.SeedSequence([int(self.fork_stream), self.frames_seen])
        return int(state.generate_state(1, dtype=np.uint64)[0] >> 1)  # below 2**63

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        if self.fork_start:
            self.start_fork(checkpoint)

    def configure_optimizers(self) -> torch.optim.Optimizer:
        params = [p for p in self.parameters() if p.requires_grad]
        cfg = self.optim_cfg
        return LaProp(params, lr=cfg.lr, betas=tuple(cfg.betas), eps=cfg.eps, warmup=cfg.warmup)

    # -- acting --------------------------------------------------------------------------------
    def initial_act_state(self, num_envs: int) -> ActState:
        return ActState(
            self.dynamics.initial(num_envs, self.device),
            torch.zeros(num_envs, self.act_dim, device=self.device),
        )

    @torch.no_grad()
    def act(
        self, obs: dict[str, np.ndarray], state: ActState | None, explore: bool
    ) -> tuple[np.ndarray, ActState]:
        """Filter one observation per env and pick actions (sample if explore, else the mean).

        Shapes: obs["image"] (N, C, H, W) uint8, obs["is_first"] (N,) -> action (N, A) float32.
        The returned state's `latent` is the posterior after seeing `obs` (stored in replay).
        """
        image = torch.as_tensor(obs["image"], device=self.device)
        is_first = torch.as_tensor(obs["is_first"], device=self.device)
        if state is None:
            state = self.initial_act_state(image.shape[0])
        embed = self.encoder(image[:, None])[:, 0]
        latent = self.dynamics.obs_step(state.latent, state.action, embed, is_first)
        policy = self.behavior.policy(self.dynamics.feat(latent))
        action = (policy.sample() if explore else policy.mean).float()
        return action.cpu().numpy(), ActState(latent, action)

    @property
    def progress(self) -> float:
        """Fraction of the env-frame budget done, in [0, 1] (schedules are fractions of it)."""
        return min(1.0, self.frames_seen / max(self.budget_frames, 1))
