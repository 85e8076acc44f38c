"""Training metrics: their means over `logger.log_every` updates, accumulated on the device;
train.csv, a Lightning logger that appends rows and survives resumes (docs/protocol.md §4);
the optional W&B logger; episode animations in TensorBoard and W&B.

Lightning's CSVLogger deletes an existing metrics file when it starts, which would erase the
history of a resumed run; this one keeps it and drops only rows past the resumed frame.
"""

from __future__ import annotations

import csv
import hashlib
import io
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import torch
from lightning.pytorch.loggers import Logger, TensorBoardLogger, WandbLogger
from lightning.pytorch.utilities import rank_zero_only
from torch import Tensor

from phbench.rundir.records import atomic_write_text


class MetricMeans:
    """Per-update metrics summed where they live, read back as means in one copy per device.

    `add` never reads a tensor on the host (no device sync inside an update); `flush` stacks
    each device's sums and copies them once. A key counts only the updates that logged it, so
    a metric an update does not log (PH-Dreamer's stage-1 terms in its frozen stage) is absent
    from a row rather than repeated from an earlier update.
    """

    def __init__(self) -> None:
        self.sums: dict[str, Tensor | float] = {}
        self.counts: dict[str, int] = {}
        self.updates = 0  # updates since the last flush

    def add(self, metrics: dict[str, Tensor | float]) -> None:
        """Metrics of the update in progress (0-dim tensors or numbers); one call or several."""
        for key, value in metrics.items():
            value = value.detach().float() if isinstance(value, Tensor) else float(value)
            self.sums[key] = self.sums[key] + value if key in self.sums else value
            self.counts[key] = self.counts.get(key, 0) + 1

    def end_update(self) -> None:
        self.updates += 1

    def flush(self) -> dict[str, float]:
        """Means since the last flush (empty if nothing was added); starts a new interval."""
        means: dict[str, float] = {}
        by_device: dict[torch.device, list[str]] = {}
        for key, value in self.sums.items():
            if isinstance(value, Tensor):
                by_device.setdefault(value.device, []).append(key)
            else:
                means[key] = value / self.counts[key]
        for keys in by_device.values():
            values = torch.stack([self.sums[k] for k in keys]).cpu().tolist()  # the one copy
            means |= {k: v / self.counts[k] for k, v in zip(keys, values, strict=True)}
        self.sums, self.counts, self.updates = {}, {}, 0
        return means


class TrainCSVLogger(Logger):
    """Rows of logged metrics in `<run_dir>/train.csv`; new columns rewrite the file atomically."""

    def __init__(self, run_dir: Path, flush_every: int = 100) -> None:
        super().__init__()
        self.path = Path(run_dir) / "train.csv"
        self.flush_every = flush_every
        self.pending: list[dict[str, Any]] = []
        self.columns: list[str] = self._read_header()

    @property
    def name(self) -> str:
        return "train"

    @property
    def version(self) -> str:
        return ""

    def _read_header(self) -> list[str]:
        if not self.path.exists():
            return []
        with open(self.path, newline="") as handle:
            return next(csv.reader(handle), [])

    @rank_zero_only
    def log_hyperparams(self, params: Any, *args: Any, **kwargs: Any) -> None:
        """The resolved config is saved in .hydra/config.yaml by phbench-train; nothing to do."""

    @rank_zero_only
    def log_metrics(self, metrics: dict[str, float], step: int | None = None) -> None:
        self.pending.append({"step": step, **metrics})
        if len(self.pending) >= self.flush_every:
            self.save()

    @rank_zero_only
    def save(self) -> None:
        if not self.pending:
            return
        keys = {key for row in self.pending for key in row}
        new = sorted(keys - set(self.columns))
        if new or not self.path.exists():
            rows = self._read_rows() + self.pending
            self.columns = ["step", "env_frames"] + sorted(
                {k for row in rows for k in row} - {"step", "env_frames"}
            )
            self._write(rows)
        else:
            with open(self.path, "a", newline="") as handle:
                csv.DictWriter(handle, self.columns).writerows(self.pending)
        self.pending = []

    @rank_zero_only
    def finalize(self, status: str) -> None:
        self.save()

    def truncate_after(self, env_frames: int) -> None:
        """Drop rows logged after `env_frames` (they are replayed by a resumed run)."""
        if not self.path.exists():
            return
        rows = [
            r
            for r in self._read_rows()
            if r.get("env_frames") in ("", None) or float(r["env_frames"]) <= env_frames
        ]
        self._write(rows)

    def _read_rows(self) -> list[dict[str, Any]]:
        if not self.path.exists():
            return []
        with open(self.path, newline="") as handle:
            return list(csv.DictReader(handle))

    def _write(self, rows: list[dict[str, Any]]) -> None:
        buffer = io.StringIO()
        writer = csv.DictWriter(buffer, self.columns, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
        atomic_write_text(self.path, buffer.getvalue())


def wandb_logger(run_dir: Path, project: str, mode: str, name: str) -> WandbLogger:
    """Weights & Biases run files in `<run_dir>/wandb` (mode "offline": nothing is sent; `wandb
    sync` uploads them later). The W&B run id is derived from the run folder, so a resumed run
    continues the same W&B run.

    Raises:
        ModuleNotFoundError: If the `wandb` package (extra `.[wandb]`) is not installed.
    """
    import wandb  # noqa: F401 - fail here, by name, rather than inside the Trainer

    run_id = hashlib.sha256(str(Path(run_dir).resolve()).encode()).hexdigest()[:16]
    return WandbLogger(
        save_dir=str(run_dir),
        project=project,
        name=name,
        id=run_id,
        offline=mode == "offline",
        resume="allow",
        log_model=False,
    )


def show_animation(
    loggers: Iterable[Logger],
    tag: str,
    path: Path,
    gif: bytes,
    size: tuple[int, int],
    step: int,
) -> None:
    """Show an episode GIF (bytes `gif`, file `path`, frames of `size` = (H, W)) in the loggers
    that display images: TensorBoard plays a GIF held in an image summary (Images tab), W&B as
    a video. Other loggers (train.csv) are skipped."""
    for logger in loggers:
        if isinstance(logger, TensorBoardLogger):
            from tensorboard.compat.proto.summary_pb2 import Summary

            height, width = size
            image = Summary.Image(
                height=height, width=width, colorspace=3, encoded_image_string=gif
            )
            summary = Summary(value=[Summary.Value(tag=tag, image=image)])
            # The writer's own add_video would encode the GIF again (through moviepy).
            logger.experiment._get_file_writer().add_summary(summary, step)
            logger.experiment.flush()
        elif isinstance(logger, WandbLogger):
            logger.log_video(tag, [str(path)], step=step, format=["gif"])
