"""DeepMind Control Suite task from pixels, with the physics probes of docs/backbone.md §1 and
docs/metrics.md §4, §5.

One agent step = `action_repeat` env (control) steps of the same action. Per agent step the env
returns the rendered frame, the summed reward, the proprioceptive state, MuJoCo's mechanical
energy, the per-env-step traces of `qvel`, `qacc` and `actuator_force`, and the increments of the
episode metrics TEC (paper Eq. 9, alpha = beta = 1) and MSJ (paper Eq. 10), so that summing the
increments over an episode gives the metrics without storing the traces.

Every physics field is read right after dm_control's step returns, with no extra `mj_forward`
(it would change the solver warm start and so the trajectory). With dm_control's legacy stepping
`qpos`, `qvel` and `energy` are then in sync with the new state, while `qacc` and
`actuator_force` come from the acceleration stage of the last physics substep.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from phbench.envs.gl import ensure_gl, gl_error

# Camera 0 is the tracking camera of most domains; these domains put it elsewhere [R2-code].
_DEFAULT_CAMERA = {"quadruped": 2, "fish": 3}


# The `env` config keys that are DMCEnv arguments (all but `task`), in its signature's order.
ENV_ARGUMENTS = ("image_size", "action_repeat", "time_limit", "camera", "shadows", "antialias")


def env_arguments(env_cfg: Any) -> dict[str, Any]:
    """The DMCEnv arguments an `env` config node holds."""
    return {key: env_cfg[key] for key in ENV_ARGUMENTS}


def suite_tasks() -> dict[str, tuple[str, str]]:
    """All dm_control suite tasks, keyed by "domain_task" (domains may contain underscores)."""
    ensure_gl()
    from dm_control import suite

    return {f"{domain}_{task}": (domain, task) for domain, task in suite.ALL_TASKS}


def resolve_task(task: str) -> tuple[str, str]:
    """Split a "domain_task" name into (domain, task) of the suite.

    Raises:
        ValueError: if `task` is not a suite task; the message lists the valid names.
    """
    tasks = suite_tasks()
    if task not in tasks:
        raise ValueError(f"Unknown DMC task {task!r}. Valid tasks: {', '.join(sorted(tasks))}.")
    return tasks[task]


class DMCEnv:
    """A dm_control suite task seen from pixels, with per-step physics probes.

    Observation dict of `reset()` and `step()` (numpy, R = action_repeat):
        image (3, H, W) uint8; reward () float32 (0 at reset); is_first, is_last, is_terminal
        () bool; qpos (nq,), qvel (nv,), energy (2,) = (potential, kinetic) float64;
        trace_qvel (R, nv), trace_qacc (R, nv), trace_actuator_force (R, nu) float64, one row
        per env step taken, NaN rows for steps not taken; env_steps () int, env steps taken by
        this agent step; tec_work, tec_heat, jerk_sq () float64 and jerk_count () int, this
        agent step's increments of the episode metrics (see `phbench.metrics.energy`).

    Args:
        task: suite task as "domain_task", e.g. "walker_walk", "ball_in_cup_catch".
        seed: seed of the task's random state (initial states, targets).
        image_size: height and width of the rendered frame in pixels.
        action_repeat: env steps per agent step.
        time_limit: episode length in env (control) steps.
        camera: camera id; default 0 (quadruped 2, fish 3).
        render: False gives black frames instead of rendered ones (for policies that do not
            look, e.g. `reproduce/trivial_policies.py`; rendering is most of a step's time).
        shadows: MuJoCo's shadow maps (the model's `shadowsize`); False renders without them.
        antialias: multisample anti-aliasing (the model's `offsamples`); False renders one
            sample per pixel. Both on is dm_control's rendering, what every study trains on;
            the smoke budget turns both off, which makes a software-GL frame ~4x cheaper.
    """

    def __init__(
        self,
        task: str,
        seed: int,
        image_size: int = 64,
        action_repeat: int = 2,
        time_limit: int = 1000,
        camera: int | None = None,
        render: bool = True,
        shadows: bool = True,
        antialias: bool = True,
    ) -> None:
        domain, task_name = resolve_task(task)
        if action_repeat < 1 or time_limit < 1:
            raise ValueError(
                f"need action_repeat >= 1 and time_limit >= 1, got {action_repeat}, {time_limit}"
            )
        import mujoco  # after ensure_gl (in resolve_task): mujoco loads the GL backend on import
        from dm_control import suite

        # dm_control's own limit is in seconds and compared with a float quotient of step
        # counts, which can be off by one step; the env counts control steps itself instead.
        self._env = suite.load(
            domain, task_name, task_kwargs={"random": seed, "time_limit": math.inf}
        )
        self._physics = self._env.physics
        model = self._physics.model
        # Before the first reset, so that the reset's mj_forward already fills data.energy.
        model.opt.enableflags |= int(mujoco.mjtEnableBit.mjENBL_ENERGY)
        # Read when the rendering context is made, at the first render.
        if not shadows:
            model.vis.quality.shadowsize = 0
        if not antialias:
            model.vis.quality.offsamples = 0

        self.task = task
        self.seed = seed
        self.image_size = image_size
        self.action_repeat = action_repeat
        self.time_limit = time_limit
        self.render = render
        self.shadows, self.antialias = bool(shadows), bool(antialias)
        self.camera = _DEFAULT_CAMERA.get(domain, 0) if camera is None else camera
        self.nq, self.nv, self.nu = int(model.nq), int(model.nv), int(model.nu)
        self.control_dt = float(self._env.control_timestep())
        self.agent_dt = action_repeat * self.control_dt
        self._actuated_dof, self._actuator_error = _actuated_dof(model)

        spec = self._env.action_spec()
        self.act_dim = int(spec.shape[0])
        self.obs_shape = (3, image_size, image_size)
        self._low = np.asarray(spec.minimum, dtype=np.float64)
        self._high = np.asarray(spec.maximum, dtype=np.float64)
        # Identity for every paper task; skipped there so the simulator gets the exact sample.
        self._rescale = not (np.all(self._low == -1.0) and np.all(self._high == 1.0))

        self._episode_steps = 0
        self._prev_qacc: np.ndarray | None = None
        self._done = True
        self._gl_checked = False

    @property
    def actuated_dof(self) -> np.ndarray:
        """qvel index driven by each actuator, (nu,) int (docs/metrics.md §4, `M(i)`).

        Raises:
            ValueError: if an actuator is not a joint transmission (e.g. quadruped's tendons);
                TEC's work term, `tec_work`, is NaN for such tasks.
        """
        if self._actuator_error is not None:
            raise ValueError(self._actuator_error)
        return self._actuated_dof

    @property
    def physics(self) -> Any:
        """The dm_control `Physics` (read-only use: probes and tests)."""
        return self._physics

    # -- public API ---------------------------------------------------------------------------
    def reset(self) -> dict[str, Any]:
        """Start an episode. Returns the first observation (is_first, reward 0, no traces)."""
        self._env.reset()
        self._episode_steps = 0
        self._prev_qacc = None
        self._done = False
        nan_traces = self._empty_traces()
        return self._observation(
            reward=0.0,
            is_first=True,
            is_last=False,
            is_terminal=False,
            env_steps=0,
            traces=nan_traces,
            tec_work=0.0,
            tec_heat=0.0,
            jerk_sq=0.0,
            jerk_count=0,
        )

    def step(self, action: np.ndarray) -> dict[str, Any]:
        """Apply `action` in [-1, 1] for up to `action_repeat` env steps.

        Shapes:
            action (A,) -> observation dict (see the class docstring).
        """
        if self._done:
            raise RuntimeError("step() called before reset() or after the episode ended")
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (self.act_dim,):
            raise ValueError(f"action shape {action.shape} != ({self.act_dim},) for {self.task}")
        if self._rescale:
            action = self._low + (action + 1.0) * 0.5 * (self._high - self._low)

        data = self._physics.data
        trace_qvel, trace_qacc, trace_force = traces = self._empty_traces()
        reward, taken, is_terminal, is_last = 0.0, 0, False, False
        while taken < self.action_repeat:
            time_step = self._env.step(action)  # unclipped: MuJoCo clamps ctrl to ctrlrange
            trace_qvel[taken] = data.qvel
            trace_qacc[taken] = data.qacc
            trace_force[taken] = data.actuator_force
            reward += time_step.reward or 0.0
            taken += 1
            self._episode_steps += 1
            is_terminal = time_step.last() and time_step.discount == 0.0
            is_last = time_step.last() or self._episode_steps >= self.time_limit
            if is_last:
                break
        self._done = is_last

        force = trace_force[:taken]  # (k, nu)
        power = force * trace_qvel[:taken, self._actuated_dof]  # (k, nu), actuator space
        tec_work = float(np.abs(power).sum() * self.control_dt)
        if self._actuator_error is not None:
            tec_work = math.nan  # no joint velocity per actuator: undefined, never a wrong number
        tec_heat = float(np.square(force).sum() * self.control_dt)
        qacc = trace_qacc[:taken]  # (k, nv)
        if self._prev_qacc is not None:  # the episode's first env step has no predecessor
            qacc = np.concatenate([self._prev_qacc[None], qacc])
        jerk_sq = float(np.square(np.diff(qacc, axis=0) / self.control_dt).sum())
        jerk_count = len(qacc) - 1
        self._prev_qacc = trace_qacc[taken - 1].copy()

        return self._observation(
            reward=reward,
            is_first=False,
            is_last=is_last,
            is_terminal=is_terminal,
            env_steps=taken,
            traces=traces,
            tec_work=tec_work,
            tec_heat=tec_heat,
            jerk_sq=jerk_sq,
            jerk_count=jerk_count,
        )

    def snapshot(self) -> tuple[Any, ...]:
        """Everything a later `restore` needs to continue this episode from here exactly."""
        prev_qacc = None if self._prev_qacc is None else self._prev_qacc.copy()
        return self._physics.get_state().copy(), self._episode_steps, prev_qacc, self._done

    def restore(self, snapshot: tuple[Any, ...]) -> None:
        """Return to a `snapshot` of this env (counterfactual rollouts from a real state)."""
        state, self._episode_steps, prev_qacc, self._done = snapshot
        self._prev_qacc = None if prev_qacc is None else prev_qacc.copy()
        with self._physics.reset_context():  # recomputes derived quantities (mj_forward)
            self._physics.set_state(state)

    def close(self) -> None:
        """Free the rendering context."""
        self._physics.free()

    # -- helpers ------------------------------------------------------------------------------
    def _empty_traces(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        shape = (self.action_repeat,)
        return (
            np.full(shape + (self.nv,), np.nan),
            np.full(shape + (self.nv,), np.nan),
            np.full(shape + (self.nu,), np.nan),
        )

    def _render(self) -> np.ndarray:
        size = self.image_size
        if not self.render:
            return np.zeros(self.obs_shape, dtype=np.uint8)
        if self._gl_checked:
            frame = self._physics.render(size, size, camera_id=self.camera)
        else:
            try:
                frame = self._physics.render(size, size, camera_id=self.camera)
            except ValueError:
                raise  # dm_control's own check of camera id and image size, not a GL failure
            except Exception as err:  # noqa: BLE001  any GL failure gets the one clear message
                raise gl_error(f"{type(err).__name__}: {err}") from err
            self._gl_checked = True
        return np.ascontiguousarray(frame.transpose(2, 0, 1))  # (H, W, 3) -> (3, H, W)

    def _observation(
        self,
        *,
        reward: float,
        is_first: bool,
        is_last: bool,
        is_terminal: bool,
        env_steps: int,
        traces: tuple[np.ndarray, ...],
        tec_work: float,
        tec_heat: float,
        jerk_sq: float,
        jerk_count: int,
    ) -> dict[str, Any]:
        data = self._physics.data
        trace_qvel, trace_qacc, trace_force = traces
        qpos, qvel, energy = data.qpos.copy(), data.qvel.copy(), data.energy.copy()
        return {
            "image": self._render(),
            "reward": np.float32(reward),
            "is_first": is_first,
            "is_last": is_last,
            "is_terminal": is_terminal,
            "qpos": qpos,
            "qvel": qvel,
            "energy": energy,
            "trace_qvel": trace_qvel,
            "trace_qacc": trace_qacc,
            "trace_actuator_force": trace_force,
            "env_steps": env_steps,
            "tec_work": tec_work,
            "tec_heat": tec_heat,
            "jerk_sq": jerk_sq,
            "jerk_count": jerk_count,
        }


def _actuated_dof(model: Any) -> tuple[np.ndarray, str | None]:
    """The qvel index each actuator drives, and why it is undefined if one is not on a joint.

    Shapes: -> (nu,) int; entries of non-joint actuators are 0 and must not be used.
    """
    import mujoco

    dofs = np.zeros(model.nu, dtype=np.int64)
    for i in range(model.nu):
        if model.actuator_trntype[i] != mujoco.mjtTrn.mjTRN_JOINT:
            kind = mujoco.mjtTrn(model.actuator_trntype[i]).name
            return dofs, (
                f"actuator {i} has transmission {kind}, not a joint: the joint velocity of "
                "TEC's work term (docs/metrics.md §4) is undefined for this task"
            )
        dofs[i] = model.jnt_dofadr[model.actuator_trnid[i, 0]]
    return dofs, None
