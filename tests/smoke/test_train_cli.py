"""End-to-end runs of `phbench-train` on real DMC pixels (EGL) at the smoke budget."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from phbench.metrics.energy import mean_squared_jerk, tec_terms
from phbench.rundir.records import EVAL_COLUMNS
from tests.helpers import METHODS, REPO, compose_config

pytestmark = pytest.mark.slow


def train_command(run_dir: Path, *overrides: str) -> list[str]:
    return [
        sys.executable,
        "-m",
        "phbench.train",
        "budget=smoke",
        "torch_threads=1",
        f"hydra.run.dir={run_dir}",
        *overrides,
    ]


def run_train(run_dir: Path, *overrides: str, check: bool = True) -> subprocess.CompletedProcess:
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    proc = subprocess.run(
        train_command(run_dir, *overrides),
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    if check:
        assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


def assert_complete_records(run_dir: Path, method: str, budget_frames: int = 600) -> pd.DataFrame:
    for name in (
        "manifest.json",
        "eval.csv",
        "train.csv",
        "summary.json",
        "probes.npz",
        ".hydra/config.yaml",
        "checkpoints/last.ckpt",
    ):
        assert (run_dir / name).exists(), name
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["status"] == "complete" and summary["method"] == method
    assert summary["env_frames"] == budget_frames and summary["updates"] > 0
    evals = pd.read_csv(run_dir / "eval.csv")
    assert tuple(evals.columns) == EVAL_COLUMNS
    # start, every 300, final
    assert evals["env_frames"].tolist() == [*range(0, budget_frames, 300), budget_frames]
    assert not evals.duplicated(["env_frames", "episode"]).any()
    train = pd.read_csv(run_dir / "train.csv")
    assert {"env_frames", "train/loss/policy", "train/ac/imag_reward"} <= set(train.columns)
    return evals


def method_class(method: str) -> str:
    """The class a method config trains (`method._target_`)."""
    return compose_config(f"method={method}").method._target_


def one_method_per_class() -> list[str]:
    """The method configs whose runs the CLI tests check: one per method class (`method._target_`),
    the first in name order, i.e. the base whose name its variants extend. A variant config only
    sets flags of its base's class (the PH-Dreamer ablations), so its run goes through the same
    loop, records and manifest code as its base's; what it computes differently, its update in
    each stage, is covered per config by tests/unit (test_cpu_budget_builds,
    test_training_step_state, test_host_reads)."""
    by_class: dict[str, str] = {}
    for method in METHODS:
        by_class.setdefault(method_class(method), method)
    return list(by_class.values())


SMOKE_METHODS = one_method_per_class()
# The fixture's runs other than PH-Dreamer's are half the smoke budget: collection, updates, two
# evaluations and a checkpoint at the end, at half the rendering (the suite's largest cost).
# PH-Dreamer's keeps the whole budget, so that its stage 2 outlasts calibration. Reruns of a
# run pass its overrides, or they would be another config.
SHORT_FRAMES = 300


def fixture_frames(method: str) -> int:
    return 600 if method == "ph_dreamer" else SHORT_FRAMES


def fixture_overrides(method: str) -> tuple[str, ...]:
    return (
        f"method={method}",
        "env.task=walker_walk",
        f"budget.env_frames={fixture_frames(method)}",
    )


def test_smoke_runs_cover_every_method_class_once_by_its_base() -> None:
    assert sorted(map(method_class, SMOKE_METHODS)) == sorted(set(map(method_class, METHODS)))
    assert "ph_dreamer" in SMOKE_METHODS  # the base, not one of its ablations


@pytest.fixture(scope="module")
def smoke_runs(tmp_path_factory) -> dict[str, Path]:
    """One smoke run of each method class, two at a time (single-threaded runs; the suite's
    longest fixture, so the second core works on it once the other test worker is done)."""
    root = tmp_path_factory.mktemp("smoke")

    def train(method: str) -> Path:
        run_dir = root / method
        # R2-Dreamer's run also writes TensorBoard events (a logger is not part of the run's
        # identity: the other tests rerun it without one). The console is kept for its tests.
        logger = ["logger=tensorboard"] if method == "r2dreamer" else []
        proc = run_train(run_dir, *fixture_overrides(method), *logger)
        (root / f"{method}.stderr").write_text(proc.stderr)
        (root / f"{method}.stdout").write_text(proc.stdout)
        return run_dir

    with ThreadPoolExecutor(max_workers=2) as pool:
        return dict(zip(SMOKE_METHODS, pool.map(train, SMOKE_METHODS), strict=True))


# What Lightning and torch used to print on every run (the tip, the LeafSpec deprecation, the
# two-hot encoder's strided bucketize input, checkpoint saves without weights_only).
THIRD_PARTY_NOISE = ("litlogger", "LeafSpec", "searchsorted", "weights_only")


@pytest.mark.parametrize("method", SMOKE_METHODS)
def test_a_run_prints_no_third_party_notices(method: str, smoke_runs) -> None:
    stderr = (smoke_runs[method].parent / f"{method}.stderr").read_text()
    assert [noise for noise in THIRD_PARTY_NOISE if noise in stderr] == [], stderr[-3000:]


def test_a_run_prints_one_line_per_evaluation(smoke_runs) -> None:
    run_dir = smoke_runs["r2dreamer"]
    lines = [
        line
        for line in (run_dir.parent / "r2dreamer.stdout").read_text().splitlines()
        if "evaluation at" in line
    ]
    evals = pd.read_csv(run_dir / "eval.csv").groupby("env_frames")["return"].mean()
    assert [line.split(" env frames")[0].split()[-1] for line in lines] == [
        str(frames) for frames in evals.index
    ]
    for line, mean in zip(lines, evals, strict=True):
        assert f"return {mean:.1f} (mean of 1)" in line


def test_final_evaluation_animation_in_run_folder_and_tensorboard(smoke_runs) -> None:
    """eval_episode.gif: one frame per observation of the final evaluation's first episode
    (probes.npz rows: the reset and each of its 100 agent steps) at 50 ms each, a few hundred
    KB at most; TensorBoard holds the same GIF."""
    from PIL import Image
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    run_dir = smoke_runs["r2dreamer"]
    gif = run_dir / "eval_episode.gif"
    frames = len(np.load(run_dir / "probes.npz")["reward"])
    final = pd.read_csv(run_dir / "eval.csv").query(
        f"env_frames == {fixture_frames('r2dreamer')} and episode == 0"
    )
    assert frames == int(final["length"].iloc[0]) + 1 == 101
    with Image.open(gif) as animation:
        assert animation.size == (64, 64) and animation.n_frames <= frames
        durations = []
        for index in range(animation.n_frames):
            animation.seek(index)
            durations.append(animation.info["duration"])
    assert sum(durations) == 50 * frames  # identical consecutive frames are merged, not lost
    assert gif.stat().st_size < 400_000
    events = EventAccumulator(str(run_dir / "tensorboard"), size_guidance={"images": 0})
    events.Reload()
    (image,) = events.Images("eval/episode")
    assert image.encoded_image_string == gif.read_bytes()


@pytest.mark.parametrize("method", SMOKE_METHODS)
def test_method_trains_and_writes_complete_records(method: str, smoke_runs) -> None:
    assert_complete_records(smoke_runs[method], method, budget_frames=fixture_frames(method))


@pytest.mark.parametrize("method", SMOKE_METHODS)
def test_manifest_lists_the_method_deviations(method: str, smoke_runs) -> None:
    """A run says what it was: manifest.json lists the backbone's deviations, then the method
    module's `DEVIATIONS`, then the budget's line, the shared ones pointing at docs/."""
    import importlib

    from phbench.deviations import BACKBONE_DEVIATIONS

    manifest = json.loads((smoke_runs[method] / "manifest.json").read_text())
    module = importlib.import_module(method_class(method).rpartition(".")[0])
    *listed, budget_line = manifest["deviations"]
    assert listed == [*BACKBONE_DEVIATIONS, *module.DEVIATIONS]
    assert budget_line.startswith("budget=smoke is not the paper's protocol")
    assert all("docs/" in line for line in (*BACKBONE_DEVIATIONS, budget_line))


def test_eval_physics_metrics_equal_recomputation_from_traces(smoke_runs) -> None:
    """tec_* and msj of the final eval episode, recomputed from its recorded probe traces."""
    run_dir = smoke_runs["r2dreamer"]
    probes = np.load(run_dir / "probes.npz")
    final = f"env_frames == {fixture_frames('r2dreamer')} and episode == 0"
    row = pd.read_csv(run_dir / "eval.csv").query(final).iloc[0]
    steps = probes["trace_qvel"][1:]  # (T, R, nv) after each agent step; row 0 is the reset
    qvel = steps.reshape(-1, steps.shape[-1])
    qacc = probes["trace_qacc"][1:].reshape(-1, steps.shape[-1])
    force = probes["trace_actuator_force"][1:].reshape(-1, probes["trace_actuator_force"].shape[-1])
    assert len(qvel) == 200 and np.isfinite(qvel).all()  # time_limit 200 env frames
    actuated = np.arange(3, 9)  # walker: actuators drive dofs 3..8 (docs/metrics.md §8)
    work, heat = tec_terms(force, qvel[:, actuated], dt=0.025)
    assert row["tec_work"] == pytest.approx(work, rel=1e-9)
    assert row["tec_heat"] == pytest.approx(heat, rel=1e-9)
    assert row["msj"] == pytest.approx(mean_squared_jerk(qacc, dt=0.025), rel=1e-9)


def test_env_frame_clock_drives_ph_dreamer_schedules(smoke_runs) -> None:
    """In a real run the curriculum weight rises above 0, the run crosses into stage 2 at
    0.8 of the budget, and after calibration the constraints are evaluated (non-zero) with
    the multipliers updated from them; a clock that never advanced would fail every line."""
    train = pd.read_csv(smoke_runs["ph_dreamer"] / "train.csv")
    updates = train.dropna(subset=["train/ph/stage"])
    assert (updates["train/ph/lambda"].dropna() > 0).any()
    stage2 = updates[updates["train/ph/stage"] == 2]
    frames = fixture_frames("ph_dreamer")
    assert len(stage2) and (stage2["env_frames"] >= 0.8 * frames).all()
    assert (updates.loc[updates["train/ph/stage"] == 1, "env_frames"] < 0.8 * frames).all()
    constrained = stage2[stage2["train/constraints/calibrating"] == 0]
    assert len(constrained) and (constrained["train/constraints/c_energy"].abs() > 0).all()
    assert constrained["train/constraints/mean_abs_energy"].gt(0).all()
    split = constrained["train/constraints/grad_norm_policy"].notna()  # every 10th update
    assert split.any() and split.sum() >= len(constrained) // 10


def test_rerun_of_complete_run_does_nothing(smoke_runs) -> None:
    run_dir = smoke_runs["r2dreamer"]
    before = (run_dir / "eval.csv").read_text()
    proc = run_train(run_dir, *fixture_overrides("r2dreamer"))
    assert "is complete" in proc.stdout
    assert (run_dir / "eval.csv").read_text() == before


def test_rerun_with_another_config_is_refused_and_keeps_records(smoke_runs) -> None:
    run_dir = smoke_runs["r2dreamer"]
    before = (run_dir / "eval.csv").read_text()
    overrides = fixture_overrides("r2dreamer")
    proc = run_train(run_dir, *overrides, "train.train_ratio=8", check=False)
    assert proc.returncode != 0
    assert "holds a run with a different config (train.train_ratio: 16 -> 8)" in proc.stderr
    assert (run_dir / "eval.csv").read_text() == before
    # How a run executes (threads, fused norms) is not part of what it computes: the same run.
    same = run_train(run_dir, *overrides, "torch_threads=2", "compile_norms=true")
    assert "is complete" in same.stdout


def test_updates_begin_after_start_frames_at_the_train_ratio(tmp_path: Path) -> None:
    """train_start_frames=200: no update before 200 frames, then one per B*T/ratio agent steps
    (smoke: 4*16/16 = 4) with no catch-up burst, so about (300 - 100) / 4 = 50 updates in all
    (+-1: reset steps are agent steps without env frames). A burst would give about 70.
    Also the one end-to-end run with the cpu budget's fused norms (compile_norms=true)."""
    run_dir = tmp_path / "run"
    overrides = ("method=r2dreamer", "env.task=walker_walk", "compile_norms=true")
    run_train(run_dir, *overrides, "budget.train_start_frames=200")
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["updates"] == pytest.approx(50, abs=1)
    updates = pd.read_csv(run_dir / "train.csv").dropna(subset=["train/loss/policy"])
    assert updates["env_frames"].min() >= 200
    # Between the first and last update the frames advance 2 (action repeat) x 4 per update.
    span = updates["env_frames"].max() - updates["env_frames"].min()
    assert span == pytest.approx(8 * (len(updates) - 1), abs=8)


