"""OnlineLoop: environment interaction around Lightning's training loop: collection at the train
ratio before each update, evaluations, checkpoints with their replay, the env-frame budget, and a
SIGTERM stop at the next update boundary (docs/architecture.md §3 gives the order of events).
"""

from __future__ import annotations

import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch
from lightning.pytorch.utilities.exceptions import SIGTERMException
from tqdm.auto import tqdm

from phbench.agent import WorldModelAgent
from phbench.animation import write_episode_animation
from phbench.data.replay import Replay
from phbench.envs import VectorEnv
from phbench.metrics.energy import EpisodePhysics
from phbench.rundir.records import CHECKPOINT_FILE, LOOP_STATE_KEY, EvalLog, write_summary

REPLAY_FILE = "replay.npz"  # the snapshot of checkpoints written before they named one


class CheckpointError(RuntimeError):
    """A checkpoint and its replay snapshot cannot be resumed together (missing, corrupt or
    from different saves)."""


class FrameLimitReached(Exception):
    """`stop_after_frames` was reached at an update boundary; the run is checkpointed there
    (raised out of `Trainer.fit`, like SIGTERM's stop, and caught by phbench-train)."""

    def __init__(self, env_frames: int) -> None:
        super().__init__(f"stopped at {env_frames} env frames (stop_after_frames)")
        self.env_frames = env_frames


KEPT_DIR = "checkpoints/kept"  # kept pairs: checkpoints/kept/frames-<N>/{state.ckpt,replay.npz}
KEPT_CHECKPOINT = "state.ckpt"
KEPT_REPLAY = "replay.npz"


def kept_pair_dir(run_dir: Path, frames: int) -> Path:
    """The folder of a run's checkpoint pair kept at `frames` (`OnlineLoop.keep_checkpoint`)."""
    return Path(run_dir) / KEPT_DIR / f"frames-{int(frames)}"


@dataclass
class LoopSettings:
    """Counts of the loop, all in env frames except the batch geometry and the ratio."""

    budget_frames: int
    eval_every_frames: int
    eval_episodes: int
    checkpoint_every_frames: int
    batch_size: int
    batch_length: int
    train_ratio: float
    action_repeat: int
    train_start_frames: int  # env frames the initial actor collects before the first update
    log_every: int = 1  # updates per train.csv row (the row holds their means)
    keep_frames: tuple[int, ...] = ()  # env-frame counts whose checkpoint pair is kept
    stop_after_frames: int | None = None  # end the process here (the run stays resumable)

    @classmethod
    def from_config(cls, cfg: Any) -> LoopSettings:
        """The settings of a composed train config (budget, train and env groups)."""
        return cls(
            budget_frames=cfg.budget.env_frames,
            eval_every_frames=cfg.budget.eval_every_frames,
            eval_episodes=cfg.budget.eval_episodes,
            checkpoint_every_frames=cfg.budget.checkpoint_every_frames,
            batch_size=cfg.train.batch_size,
            batch_length=cfg.train.batch_length,
            train_ratio=cfg.train.train_ratio,
            action_repeat=cfg.env.action_repeat,
            train_start_frames=cfg.budget.train_start_frames,
            log_every=cfg.logger.log_every,
            keep_frames=tuple(sorted({int(f) for f in cfg.get("keep_checkpoints") or ()})),
            stop_after_frames=cfg.get("stop_after_frames"),
        )


