"""Agent steps per second of `VectorEnv` on walker_walk, 64x64 pixels, action repeat 2.

Run: `MUJOCO_GL=egl pytest tests/bench/test_env_speed.py --benchmark-only`. The figure to watch
is `extra_info["agent_steps_per_s"]` (all envs together); with rendering on N free cores, N
parallel envs should give close to N times the throughput of one. On a shared machine the wall
clock also measures the neighbours, so `worker_cpu_ms_per_agent_step` (CPU time the workers
spent per agent step, from /proc) is recorded too: if it stays flat from 1 to 2 envs, the
workers do not slow each other down and throughput scales with the cores that are free.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from phbench.envs import VectorEnv

VECTOR_STEPS = 20  # per timed call; episodes are 500 agent steps, so no auto-reset is timed
ROUNDS = 3


def cpu_seconds(pids: list[int]) -> float | None:
    """User + system CPU time of the processes so far (Linux /proc), None where unavailable."""
    try:
        fields = [Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split() for pid in pids]
    except OSError:
        return None
    ticks = sum(int(f[11]) + int(f[12]) for f in fields)  # utime, stime: fields 14, 15 of stat
    return ticks / os.sysconf("SC_CLK_TCK")


@pytest.mark.benchmark(group="env", warmup=False)
@pytest.mark.parametrize("num_envs", [1, 2])
def test_vector_env_speed(benchmark, num_envs: int) -> None:
    rng = np.random.default_rng(0)
    with VectorEnv("walker_walk", list(range(num_envs)), parallel=True) as vec:
        vec.reset()
        vec.step(rng.uniform(-1, 1, (num_envs, vec.act_dim)))  # first frames: GL warm-up

        def run() -> dict[str, np.ndarray]:
            for _ in range(VECTOR_STEPS):
                obs = vec.step(rng.uniform(-1, 1, (num_envs, vec.act_dim)))
            return obs

        cpu_before = cpu_seconds(vec.worker_pids)
        obs = benchmark.pedantic(run, rounds=ROUNDS, iterations=1)
        cpu_after = cpu_seconds(vec.worker_pids)
    assert obs["image"].shape == (num_envs, 3, 64, 64) and not obs["is_first"].any()
    if benchmark.stats is not None:  # None under --benchmark-disable
        agent_steps = VECTOR_STEPS * num_envs
        benchmark.extra_info["num_envs"] = num_envs
        benchmark.extra_info["agent_steps_per_s"] = agent_steps / benchmark.stats.stats.mean
        benchmark.extra_info["env_frames_per_s"] = 2 * agent_steps / benchmark.stats.stats.mean
        if cpu_before is not None and cpu_after is not None:
            per_step_ms = 1000 * (cpu_after - cpu_before) / (agent_steps * ROUNDS)
            benchmark.extra_info["worker_cpu_ms_per_agent_step"] = per_step_ms
