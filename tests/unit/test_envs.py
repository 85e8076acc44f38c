"""Properties of the dm_control wrapper and the vector env: real MuJoCo, real EGL rendering."""

from __future__ import annotations

import os
import subprocess
import sys

import mujoco
import numpy as np
import pytest

from phbench.envs import DMCEnv, VectorEnv, resolve_task
from phbench.metrics.energy import EpisodePhysics, mean_squared_jerk, tec_terms


def random_actions(seed: int, steps: int, act_dim: int, scale: float = 1.0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-scale, scale, (steps, act_dim))


def run_episode(env: DMCEnv, actions: np.ndarray) -> list[dict]:
    """Reset, then step until is_last (at most len(actions) steps); all observations."""
    observations = [env.reset()]
    for action in actions:
        observations.append(env.step(action))
        if observations[-1]["is_last"]:
            break
    return observations


@pytest.fixture(scope="module")
def walker() -> DMCEnv:
    env = DMCEnv("walker_walk", seed=0, time_limit=21)
    yield env
    env.close()


def test_dmc_unknown_task_lists_valid_names() -> None:
    with pytest.raises(ValueError, match="Unknown DMC task 'walker_wlak'") as info:
        DMCEnv("walker_wlak", seed=0)
    for name in ("walker_walk", "cheetah_run", "ball_in_cup_catch", "point_mass_easy"):
        assert name in str(info.value)


def test_dmc_task_names_split_at_the_suite_domain() -> None:
    assert resolve_task("ball_in_cup_catch") == ("ball_in_cup", "catch")
    assert resolve_task("point_mass_easy") == ("point_mass", "easy")
    assert resolve_task("cartpole_balance_sparse") == ("cartpole", "balance_sparse")


def test_dmc_observation_shapes_and_dtypes(walker: DMCEnv) -> None:
    nq, nv, nu, repeat = walker.nq, walker.nv, walker.nu, walker.action_repeat
    first = walker.reset()
    obs = walker.step(np.zeros(walker.act_dim))
    expected = {
        "image": ((3, 64, 64), np.uint8),
        "reward": ((), np.float32),
        "qpos": ((nq,), np.float64),
        "qvel": ((nv,), np.float64),
        "energy": ((2,), np.float64),
        "trace_qvel": ((repeat, nv), np.float64),
        "trace_qacc": ((repeat, nv), np.float64),
        "trace_actuator_force": ((repeat, nu), np.float64),
    }
    for current in (first, obs):
        for key, (shape, dtype) in expected.items():
            assert current[key].shape == shape and current[key].dtype == dtype, key
        for key in ("is_first", "is_last", "is_terminal"):
            assert isinstance(current[key], bool), key
    assert walker.obs_shape == (3, 64, 64) and walker.act_dim == 6
    assert first["is_first"] and not obs["is_first"]
    assert first["reward"] == 0.0 and first["env_steps"] == 0 and first["jerk_count"] == 0
    assert np.isnan(first["trace_qvel"]).all() and np.isfinite(obs["trace_qvel"]).all()
    assert first["image"].std() > 0  # a real frame, not a blank buffer
    assert not np.array_equal(first["image"], walker.reset()["image"])  # seeded random init


def test_dmc_action_repeat_matches_dm_control(walker: DMCEnv) -> None:
    from dm_control import suite

    actions = random_actions(1, 5, walker.act_dim)
    reference = suite.load("walker", "walk", task_kwargs={"random": 7})
    env = DMCEnv("walker_walk", seed=7)
    env.reset()
    reference.reset()
    for action in actions:
        obs = env.step(action)
        rewards = [reference.step(action).reward for _ in range(2)]
        assert obs["env_steps"] == 2
        assert obs["reward"] == np.float32(sum(rewards))
        np.testing.assert_array_equal(obs["qpos"], reference.physics.data.qpos)
    env.close()


def test_dmc_episode_ends_at_time_limit() -> None:
    env = DMCEnv("walker_walk", seed=0, time_limit=20)
    observations = run_episode(env, random_actions(0, 50, env.act_dim))
    assert len(observations) == 1 + 10  # 20 env steps at action repeat 2
    assert [obs["is_last"] for obs in observations] == [False] * 10 + [True]
    assert not any(obs["is_terminal"] for obs in observations)
    assert sum(obs["env_steps"] for obs in observations) == 20
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(env.act_dim))
    env.close()


