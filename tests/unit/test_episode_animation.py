"""The evaluation animation (phbench.animation): a GIF of every frame at the episode's speed, the
same bytes in TensorBoard, a W&B video in offline run files; no random numbers consumed."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from phbench.animation import frame_ms, write_episode_animation
from phbench.loggers import TrainCSVLogger
from phbench.rundir.records import EVAL_ANIMATION_FILE


def frames_of(count: int, size: int = 16) -> np.ndarray:
    """(T, 3, H, W) uint8 frames, each distinct, of few colours (GIF's palette holds them)."""
    frames = np.zeros((count, 3, size, size), dtype=np.uint8)
    for t in range(count):
        frames[t, t % 3, : t + 1, :] = 200  # a bar that grows by one row per frame
        frames[t, 2, -1, : (t % size) + 1] = 90
    return frames


def decoded(path: Path) -> tuple[list[np.ndarray], list[int]]:
    with Image.open(path) as gif:
        frames, durations = [], []
        for index in range(gif.n_frames):
            gif.seek(index)
            frames.append(np.asarray(gif.convert("RGB")).transpose(2, 0, 1))
            durations.append(gif.info["duration"])
    return frames, durations


def test_gif_holds_every_frame_at_the_agent_step_rate(tmp_path: Path) -> None:
    frames = frames_of(12)
    torch_state, numpy_state = torch.get_rng_state(), np.random.get_state()
    path = write_episode_animation(tmp_path, frames, agent_dt=0.05)
    assert torch.equal(torch.get_rng_state(), torch_state)  # evaluation RNG untouched
    assert np.random.get_state()[1].tolist() == numpy_state[1].tolist()
    assert path == tmp_path / EVAL_ANIMATION_FILE
    shown, durations = decoded(path)
    assert len(shown) == 12 and durations == [50] * 12  # 0.05 s per agent step
    for original, frame in zip(frames, shown, strict=True):
        assert np.array_equal(original, frame)


def test_identical_frames_keep_the_episode_duration(tmp_path: Path) -> None:
    frames = frames_of(6)[[0, 1, 1, 1, 2, 3]]  # the GIF encoder merges repeated frames
    _, durations = decoded(write_episode_animation(tmp_path, frames, agent_dt=0.04))
    assert sum(durations) == 6 * 40


def test_frame_delay_is_in_gif_units_and_visible_in_browsers() -> None:
    assert frame_ms(0.05) == 50 and frame_ms(0.0125) == 20 and frame_ms(0.004) == 20


def test_tensorboard_shows_the_same_gif(tmp_path: Path) -> None:
    if importlib.util.find_spec("tensorboard") is None:
        pytest.skip("tensorboard is not installed (pip install -e '.[tensorboard]')")
    from lightning.pytorch.loggers import TensorBoardLogger
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    logger = TensorBoardLogger(str(tmp_path), name="tensorboard", version="")
    path = write_episode_animation(tmp_path, frames_of(5), 0.05, [logger], step=42)
    logger.finalize("success")
    events = EventAccumulator(str(tmp_path / "tensorboard"), size_guidance={"images": 0})
    events.Reload()
    (image,) = events.Images("eval/episode")
    assert image.step == 42 and (image.height, image.width) == (16, 16)
    assert image.encoded_image_string == path.read_bytes()


def test_wandb_offline_writes_its_run_files(tmp_path: Path) -> None:
    if importlib.util.find_spec("wandb") is None:
        pytest.skip("wandb is not installed (optional extra: pip install -e '.[wandb]')")
    from phbench.build import loggers
    from tests.helpers import compose_config

    cfg = compose_config("logger=wandb", "budget=smoke")
    assert cfg.logger.mode == "offline"
    csv, wandb_logger = loggers(cfg, tmp_path, TrainCSVLogger(tmp_path))
    wandb_logger.log_metrics({"train/loss/dyn": 1.5, "env_frames": 8}, step=1)
    write_episode_animation(tmp_path, frames_of(5), 0.05, [csv, wandb_logger], step=1)
    wandb_logger.experiment.finish()
    (run,) = (tmp_path / "wandb").glob("offline-run-*")
    assert list(run.glob("run-*.wandb"))  # the run's records, for `wandb sync`
    assert list(run.glob("files/media/videos/eval/episode_*.gif"))