def kill_when(run_dir: Path, overrides: list[str], ready: Callable[[], bool]) -> None:
    """Start `phbench-train` and SIGKILL it (preemption: no chance to clean up) as soon as
    `ready()` holds, or when it exits or 400 s pass."""
    proc = subprocess.Popen(
        train_command(run_dir, *overrides), cwd=REPO, stdout=subprocess.DEVNULL, text=True
    )
    deadline = time.time() + 400
    while not ready() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.1)
    proc.send_signal(signal.SIGKILL)
    proc.wait()


def test_kill_before_first_checkpoint_then_rerun_keeps_one_attempt(tmp_path: Path) -> None:
    """Killed after its frame-0 evaluation but before any checkpoint, a rerun starts over: the
    earlier rows go to discarded/<time>/ instead of being duplicated in eval.csv."""
    run_dir = tmp_path / "run"
    overrides = ["method=r2dreamer", "env.task=walker_walk", "budget.env_frames=120"]
    kill_when(run_dir, overrides, (run_dir / "eval.csv").exists)
    assert not (run_dir / "checkpoints" / "last.ckpt").exists()
    first_rows = (run_dir / "eval.csv").read_text()
    rerun = run_train(run_dir, *overrides)
    assert "starting over from frame 0" in rerun.stdout
    evals = assert_complete_records(run_dir, "r2dreamer", budget_frames=120)
    assert not evals.duplicated(["env_frames", "episode"]).any()
    (discarded,) = (run_dir / "discarded").iterdir()
    assert (discarded / "eval.csv").read_text() == first_rows


