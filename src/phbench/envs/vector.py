"""N `DMCEnv`s stepped together, in subprocess workers or in-process, with auto-reset.

Rendering dominates the cost of a step (tens of milliseconds per 64x64 frame on Mesa llvmpipe),
so one worker process per env lets N frames render on N cores. Workers are started with the
'forkserver' method: forking a process that has already opened an EGL display is unsafe, and
the fork server has not imported dm_control. Each worker builds its env itself.

Auto-reset, per env:

    step call    k-1              k                   k+1
    returned     ... is_last=True  reset obs           first step of the new episode
                                   (is_first=True,     (action[k+1] applied)
                                    action[k] ignored)
"""

from __future__ import annotations

import multiprocessing as mp
import os
import traceback
from multiprocessing.connection import Connection
from typing import Any

import numpy as np

from phbench.envs.dmc import DMCEnv

_SPEC_KEYS = (
    "task",
    "act_dim",
    "obs_shape",
    "nq",
    "nv",
    "nu",
    "control_dt",
    "agent_dt",
    "action_repeat",
    "actuated_dof",
)


class WorkerError(RuntimeError):
    """A worker failed; the message holds the worker's traceback."""


def _spec(env: DMCEnv) -> dict[str, Any]:
    spec = {key: getattr(env, key) for key in _SPEC_KEYS if key != "actuated_dof"}
    try:
        spec["actuated_dof"] = env.actuated_dof
    except ValueError as err:  # tasks with non-joint actuators: raised again on access
        spec["actuated_dof"] = err
    return spec


def _worker_environ() -> dict[str, str]:
    """Variables a worker sets before it loads GL (the fork server may predate the caller's)."""
    return {
        "MUJOCO_GL": os.environ.setdefault("MUJOCO_GL", "egl"),
        # Mesa llvmpipe renders a 64x64 frame no faster on two threads than on one but burns
        # ~50% more CPU doing it, which starves the other workers; GPU drivers ignore this.
        "LP_NUM_THREADS": os.environ.get("LP_NUM_THREADS", "1"),
    }


def _worker(
    conn: Connection, task: str, seed: int, env_kwargs: dict[str, Any], environ: dict[str, str]
) -> None:
    """Subprocess main loop: build the env, then answer ("reset"|"step"|"close", payload)."""
    os.environ.update(environ)
    env = None
    try:
        env = DMCEnv(task, seed, **env_kwargs)
        conn.send(("ok", _spec(env)))
        while True:
            command, payload = conn.recv()
            if command == "step":
                conn.send(("ok", env.step(payload)))
            elif command == "reset":
                conn.send(("ok", env.reset()))
            elif command == "close":
                conn.send(("ok", None))
                break
            else:
                raise ValueError(f"unknown worker command {command!r}")
    except (EOFError, KeyboardInterrupt):
        pass  # parent went away or the user interrupted: exit quietly
    except BaseException as err:  # noqa: BLE001  everything else goes back to the parent
        try:
            conn.send(("error", (err, traceback.format_exc())))
        except Exception:  # noqa: BLE001  unpicklable exception: send the text alone
            conn.send(("error", (None, traceback.format_exc())))
    finally:
        if env is not None:
            env.close()
        conn.close()