def test_dmc_odd_time_limit_pads_the_last_traces(walker: DMCEnv) -> None:
    observations = run_episode(walker, random_actions(2, 50, walker.act_dim))
    last = observations[-1]
    assert len(observations) == 1 + 11 and last["is_last"] and last["env_steps"] == 1
    assert np.isfinite(last["trace_qacc"][0]).all() and np.isnan(last["trace_qacc"][1]).all()
    np.testing.assert_array_equal(last["trace_qvel"][0], last["qvel"])


@pytest.mark.parametrize("task", ["walker_walk", "cheetah_run"])
def test_dmc_energy_equals_mujoco_recomputation(task: str) -> None:
    env = DMCEnv(task, seed=3)
    model = env.physics.model.ptr
    observations = run_episode(env, random_actions(3, 4, env.act_dim))
    for obs in observations:
        data = mujoco.MjData(model)
        data.qpos[:], data.qvel[:] = obs["qpos"], obs["qvel"]
        mujoco.mj_forward(model, data)
        data.energy[:] = 0.0
        mujoco.mj_energyPos(model, data)
        mujoco.mj_energyVel(model, data)
        np.testing.assert_allclose(obs["energy"], data.energy, rtol=1e-12, atol=1e-12)
    assert observations[-1]["energy"][1] > 0  # moving: kinetic energy present
    env.close()


def test_dmc_physics_increments_sum_to_trace_metrics(walker: DMCEnv) -> None:
    # Actions beyond [-1, 1] reach MuJoCo unclipped; the motors (gain 1) clamp them.
    actions = random_actions(4, 50, walker.act_dim, scale=1.5)
    observations = run_episode(walker, actions)
    episode = EpisodePhysics(walker.nv)
    for obs in observations:
        episode.add(obs)
    steps = observations[1:]
    taken = [slice(0, obs["env_steps"]) for obs in steps]
    force = np.concatenate(
        [o["trace_actuator_force"][s] for o, s in zip(steps, taken, strict=True)]
    )
    qvel = np.concatenate([o["trace_qvel"][s] for o, s in zip(steps, taken, strict=True)])
    qacc = np.concatenate([o["trace_qacc"][s] for o, s in zip(steps, taken, strict=True)])
    assert len(qacc) == 21

    commanded = np.repeat(actions[: len(steps)], 2, axis=0)[:21]
    np.testing.assert_allclose(force, np.clip(commanded, -1.0, 1.0), atol=1e-12)
    work, heat = tec_terms(force, qvel[:, walker.actuated_dof], walker.control_dt)
    result = episode.result()
    assert episode.jerk_count == 20
    np.testing.assert_allclose(result["tec_work"], work, rtol=1e-12)
    np.testing.assert_allclose(result["tec_heat"], heat, rtol=1e-12)
    np.testing.assert_allclose(
        result["msj"], mean_squared_jerk(qacc, walker.control_dt), rtol=1e-12
    )
    assert work > 0 and heat > 0


@pytest.mark.parametrize(
    ("task", "dims", "actuated", "agent_dt"),
    [
        ("walker_walk", (9, 9, 6), range(3, 9), 0.05),
        ("cheetah_run", (9, 9, 6), range(3, 9), 0.02),
        ("hopper_hop", (7, 7, 4), range(3, 7), 0.04),
        ("reacher_easy", (2, 2, 2), range(0, 2), 0.04),
    ],
)
def test_dmc_dofs_and_timesteps_match_the_suite(
    task: str, dims: tuple[int, int, int], actuated: range, agent_dt: float
) -> None:
    env = DMCEnv(task, seed=0)
    assert (env.nq, env.nv, env.nu) == dims and env.act_dim == dims[2]
    np.testing.assert_array_equal(env.actuated_dof, list(actuated))
    assert env.agent_dt == pytest.approx(agent_dt) and env.control_dt * 2 == env.agent_dt