class OnlineLoop(L.Callback):
    """Collect, evaluate, checkpoint and stop; see the module docstring."""

    def __init__(
        self,
        train_env: VectorEnv,
        eval_env: VectorEnv,
        replay: Replay,
        settings: LoopSettings,
        run_dir: Path,
        run_info: dict[str, Any],
        progress: bool = True,
    ) -> None:
        self.train_env, self.eval_env, self.replay = train_env, eval_env, replay
        self.settings = settings
        self.run_dir = Path(run_dir)
        self.run_info = run_info  # method, task, seed, budget, experiment: eval rows / summary
        self.eval_log = EvalLog(self.run_dir / "eval.csv")
        self.agent: WorldModelAgent | None = None
        self.trainer: L.Trainer | None = None
        self.show_progress = progress
        # Counters saved in checkpoints.
        self.env_frames = 0
        self.agent_steps = 0
        self.updates = 0
        self.train_start_steps: int | None = None  # agent steps when updates began
        self.next_eval_frames = 0
        self.next_checkpoint_frames = settings.checkpoint_every_frames
        self.wall_s = 0.0
        self.last_eval_return = float("nan")
        self.checkpoint_saves = 0
        self.replay_file = REPLAY_FILE  # the snapshot paired with the last checkpoint
        self.keep_checked_frames = 0  # env frames up to which kept pairs have been written
        # Where `load_state_dict` finds the replay snapshot: the run's checkpoints, or the
        # parent's kept pair for a fork's first start (phbench-train sets it).
        self.restore_dir = self.run_dir / "checkpoints"
        self.fork_seed: int | None = None  # set for a fork's first start (`start_fork`)
        # Transient acting state (a resumed run starts fresh episodes).
        self.obs: dict[str, np.ndarray] | None = None
        self.act_state = None
        self.episode_return = np.zeros(train_env.num_envs)
        self.finished = False
        self._clock = time.perf_counter()
        self._bar: tqdm | None = None

    # -- Lightning hooks -----------------------------------------------------------------------
    def setup(self, trainer: L.Trainer, pl_module: L.LightningModule, stage: str) -> None:
        self.trainer, self.agent = trainer, pl_module

    def on_train_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._clock = time.perf_counter()
        if self.show_progress:
            self._bar = tqdm(
                total=self.settings.budget_frames,
                initial=self.env_frames,
                unit="frame",
                dynamic_ncols=True,
                desc=self.run_info["method"],
            )
        self.ensure_ready()

    def ensure_ready(self) -> None:
        """Collect until every stream holds one window and `train_start_frames` are in;
        evaluate at frame 0 if due."""
        self.maybe_evaluate()
        s = self.settings
        while self.env_frames < s.train_start_frames or not self.replay.can_sample(
            s.batch_length + 1
        ):
            self.collect_step()
        if self.train_start_steps is None:
            self.train_start_steps = self.agent_steps

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx) -> None:
        s = self.settings
        replayed = (self.updates + 1) * s.batch_size * s.batch_length
        # The ratio counts agent steps since updates began, so the initial collection is not
        # followed by a burst of catch-up updates (the reference trains one update every
        # B*T / train_ratio agent steps from its first update, docs/backbone.md §2).
        while (
            self.agent_steps - self.train_start_steps
        ) * s.train_ratio < replayed and self.env_frames < s.budget_frames:
            self.collect_step()
        # Kept pairs and the frame limit: the state here is the one before this update (its
        # collection done, the agent's clock not yet moved on), so a pair kept at a stage's first
        # frame holds nothing of that stage.
        due = [f for f in s.keep_frames if self.keep_checked_frames < f <= self.env_frames]
        self.keep_checked_frames = self.env_frames  # also in the kept pairs: none is kept twice
        for frames in due:
            self.keep_checkpoint(frames)
        if s.stop_after_frames is not None and self.env_frames >= s.stop_after_frames:
            self.save_checkpoint()
            raise FrameLimitReached(self.env_frames)
        self.agent.set_env_frames(self.env_frames)

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        self.updates += 1
        latent = outputs["latent"]  # (B, T, ...) start states of this update
        positions = batch.start[:, None].cpu().numpy() + 1 + np.arange(batch.reward.shape[1])
        self.replay.write_latents(
            batch.env_index.cpu().numpy(), positions, self.latent_arrays(latent)
        )
        if self.updates % self.settings.log_every == 0:
            self.flush_metrics()
        if self.env_frames >= self.settings.budget_frames:
            self.finish()
            trainer.should_stop = True
        elif self.env_frames >= self.next_checkpoint_frames:
            self.save_checkpoint()
            self.next_checkpoint_frames += self.settings.checkpoint_every_frames
        self.update_progress()

    def on_exception(self, trainer, pl_module, exception: BaseException) -> None:
        """Save the state a run stops in: after SIGTERM (raised at an update boundary, see the
        module docstring) unless the run already finished, and the last finite state before a NaN
        stops it when the failed update was undone (else the last checkpoint is that state)."""
        from phbench.agent import NonFiniteLossError

        self._close_bar()  # the stop's one line starts on a line of its own
        if isinstance(exception, SIGTERMException) and not self.finished:
            self.save_checkpoint()
        if isinstance(exception, NonFiniteLossError) and exception.state_restored:
            self.save_checkpoint()

    def on_train_end(self, trainer, pl_module) -> None:
        self._close_bar()

    def _close_bar(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    # -- collection ----------------------------------------------------------------------------
    def collect_step(self) -> None:
        """One lock-step agent step of every training env, stored in the replay."""
        env = self.train_env
        if self.obs is None:
            self.obs = env.reset()
        action, self.act_state = self.agent.act(self.obs, self.act_state, explore=True)
        obs = self.obs
        stored_action = np.where(obs["is_last"][:, None], 0.0, action).astype(np.float32)
        self.replay.add(
            {
                "image": obs["image"],
                "action": stored_action,
                "reward": obs["reward"].astype(np.float32),
                "is_first": obs["is_first"],
                "is_last": obs["is_last"],
                "is_terminal": obs["is_terminal"],
                "qpos": obs["qpos"].astype(np.float32),
                "energy": obs["energy"].astype(np.float32),
                **self.latent_arrays(self.act_state.latent),
            }
        )
        self.obs = env.step(action)
        new_frames = int(self.obs["env_steps"].sum())
        self.env_frames += new_frames
        self.agent_steps += env.num_envs
        self.episode_return += self.obs["reward"]
        if self.obs["is_last"].any():
            for i in np.flatnonzero(self.obs["is_last"]):
                self.log_row({"train/episode_return": float(self.episode_return[i])})
                self.episode_return[i] = 0.0
        if self._bar is not None:
            self._bar.update(new_frames)
        self.maybe_evaluate()  # on the frame the schedule is due, not at the next update

    @staticmethod
    def latent_arrays(latent) -> dict[str, np.ndarray]:
        """Replay storage of latents: deter as float16, stoch as class indices (uint8)."""
        return {
            "deter": latent.deter.detach().to(torch.float16).cpu().numpy(),
            "stoch": latent.stoch.detach().argmax(-1).to(torch.uint8).cpu().numpy(),
        }

    # -- evaluation ----------------------------------------------------------------------------
    def maybe_evaluate(self) -> None:
        if (
            self.env_frames >= self.next_eval_frames
            and self.env_frames < self.settings.budget_frames
        ):
            self.evaluate(final=False)
            every = self.settings.eval_every_frames
            self.next_eval_frames = (self.env_frames // every + 1) * every

    @torch.no_grad()
    def evaluate(self, final: bool) -> list[dict[str, Any]]:
        """Run `eval_episodes` deterministic episodes; append one eval.csv row per episode.

        The final evaluation also records the first episode's trajectory for the probes.
        """
        env, agent = self.eval_env, self.agent
        started = time.perf_counter()
        rows: list[dict[str, Any]] = []
        trace: dict[str, list[np.ndarray]] = {}
        episode = 0
        while episode < self.settings.eval_episodes:
            obs = env.reset()
            state = None
            physics = [EpisodePhysics(env.nv) for _ in range(env.num_envs)]
            returns = np.zeros(env.num_envs)
            lengths = np.zeros(env.num_envs, dtype=np.int64)
            done = np.zeros(env.num_envs, dtype=bool)
            while not done.all():
                action, state = agent.act(obs, state, explore=False)
                if final and episode == 0:
                    self.record_trace(trace, obs, action, state)
                obs = env.step(action)
                for i in np.flatnonzero(~done):
                    physics[i].add({k: v[i] for k, v in obs.items()})
                returns += np.where(done, 0.0, obs["reward"])
                lengths += ~done
                done |= obs["is_last"]
            if final and episode == 0:
                self.record_trace(trace, obs, np.zeros_like(action), state)
            for i in range(min(env.num_envs, self.settings.eval_episodes - episode)):
                rows.append(
                    {
                        **{k: self.run_info[k] for k in ("method", "task", "seed")},
                        "env_frames": self.env_frames,
                        "episode": episode,
                        "return": returns[i],
                        "length": int(lengths[i]),
                        **physics[i].result(),
                        "wall_s": time.perf_counter() - started,
                    }
                )
                episode += 1
        self.eval_log.append(rows)
        self.last_eval_return = float(np.mean([r["return"] for r in rows]))
        self.log_row({"eval/return": self.last_eval_return})
        tqdm.write(  # one console line per evaluation, above the progress bar when there is one
            f"phbench-train: evaluation at {self.env_frames} env frames: return "
            f"{self.last_eval_return:.1f} (mean of {len(rows)}), {self.updates} updates"
        )
        if final:
            trace = {k: np.stack(v) for k, v in trace.items()}
            loggers = self.trainer.loggers if self.trainer is not None else ()
            write_episode_animation(
                self.run_dir, trace["image"], self.eval_env.agent_dt, loggers, self.updates
            )
            self.write_probes(trace)
        return rows

    @staticmethod
    def record_trace(trace: dict[str, list[np.ndarray]], obs, action, state) -> None:
        """Per agent step of eval env 0: what the probes and the physics test need."""
        for key in (
            "image",
            "qpos",
            "qvel",
            "energy",
            "is_first",
            "reward",
            "trace_qvel",
            "trace_qacc",
            "trace_actuator_force",
        ):
            trace.setdefault(key, []).append(np.asarray(obs[key][0]))
        trace.setdefault("action", []).append(np.asarray(action[0], dtype=np.float32))
        trace.setdefault("deter", []).append(state.latent.deter[0].float().cpu().numpy())

    def write_probes(self, trace: dict[str, np.ndarray]) -> None:
        """probes.npz: the final evaluation trajectory, its latents and method probes."""
        deter = trace.pop("deter")  # (T, D): posterior after each observation
        probes = {k: v for k, v in trace.items() if k != "image"}
        probes["deter_phys"] = deter[:, : deter.shape[1] // 4]
        probes |= self.agent.evaluation_probes(trace, deter)
        tmp = self.run_dir / "probes.tmp.npz"
        with open(tmp, "wb") as handle:
            np.savez_compressed(handle, **probes)
        os.replace(tmp, self.run_dir / "probes.npz")

    # -- end of run, checkpoints, logging ------------------------------------------------------
    def finish(self) -> None:
        if self.finished:
            return
        rows = self.evaluate(final=True)
        self.wall_s += time.perf_counter() - self._clock
        self._clock = time.perf_counter()
        returns = np.array([r["return"] for r in rows])
        self.save_checkpoint()
        write_summary(
            self.run_dir,
            {
                **{k: self.run_info[k] for k in ("method", "task", "seed", "budget", "experiment")},
                "env_frames": self.env_frames,
                "final_return": float(returns.mean()),
                "final_return_std": float(returns.std(ddof=1)) if len(returns) > 1 else 0.0,
                "updates": self.updates,
                "wall_s": round(self.wall_s, 1),
                "status": "complete",
                **({"fork": self.run_info["fork"]} if "fork" in self.run_info else {}),
            },
        )
        self.finished = True

    def save_checkpoint(self) -> None:
        """checkpoints/last.ckpt and the replay snapshot it names, as one atomic pair.

        Each save writes the replay to a new file (`replay-<save number>.npz`), then the
        checkpoint, which records that name, by one rename: the rename is the commit. A kill
        before it leaves the previous checkpoint with the previous replay (still on disk; the
        newer file is an orphan), a kill after it the new pair. Older snapshots are deleted
        only after the commit.
        """
        self.flush_metrics()  # a resumed run's rows then continue from whole intervals
        last = self.run_dir / CHECKPOINT_FILE
        folder = last.parent
        folder.mkdir(parents=True, exist_ok=True)
        self.checkpoint_saves += 1
        self.replay_file = f"replay-{self.checkpoint_saves}.npz"
        self.replay.save(folder / self.replay_file)
        tmp = last.with_name(last.name + ".tmp")
        self.trainer.save_checkpoint(tmp, weights_only=False)  # callbacks and optimizer too
        os.replace(tmp, last)
        for stale in folder.glob("replay*.npz"):
            if stale.name != self.replay_file:
                stale.unlink()

    def start_fork(self, pair_dir: Path, stream_seed: int) -> None:
        """Restore from another run's kept pair in `pair_dir` (`phbench.fork`): its replay
        sampling then draws from `stream_seed`, and training time counts from 0."""
        self.restore_dir, self.fork_seed = Path(pair_dir), int(stream_seed)

    def keep_checkpoint(self, frames: int) -> Path:
        """checkpoints/kept/frames-<N>/: this moment's checkpoint and replay, never deleted.

        Both files are written into a temporary folder that one rename then commits: a kill
        before it leaves no kept pair (the rerun keeps it again when it next reaches N), a kill
        after it the whole pair. The checkpoint names its replay `replay.npz` (`load_state_dict`
        reads it from the folder it restores from). A pair kept already is left as it is.
        """
        target = kept_pair_dir(self.run_dir, frames)
        if target.exists():
            return target
        target.parent.mkdir(parents=True, exist_ok=True)
        for stale in target.parent.glob(f".{target.name}.*.tmp"):  # a killed keep's leftovers
            shutil.rmtree(stale)
        self.flush_metrics()
        tmp = target.parent / f".{target.name}.{os.getpid()}.tmp"
        tmp.mkdir()
        self.replay.save(tmp / KEPT_REPLAY)
        rolling, self.replay_file = self.replay_file, KEPT_REPLAY
        try:
            self.trainer.save_checkpoint(tmp / KEPT_CHECKPOINT, weights_only=False)
        finally:
            self.replay_file = rolling
        os.replace(tmp, target)
        return target

    @property
    def state_key(self) -> str:
        # Lightning's default (the class name), pinned: `records.loop_counters` reads it back.
        return LOOP_STATE_KEY

    def state_dict(self) -> dict[str, Any]:
        return {
            "env_frames": self.env_frames,
            "agent_steps": self.agent_steps,
            "updates": self.updates,
            "train_start_steps": self.train_start_steps,
            "next_eval_frames": self.next_eval_frames,
            "next_checkpoint_frames": self.next_checkpoint_frames,
            "wall_s": self.wall_s + time.perf_counter() - self._clock,
            "last_eval_return": self.last_eval_return,
            "checkpoint_saves": self.checkpoint_saves,
            "replay_file": self.replay_file,
            "keep_checked_frames": self.keep_checked_frames,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Resume: counters from the checkpoint, replay from its snapshot, no duplicate evals.

        The replay must hold exactly the steps the checkpoint counted (one per agent step);
        `CheckpointError` otherwise. The episode each stream was in when the run stopped is
        closed as a truncation (`Replay.close_open_episodes`): the resumed run starts new
        episodes, and no return may bootstrap across into them.
        """
        # Checkpoints written before these keys: the ratio counts from 0, the replay is
        # replay.npz, no pair is kept before the frame the checkpoint was saved at.
        defaults = {"train_start_steps": 0, "checkpoint_saves": 0, "replay_file": REPLAY_FILE}
        state = {**defaults, "keep_checked_frames": state["env_frames"], **state}
        for key, value in state.items():
            setattr(self, key, value)
        path = self.restore_dir / self.replay_file
        try:
            self.replay.load(path)
        except ValueError as error:
            raise CheckpointError(str(error)) from error
        stored = int(self.replay.total.sum())
        if stored != self.agent_steps:
            raise CheckpointError(
                f"replay snapshot {path} holds {stored} steps but the checkpoint counted "
                f"{self.agent_steps} agent steps: the two come from different saves"
            )
        self.replay.close_open_episodes()
        self.eval_log.truncate_after(self.env_frames)
        if self.fork_seed is not None:  # a fork: fresh replay sampling, its own training time
            self.replay.rng = np.random.default_rng(self.fork_seed)
            self.wall_s = 0.0
            self.restore_dir = self.run_dir / "checkpoints"

    def log_row(self, metrics: dict[str, float]) -> None:
        """Env-side metrics (episode returns, eval return) into every logger, at this update."""
        for logger in self.trainer.loggers if self.trainer is not None else ():
            logger.log_metrics({**metrics, "env_frames": self.env_frames}, step=self.updates)

    def flush_metrics(self) -> None:
        """The agent's training-metric means since the last row, as a row at the last update."""
        self.agent.flush_train_metrics(step=self.updates - 1)

    def update_progress(self) -> None:
        if self._bar is None:
            return
        elapsed = self.wall_s + time.perf_counter() - self._clock
        self._bar.set_postfix(
            updates=self.updates,
            fps=f"{self.env_frames / max(elapsed, 1e-9):.0f}",
            eval=f"{self.last_eval_return:.1f}",
            refresh=False,
        )
