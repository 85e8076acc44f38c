"""Environments: dm_control tasks from pixels with physics probes, and parallel workers.

`MUJOCO_GL` is read by dm_control when it is first imported, so the default is set here, before
`dmc` (and through it dm_control) is imported.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from phbench.envs.dmc import (  # noqa: E402
    ENV_ARGUMENTS,
    DMCEnv,
    env_arguments,
    resolve_task,
    suite_tasks,
)
from phbench.envs.gl import ensure_gl  # noqa: E402
from phbench.envs.vector import VectorEnv  # noqa: E402

__all__ = [
    "ENV_ARGUMENTS",
    "DMCEnv",
    "env_arguments",
    "VectorEnv",
    "ensure_gl",
    "resolve_task",
    "suite_tasks",
]
