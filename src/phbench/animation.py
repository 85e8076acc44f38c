"""The final evaluation's first episode as an animated GIF (`eval_episode.gif` in the run folder).

One frame per observation the policy saw, reset frame included (the rows of probes.npz), shown at
the episode's real speed (one agent step per frame). Written from the frames the evaluation
already recorded: it consumes no random numbers and changes no result.
"""

from __future__ import annotations

import io
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from phbench.loggers import show_animation
from phbench.rundir.records import EVAL_ANIMATION_FILE, atomic_write_bytes

# Browsers show GIF delays under 20 ms as 100 ms; GIF stores delays in 10 ms units.
MIN_FRAME_MS = 20


def frame_ms(agent_dt: float) -> int:
    """GIF delay (ms) of one agent step of `agent_dt` seconds, in 10 ms units, >= 20 ms."""
    return max(MIN_FRAME_MS, 10 * round(100 * agent_dt))


def gif_bytes(frames: np.ndarray, delay_ms: int) -> bytes:
    """An endlessly looping GIF of frames (T, 3, H, W) uint8.

    The GIF encoder merges a frame identical to the one before into a longer frame, so the
    episode's length is the total duration over `delay_ms`, not always the number of frames.
    """
    from PIL import Image  # matplotlib's dependency, so always installed with seaborn

    images = [Image.fromarray(np.ascontiguousarray(frame.transpose(1, 2, 0))) for frame in frames]
    buffer = io.BytesIO()
    images[0].save(
        buffer, format="GIF", save_all=True, append_images=images[1:], duration=delay_ms, loop=0
    )
    return buffer.getvalue()


def write_episode_animation(
    run_dir: Path, frames: np.ndarray, agent_dt: float, loggers: Iterable = (), step: int = 0
) -> Path:
    """`<run_dir>/eval_episode.gif` of frames (T, 3, H, W) uint8, written atomically, and the
    same GIF in every logger that can show one (TensorBoard, W&B)."""
    data = gif_bytes(frames, frame_ms(agent_dt))
    path = Path(run_dir) / EVAL_ANIMATION_FILE
    atomic_write_bytes(path, data)
    show_animation(loggers, "eval/episode", path, data, frames.shape[2:], step)
    return path