def test_corrupt_checkpoint_is_reported_and_kept(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    (run_dir / "checkpoints").mkdir(parents=True)
    corrupt = run_dir / "checkpoints" / "last.ckpt"
    corrupt.write_bytes(b"not a checkpoint")
    proc = run_train(run_dir, "method=r2dreamer", "env.task=walker_walk", check=False)
    assert proc.returncode != 0
    assert str(corrupt) in proc.stderr and "corrupt checkpoint" in proc.stderr
    said = [line for line in proc.stderr.splitlines() if line.startswith("phbench-train:")]
    assert len(said) == 1 and "not a torch.save archive" in said[0]
    assert corrupt.read_bytes() == b"not a checkpoint"


@pytest.mark.parametrize(
    ("override", "expected"),
    [
        ("method=dreamerv4", "unknown method 'dreamerv4'; valid choices: "),
        ("budget=huge", "unknown budget 'huge'; valid choices: cpu, paper, smoke"),
        ("env.task=walker_fly", "walker_fly"),
    ],
)
def test_bad_input_fails_with_one_clear_line(override: str, expected: str, tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "phbench.train", override, f"hydra.run.dir={tmp_path}"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode != 0
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and expected in lines[0], proc.stderr
    if override.startswith("method"):
        assert "r2dreamer" in lines[0] and "dreamerv3" in lines[0]
    assert not any(tmp_path.iterdir())  # nothing written


def test_diagnose_measures_a_complete_run_and_puts_it_beside_its_score(
    smoke_runs, tmp_path: Path
) -> None:
    """reproduce/diagnose.py on a real run: its final policy both ways over 2 episodes of 100
    agent steps (time limit 200 frames, action repeat 2; walker's reward is in [0, 1] per frame)
    and its action effects, written in the run and exported beside its score."""
    import shutil

    from phbench.rundir import reading, records

    run = tmp_path / "run"
    shutil.copytree(smoke_runs["ph_dreamer"], run)  # the fixture's runs stay as trained
    command = [sys.executable, str(REPO / "reproduce" / "diagnose.py"), str(run), "--episodes=2"]
    proc = subprocess.run(
        [*command, f"--scores-dir={tmp_path / 'scores'}", "--experiment=diagnosed"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    found = reading.read_diagnostics(run)
    assert found["episodes"] == 2 and found["checkpoint_frames"] == fixture_frames("ph_dreamer")
    for key in ("policy_mean_returns", "policy_sample_returns"):
        assert len(found[key]) == 2 and all(0 <= r <= 200 for r in found[key]), found[key]
    assert found["action_effects_setup"] == {"horizon": 15, "starts": [10, 30, 50, 70]}
    effects = found["action_effects"]
    assert sorted(effects) == ["model_spread", "rank_rho", "real_spread", "spread_ratio"]
    if effects["spread_ratio"] is not None:  # null where MuJoCo's spread is 0 (NaN)
        ratio = effects["model_spread"] / effects["real_spread"]
        assert effects["spread_ratio"] == pytest.approx(ratio)
    score = tmp_path / "scores" / "diagnosed" / "smoke" / "ph_dreamer" / "walker_walk" / "seed0"
    assert (score / records.DIAGNOSTICS_FILE).read_bytes() == (
        run / records.DIAGNOSTICS_FILE
    ).read_bytes()
    assert f"scores {score}" in proc.stdout and "policy mean" in proc.stdout

    refused = subprocess.run(
        [*command[:2], str(tmp_path)], cwd=REPO, capture_output=True, text=True, timeout=120
    )
    assert refused.returncode == 1
    assert refused.stderr.strip().endswith("not a complete run folder (no summary.json)")