class VectorEnv:
    """One `DMCEnv` per seed, stepped in lockstep, returning stacked observations.

    Args:
        task: suite task as "domain_task".
        seeds: one env seed per env; the caller derives them from the run seed.
        parallel: one subprocess per env if True, all envs in this process otherwise.
        **env_kwargs: passed to every `DMCEnv` (image_size, action_repeat, time_limit, camera).
    """

    def __init__(
        self, task: str, seeds: list[int], parallel: bool = True, **env_kwargs: Any
    ) -> None:
        if not seeds:
            raise ValueError("VectorEnv needs at least one seed")
        self.seeds = list(seeds)
        self.parallel = parallel
        self._closed = False
        self._conns: list[Connection] = []
        self._procs: list[mp.process.BaseProcess] = []
        self._envs: list[DMCEnv] = []
        self._needs_reset = np.ones(len(self.seeds), dtype=bool)
        if parallel:
            ctx = mp.get_context("forkserver")
            environ = _worker_environ()
            for seed in self.seeds:
                parent_conn, child_conn = ctx.Pipe()
                proc = ctx.Process(
                    target=_worker,
                    name=f"dmc-{task}-seed{seed}",
                    daemon=True,
                    args=(child_conn, task, seed, env_kwargs, environ),
                )
                proc.start()
                child_conn.close()
                self._conns.append(parent_conn)
                self._procs.append(proc)
            try:
                specs = self._receive_all()
            except BaseException:
                self.close()
                raise
        else:
            self._envs = [DMCEnv(task, seed, **env_kwargs) for seed in self.seeds]
            specs = [_spec(env) for env in self._envs]
        self._spec = specs[0]

    # -- properties mirroring DMCEnv ----------------------------------------------------------
    def local_env(self, index: int = 0) -> DMCEnv:
        """The in-process env `index` (parallel=False only), e.g. to snapshot its physics."""
        if self.parallel:
            raise ValueError("local_env needs a VectorEnv built with parallel=False")
        return self._envs[index]

    @property
    def num_envs(self) -> int:
        return len(self.seeds)

    @property
    def worker_pids(self) -> list[int]:
        """Process ids of the workers (empty in-process), e.g. to read their CPU time."""
        return [proc.pid for proc in self._procs]

    @property
    def task(self) -> str:
        return self._spec["task"]

    @property
    def act_dim(self) -> int:
        return self._spec["act_dim"]

    @property
    def obs_shape(self) -> tuple[int, int, int]:
        return self._spec["obs_shape"]

    @property
    def nq(self) -> int:
        return self._spec["nq"]

    @property
    def nv(self) -> int:
        return self._spec["nv"]

    @property
    def nu(self) -> int:
        return self._spec["nu"]

    @property
    def control_dt(self) -> float:
        return self._spec["control_dt"]

    @property
    def agent_dt(self) -> float:
        return self._spec["agent_dt"]

    @property
    def action_repeat(self) -> int:
        return self._spec["action_repeat"]

    @property
    def actuated_dof(self) -> np.ndarray:
        if isinstance(self._spec["actuated_dof"], ValueError):
            raise self._spec["actuated_dof"]
        return self._spec["actuated_dof"]

    # -- stepping -----------------------------------------------------------------------------
    def reset(self) -> dict[str, np.ndarray]:
        """Reset every env. Returns stacked first observations, each key (N, ...)."""
        return self._run([("reset", None)] * self.num_envs)

    def step(self, actions: np.ndarray) -> dict[str, np.ndarray]:
        """Step every env; an env whose last observation had is_last=True (or that was never
        reset) ignores its action and returns its reset observation instead.

        Shapes:
            actions (N, A) -> dict of (N, ...) arrays, keys as `DMCEnv` observations.
        """
        actions = np.asarray(actions)
        if actions.shape != (self.num_envs, self.act_dim):
            raise ValueError(f"actions shape {actions.shape} != ({self.num_envs}, {self.act_dim})")
        commands = [
            ("reset", None) if self._needs_reset[i] else ("step", actions[i])
            for i in range(self.num_envs)
        ]
        return self._run(commands)

    def _run(self, commands: list[tuple[str, Any]]) -> dict[str, np.ndarray]:
        if self._closed:
            raise RuntimeError("VectorEnv is closed")
        if self.parallel:
            for conn, command in zip(self._conns, commands, strict=True):
                conn.send(command)  # all workers run concurrently, then we collect
            observations = self._receive_all()
        else:
            observations = [
                env.reset() if command == "reset" else env.step(payload)
                for env, (command, payload) in zip(self._envs, commands, strict=True)
            ]
        self._needs_reset = np.array([obs["is_last"] for obs in observations])
        return {key: np.stack([obs[key] for obs in observations]) for key in observations[0]}

    def _receive_all(self) -> list[Any]:
        """Collect one answer per worker (all of them, so the pipes stay in step)."""
        answers, failure = [], None
        for i, conn in enumerate(self._conns):
            try:
                status, payload = conn.recv()
            except EOFError:
                self._procs[i].join(timeout=1)
                status, payload = (
                    "error",
                    (None, f"worker {i} exited unexpectedly (exit code {self._procs[i].exitcode})"),
                )
            if status == "error" and failure is None:
                failure = (i, payload)
            answers.append(payload)
        if failure is not None:
            i, (err, worker_traceback) = failure
            self.close()
            message = f"env worker {i} (seed {self.seeds[i]}) failed:\n{worker_traceback}"
            if isinstance(err, BaseException):
                raise err from WorkerError(message)
            raise WorkerError(message)
        return answers

    # -- lifecycle ----------------------------------------------------------------------------
    def close(self) -> None:
        """Stop the workers (or free the in-process envs). Safe to call twice."""
        if self._closed:
            return
        self._closed = True
        for conn in self._conns:
            try:
                conn.send(("close", None))
            except (BrokenPipeError, OSError):
                pass  # worker already gone
        for conn, proc in zip(self._conns, self._procs, strict=True):
            proc.join(timeout=5)
            if proc.is_alive():
                proc.terminate()
                proc.join(timeout=1)
            conn.close()
        for env in self._envs:
            env.close()

    def __enter__(self) -> VectorEnv:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def __del__(self) -> None:
        if not getattr(self, "_closed", True):
            self.close()