def test_dmc_plain_rendering_drops_shadows_and_multisampling_only() -> None:
    """shadows=False, antialias=False: the same state (the physics is untouched), a frame of
    the same scene rendered without the shadow maps and with one sample per pixel; each flag
    alone gives a third frame, so each reaches the renderer."""
    frames = {}
    for shadows, antialias in ((True, True), (False, True), (True, False), (False, False)):
        env = DMCEnv("walker_walk", seed=0, shadows=shadows, antialias=antialias)
        first = env.reset()
        quality = env._physics.model.vis.quality
        assert (quality.shadowsize > 0, quality.offsamples > 0) == (shadows, antialias)
        frames[shadows, antialias] = first["image"], first["qpos"]
        env.close()
    full_image, full_qpos = frames[True, True]
    for key, (image, qpos) in frames.items():
        np.testing.assert_array_equal(qpos, full_qpos)
        if key != (True, True):
            assert not np.array_equal(image, full_image), key
            # the same scene: the frames differ at edges and in shade, not in content
            assert np.abs(image.astype(int) - full_image.astype(int)).mean() < 20
    assert not np.array_equal(frames[False, True][0], frames[True, False][0])


def test_dmc_default_camera_per_domain() -> None:
    assert DMCEnv("cheetah_run", seed=0).camera == 0
    quadruped = DMCEnv("quadruped_walk", seed=0)
    assert quadruped.camera == 2


def test_dmc_tendon_actuators_have_no_tec_work() -> None:
    env = DMCEnv("quadruped_walk", seed=0)  # its actuators drive tendons, not joints
    with pytest.raises(ValueError, match="not a joint"):
        _ = env.actuated_dof
    env.reset()
    obs = env.step(np.zeros(env.act_dim))
    assert np.isnan(obs["tec_work"]) and np.isfinite(obs["tec_heat"])


def test_gl_failure_names_backend_and_fix() -> None:
    # GLFW cannot open a window without a display, so the backend import fails.
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env["MUJOCO_GL"] = "glfw"
    code = "from phbench.envs import DMCEnv; DMCEnv('walker_walk', 0).reset()"
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert proc.returncode != 0
    last_line = proc.stderr.strip().splitlines()[-1]
    assert last_line.startswith("RuntimeError: MuJoCo offscreen rendering failed")
    assert "MUJOCO_GL='glfw'" in last_line and "libegl1" in last_line and "osmesa" in last_line


def test_gl_default_backend_is_egl() -> None:
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    code = (
        "import os, phbench.envs, dm_control._render as r; "
        "print(os.environ['MUJOCO_GL'], r.BACKEND)"
    )
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert proc.stdout.split() == ["egl", "egl"], proc.stderr


def test_vector_parallel_equals_serial_and_autoresets() -> None:
    seeds, steps = [0, 1], 5
    actions = random_actions(5, steps, 6)[:, None].repeat(2, axis=1)  # (steps, N, A)
    runs = {}
    for parallel in (True, False):
        with VectorEnv("walker_walk", seeds, parallel=parallel, time_limit=6) as vec:
            assert (vec.num_envs, vec.act_dim, vec.obs_shape) == (2, 6, (3, 64, 64))
            assert (vec.nq, vec.nv, vec.nu, vec.action_repeat) == (9, 9, 6, 2)
            assert vec.agent_dt == pytest.approx(0.05)
            runs[parallel] = [vec.reset()] + [vec.step(action) for action in actions]
    for parallel_obs, serial_obs in zip(runs[True], runs[False], strict=True):
        assert parallel_obs.keys() == serial_obs.keys()
        for key in parallel_obs:
            np.testing.assert_array_equal(parallel_obs[key], serial_obs[key], err_msg=key)
    obs = runs[True]
    assert obs[0]["image"].shape == (2, 3, 64, 64)
    assert not np.array_equal(obs[0]["qpos"][0], obs[0]["qpos"][1])  # the seeds reach the envs
    # time_limit 6 = 3 agent steps: obs 3 is last, obs 4 the reset (its action ignored).
    assert [bool(o["is_last"].all()) for o in obs] == [False, False, False, True, False, False]
    assert obs[4]["is_first"].all() and (obs[4]["env_steps"] == 0).all()
    assert (obs[4]["reward"] == 0).all() and not obs[5]["is_first"].any()


@pytest.mark.parametrize(
    ("kwargs", "when"), [({"time_limit": 0}, "start"), ({"camera": 99}, "reset")]
)
def test_vector_worker_error_reaches_parent_with_traceback(kwargs: dict, when: str) -> None:
    with pytest.raises(ValueError) as info:
        with VectorEnv("walker_walk", [0], parallel=True, **kwargs) as vec:
            vec.reset()
    assert when == "reset" or "time_limit" in str(info.value)
    cause = info.value.__cause__
    assert "env worker 0 (seed 0) failed" in str(cause) and "Traceback" in str(cause)
    assert "dmc.py" in str(cause)
