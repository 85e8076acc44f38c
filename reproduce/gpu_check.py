"""GPU check: update time, peak memory and compile time per method, eager vs compiled, then a
short real run with records.

    python reproduce/gpu_check.py                    # CUDA: size12m, 16x64, 16-mixed
    python reproduce/gpu_check.py --device cpu       # the same code path on CPU, tiny size

Each method's agent is built from its config for walker_walk and trained on one random
replay-shaped batch through a real Lightning Trainer (precision plugin, manual optimisation,
logging), `--updates` updates after one warm-up, once eagerly and once with `compile=true`
(`phbench.compiled`). Printed per method and mode: median update time, peak memory (CUDA:
allocated by PyTorch; CPU: the process's maximum resident set) and the first update's time
(compilation included). Then `--run-frames` frames of a real run (phbench-train, budget=smoke
with this device, model and precision; records under results/runs/gpu_check_scratch, removed
afterwards) whose records are checked. On a host without CUDA `--device cuda` fails at once
with one line.
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import lightning as L
import torch

REPO = Path(__file__).resolve().parents[1]
DEFAULTS = {  # device -> (model, batch BxT, precision)
    "cuda": ("size12m", "16x64", "16-mixed"),
    "cpu": ("tiny", "2x8", "32"),
}
SCRATCH = "gpu_check_scratch"


def fail(message: str) -> None:
    print(f"gpu-check: {message}", file=sys.stderr)
    sys.exit(2)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    from phbench.paths import config_choices

    methods = config_choices("method")
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", choices=("cuda", "cpu"), default="cuda")
    parser.add_argument("--methods", default=",".join(methods), help="comma-separated")
    parser.add_argument("--model", help="model size (default: size12m on cuda, tiny on cpu)")
    parser.add_argument("--batch", help="BxT (default: 16x64 on cuda, 2x8 on cpu)")
    parser.add_argument("--precision", choices=("32", "bf16-mixed", "16-mixed"))
    parser.add_argument("--updates", type=int, default=20, help="timed updates per mode")
    parser.add_argument(
        "--modes", default="eager,compiled", help="eager and/or compiled, comma-separated"
    )
    parser.add_argument("--run-frames", type=int, default=4000, help="0: no real run")
    args = parser.parse_args(argv)
    if args.device == "cuda" and not torch.cuda.is_available():
        fail(
            "no CUDA device here (torch.cuda.is_available() is False, torch "
            f"{torch.__version__}); `make gpu-check DEVICE=cpu` runs the same checks on CPU"
        )
    model, batch, precision = DEFAULTS[args.device]
    args.model = args.model or model
    args.batch = args.batch or batch
    args.precision = args.precision or precision
    if args.precision == "16-mixed" and args.device != "cuda":
        fail("--precision 16-mixed needs CUDA; valid on cpu: 32, bf16-mixed")
    args.methods = args.methods.split(",")
    unknown = sorted(set(args.methods) - set(methods))
    if unknown:
        fail(f"unknown method {unknown}; valid: {', '.join(methods)}")
    args.modes = args.modes.split(",")
    if not args.modes or set(args.modes) - {"eager", "compiled"}:
        fail(f"--modes {','.join(args.modes)} (valid: eager, compiled)")
    try:
        args.B, args.T = (int(v) for v in args.batch.split("x"))
    except ValueError:
        fail(f"--batch {args.batch} (valid: BxT, e.g. 16x64)")
    if args.updates < 1:
        fail(f"--updates {args.updates} (valid: 1 or more)")
    return args


class UpdateTimer(L.Callback):
    """Wall time of every training batch (synchronised on CUDA)."""

    def __init__(self, device: str) -> None:
        self.device, self.times = device, []

    def sync(self) -> None:
        if self.device == "cuda":
            torch.cuda.synchronize()

    def on_train_batch_start(self, *args) -> None:
        self.sync()
        self.start = time.perf_counter()

    def on_train_batch_end(self, *args) -> None:
        self.sync()
        self.times.append(time.perf_counter() - self.start)


def peak_memory_mib(device: str) -> float:
    if device == "cuda":
        return torch.cuda.max_memory_allocated() / 2**20
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux


def time_updates(args, method: str, mode: str, env) -> dict[str, float]:
    from hydra import compose, initialize_config_dir
    from torch.utils.data import DataLoader

    from phbench.agent import NonFiniteLossError
    from phbench.batch import random_batch
    from phbench.build import build_agent
    from phbench.compiled import compile_update
    from phbench.paths import CONFIG_DIR

    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        cfg = compose("train", overrides=[f"method={method}", f"model={args.model}"])
    L.seed_everything(0, verbose=False)
    agent = build_agent(cfg, env)
    agent.budget_frames = 10_000
    batch = random_batch(agent, env, args.B, args.T)  # the Trainer moves it to the device
    if mode == "compiled":
        compile_update(agent, args.device)
    if args.device == "cuda":
        torch.cuda.reset_peak_memory_stats()
    timer = UpdateTimer(args.device)
    steps = args.updates + 1
    trainer = L.Trainer(
        max_steps=steps,
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        accelerator="gpu" if args.device == "cuda" else "cpu",
        devices=1,
        num_sanity_val_steps=0,
        precision=args.precision,
        callbacks=[timer],
    )
    trainer.fit(agent, train_dataloaders=DataLoader([batch] * steps, batch_size=None))
    assert len(timer.times) == steps, (len(timer.times), steps)
    try:  # fp16: a run of skipped updates fails the check, as it stops a training run
        agent.check_fp16_skips()
    except NonFiniteLossError as error:
        fail(f"{method} {mode}: {error}")
    losses = {k: v for k, v in agent.train_metrics.flush().items() if "/loss/" in k}
    bad = sorted(k for k, v in losses.items() if v != v or abs(v) == float("inf"))
    if bad:
        fail(f"{method} {mode}: non-finite losses {bad}")
    return dict(
        first_s=timer.times[0],
        update_s=statistics.median(timer.times[1:]),
        peak_mib=peak_memory_mib(args.device),
    )


def real_run(args) -> None:
    """A short phbench-train run on this device; its records must be complete."""
    run_dir = REPO / "results" / "runs" / SCRATCH
    shutil.rmtree(run_dir, ignore_errors=True)
    command = [
        sys.executable,
        "-m",
        "phbench.train",
        "method=r2dreamer",
        "env.task=walker_walk",
        "budget=smoke",
        f"budget.env_frames={args.run_frames}",
        f"budget.eval_every_frames={args.run_frames}",
        f"budget.checkpoint_every_frames={args.run_frames}",
        f"model={args.model}",
        f"precision={args.precision}",
        f"device={args.device}",
        f"experiment_name={SCRATCH}",
        "torch_threads=1",
    ]
    start = time.perf_counter()
    done = subprocess.run(command, cwd=REPO, capture_output=True, text=True)
    wall = time.perf_counter() - start
    try:
        if done.returncode != 0:
            tail = (done.stderr or done.stdout).strip().splitlines()[-1:]
            fail(f"the real run failed (exit {done.returncode}): {' '.join(tail)}")
        summaries = list(run_dir.rglob("summary.json"))
        train_csv = list(run_dir.rglob("train.csv"))
        if not summaries or not train_csv:
            fail(f"the real run wrote no summary.json/train.csv under {run_dir}")
        rows = len(train_csv[0].read_text().splitlines()) - 1
        print(
            f"real run: {args.run_frames} frames in {wall:.0f} s, {rows} train.csv rows, "
            f"records complete ({summaries[0].parent.relative_to(REPO)})"
        )
    finally:
        shutil.rmtree(run_dir, ignore_errors=True)


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    from phbench.console import quiet_third_party_output
    from phbench.envs.dmc import DMCEnv
    from phbench.runtime import retain_freed_memory

    quiet_third_party_output()
    retain_freed_memory()
    if args.device == "cuda":
        torch.backends.cuda.matmul.allow_tf32 = True
        torch.backends.cudnn.allow_tf32 = True
    device_name = torch.cuda.get_device_name() if args.device == "cuda" else "cpu"
    print(
        f"gpu-check on {device_name}: model={args.model} batch={args.batch} "
        f"precision={args.precision} updates={args.updates} torch {torch.__version__}"
    )
    env = DMCEnv("walker_walk", seed=0)
    print("| method | mode | update (s) | first update incl. compile (s) | peak memory (MiB) |")
    print("|---|---|---|---|---|")
    for method in args.methods:
        for mode in args.modes:
            r = time_updates(args, method, mode, env)
            print(
                f"| {method} | {mode} | {r['update_s']:.4f} | {r['first_s']:.1f} | "
                f"{r['peak_mib']:.0f} |",
                flush=True,
            )
    if args.run_frames > 0:
        real_run(args)


if __name__ == "__main__":
    main()
