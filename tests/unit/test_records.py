"""Run records: atomic writes, the eval log on resume, and errors that name the bad file."""

import json
import os
from pathlib import Path

import pytest

from phbench.rundir import manifest, reading, records
from phbench.rundir.records import EVAL_COLUMNS, EvalLog, RecordError


def _row(env_frames: int, episode: int, ret: float = 1.5) -> dict:
    return {
        "method": "r2dreamer",
        "task": "walker_walk",
        "seed": 0,
        "env_frames": env_frames,
        "episode": episode,
        "return": ret,
        "length": 500,
        "tec_work": 3.25,
        "tec_heat": 1.0,
        "msj": float("nan"),
        "wall_s": 12.0,
    }


def test_atomic_write_leaves_only_the_target(tmp_path: Path) -> None:
    target = tmp_path / "sub" / "a.json"
    records.atomic_write_json(target, {"b": 1, "a": [1, 2]})
    records.atomic_write_json(target, {"c": 2})
    assert json.loads(target.read_text()) == {"c": 2}
    assert sorted(p.name for p in target.parent.iterdir()) == ["a.json"]
    umask = os.umask(0)
    os.umask(umask)
    assert target.stat().st_mode & 0o777 == 0o666 & ~umask  # like any file, not owner-only


def test_atomic_write_failure_keeps_old_file_and_no_tmp(tmp_path: Path) -> None:
    target = tmp_path / "a.json"
    records.atomic_write_text(target, "old")

    class Unserialisable:
        def __str__(self) -> str:
            raise RuntimeError("boom")

    with pytest.raises(RuntimeError):
        records.atomic_write_json(target, {"x": Unserialisable()})
    assert target.read_text() == "old"
    assert os.listdir(tmp_path) == ["a.json"]


def test_eval_log_columns_roundtrip_and_resume_without_duplicates(tmp_path: Path) -> None:
    path = tmp_path / "eval.csv"
    log = EvalLog(path)
    log.append([_row(0, 0), _row(0, 1)])
    log.append([_row(1000, 0), _row(1000, 1)])
    assert path.read_text().splitlines()[0] == ",".join(EVAL_COLUMNS)

    # A resume from a checkpoint at 0 frames re-runs the evaluation at 1000.
    resumed = EvalLog(path)
    assert resumed.truncate_after(0) == 2
    resumed.append([_row(1000, 0, 2.0), _row(1000, 1, 2.0)])
    rows = EvalLog(path).rows()
    keys = [(r["env_frames"], r["episode"]) for r in rows]
    assert keys == [(0, 0), (0, 1), (1000, 0), (1000, 1)]
    assert [r["return"] for r in rows] == [1.5, 1.5, 2.0, 2.0]
    assert rows[0]["tec_work"] == 3.25 and rows[0]["msj"] != rows[0]["msj"]  # NaN kept as empty
    frame = reading.read_eval(path)
    assert list(frame.columns) == list(EVAL_COLUMNS) and len(frame) == 4
    assert not [p for p in tmp_path.iterdir() if p.name != "eval.csv"]


def test_eval_log_rejects_rows_with_wrong_keys(tmp_path: Path) -> None:
    row = _row(0, 0)
    del row["msj"]
    with pytest.raises(ValueError, match="msj"):
        EvalLog(tmp_path / "eval.csv").append([row])
    assert not (tmp_path / "eval.csv").exists()


def test_summary_marks_completion(tmp_path: Path) -> None:
    assert not records.is_complete(tmp_path)
    with pytest.raises(ValueError, match="final_return"):
        records.write_summary(tmp_path, {"method": "r2dreamer"})
    summary = dict.fromkeys(records.SUMMARY_KEYS, 0) | {"status": "complete"}
    records.write_summary(tmp_path, summary)
    assert records.is_complete(tmp_path)
    (tmp_path / "summary.json").write_text("{truncated")
    assert not records.is_complete(tmp_path)


def test_manifest_fields(tmp_path: Path) -> None:
    config = {"seed": 0, "method": {"name": "r2dreamer"}}
    written = manifest.write_manifest(tmp_path, config, "smoke", "cpu")
    on_disk = json.loads((tmp_path / "manifest.json").read_text())
    assert on_disk == written
    assert set(written["versions"]) == set(manifest.VERSIONED_PACKAGES)
    assert written["budget"] == "smoke" and written["device"] == "cpu"
    reordered = {"method": {"name": "r2dreamer"}, "seed": 0}
    assert written["config_sha256"] == manifest.config_hash(reordered)
    assert written["config_sha256"] != manifest.config_hash(reordered | {"seed": 1})
    assert set(written["git"]) == {"commit", "dirty"}
    assert written["start_time_utc"].endswith("+00:00")
    assert written["config"] == config and manifest.recorded_config(tmp_path) == config


def test_manifest_keeps_every_start_of_a_resumed_run(tmp_path: Path) -> None:
    config = {"seed": 0}
    first = manifest.write_manifest(
        tmp_path, config, "cpu", "cpu (Intel Xeon), native bf16 kernels"
    )
    assert first["segments"] == [
        {"start_time_utc": first["start_time_utc"], "device": first["device"], "git": first["git"]}
    ]
    second = manifest.write_manifest(
        tmp_path, config, "cpu", "cpu (AMD EPYC), emulated bf16 kernels"
    )
    assert [seg["device"] for seg in second["segments"]] == [first["device"], second["device"]]
    assert second["device"] == "cpu (AMD EPYC), emulated bf16 kernels"  # this start's
    # a manifest written before segments existed: its own start becomes the first segment
    old = {k: v for k, v in first.items() if k != "segments"} | {"start_time_utc": "then"}
    (tmp_path / "manifest.json").write_text(json.dumps(old))
    third = manifest.write_manifest(tmp_path, config, "cpu", "cpu")
    assert [seg["start_time_utc"] for seg in third["segments"]] == ["then", third["start_time_utc"]]


def test_config_changes_name_dotted_keys_and_ignore_runtime_keys() -> None:
    old = {"seed": 0, "train": {"train_ratio": 128, "batch_size": 16}, "torch_threads": 1}
    new = {"seed": 0, "train": {"train_ratio": 256}, "torch_threads": 2, "budget": {"x": 1}}
    assert manifest.config_changes(old, new) == [
        "budget.x: <unset> -> 1",
        "train.batch_size: 16 -> <unset>",
        "train.train_ratio: 128 -> 256",
    ]
    runtime = {"resume": False, "logger": {"kind": "tb"}, "experiment_name": "moved"}
    assert manifest.config_changes(old, old | runtime) == []
    assert manifest.recorded_config(Path("/nonexistent/run")) is None


def test_key_added_later_with_behaviour_preserving_default_is_no_change(monkeypatch) -> None:
    monkeypatch.setitem(manifest.ADDED_KEY_DEFAULTS, "train.log_every", 1)
    recorded = {"seed": 0, "train": {"train_ratio": 128}}
    assert (
        manifest.config_changes(
            recorded, {"seed": 0, "train": {"train_ratio": 128, "log_every": 1}}
        )
        == []
    )
    # another value than the one the old runs used is a change, as is an unlisted new key
    assert manifest.config_changes(
        recorded, {"seed": 0, "train": {"train_ratio": 128, "log_every": 5}}
    ) == ["train.log_every: 1 -> 5"]
    assert manifest.config_changes(
        recorded, {"seed": 0, "train": {"train_ratio": 128, "other": 0}}
    ) == ["train.other: <unset> -> 0"]


def test_a_recorded_config_is_read_with_the_keys_added_since(monkeypatch) -> None:
    """`fill_added_keys` sets a listed key only where its parent node exists and the key does
    not: a recorded value stays, and a method without constraints gains none."""
    from omegaconf import OmegaConf

    monkeypatch.setattr(
        manifest, "ADDED_KEY_DEFAULTS", {"env.shadows": True, "method.constraints.kind": "energy"}
    )
    recorded = OmegaConf.create({"env": {"task": "walker_walk"}, "method": {"name": "r2dreamer"}})
    filled = manifest.fill_added_keys(recorded)
    assert OmegaConf.to_container(filled) == {
        "env": {"task": "walker_walk", "shadows": True},
        "method": {"name": "r2dreamer"},
    }
    smoke = OmegaConf.create({"env": {"shadows": False}, "method": {"constraints": {}}})
    assert OmegaConf.to_container(manifest.fill_added_keys(smoke)) == {
        "env": {"shadows": False},
        "method": {"constraints": {"kind": "energy"}},
    }


def test_read_run_and_find_runs(tmp_path: Path) -> None:
    run = tmp_path / "exp" / "r2dreamer" / "walker_walk" / "seed0"
    EvalLog(run / "eval.csv").append([_row(0, 0)])
    (run / ".hydra").mkdir()
    (run / ".hydra" / "config.yaml").write_text(
        "seed: 0\nmethod: {name: r2dreamer, display_name: R2-Dreamer}\nrun_name: ${method.name}\n"
    )
    (run / "train.csv").write_text("step,env_frames,train/ac/imag_reward\n1,4,0.5\n")
    other = tmp_path / "exp" / "r2dreamer" / "walker_walk" / "seed1"
    EvalLog(other / "eval.csv").append([_row(0, 0)])
    assert reading.find_runs(tmp_path) == [run, other]

    record = reading.read_run(run)
    assert record.config["run_name"] == "r2dreamer"  # interpolations resolved
    assert record.train["train/ac/imag_reward"].tolist() == [0.5]
    assert record.summary is None and not record.complete and record.probes is None


@pytest.mark.parametrize(
    ("name", "content"),
    [
        ("eval.csv", "method,task\nr2dreamer,walker_walk\n"),
        ("eval.csv", ""),
        ("summary.json", "{not json"),
        ("train.csv", '"unterminated\n1,2\n'),
    ],
)
def test_corrupt_record_error_names_the_file(tmp_path: Path, name: str, content: str) -> None:
    EvalLog(tmp_path / "eval.csv").append([_row(0, 0)])
    (tmp_path / name).write_text(content)
    with pytest.raises(RecordError, match=str(tmp_path / name)):
        reading.read_run(tmp_path)


def test_missing_eval_is_not_a_run(tmp_path: Path) -> None:
    with pytest.raises(RecordError, match="not a run folder"):
        reading.read_run(tmp_path)


def test_set_aside_attempt_moves_only_attempt_records(tmp_path: Path) -> None:
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / "checkpoints" / "last.ckpt").write_bytes(b"ckpt")
    (run / "eval.csv").write_text("old evals")
    (run / "manifest.json").write_text("{}")
    moved = records.set_aside_attempt(run)
    assert moved is not None and moved.parent == run / "discarded"
    assert (moved / "eval.csv").read_text() == "old evals"
    assert (moved / "checkpoints" / "last.ckpt").read_bytes() == b"ckpt"
    assert not (run / "eval.csv").exists() and not (run / "checkpoints").exists()
    assert (run / "manifest.json").exists()  # the run's identity stays
    assert records.set_aside_attempt(run) is None  # nothing left to move
    (run / "eval.csv").write_text("new evals")
    assert reading.find_runs(tmp_path) == [run]  # a discarded attempt is not a run


@pytest.mark.parametrize(
    ("content", "reason"),
    [
        (b"not a checkpoint", "not a torch.save archive"),
        ({"callbacks": {}}, "no state_dict"),
        ({"state_dict": {}, "callbacks": {}}, "no training-loop state"),
    ],
)
def test_a_checkpoint_without_loop_counters_is_one_error_naming_it(
    tmp_path: Path, content, reason: str
) -> None:
    import torch

    path = tmp_path / "last.ckpt"
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        torch.save(content, path)
    with pytest.raises(RecordError, match=reason) as caught:
        records.loop_counters(path)
    assert str(path) in str(caught.value) and "\n" not in str(caught.value)
    state = {"state_dict": {}, "callbacks": {records.LOOP_STATE_KEY: {"env_frames": 4000}}}
    torch.save(state, path)
    assert records.loop_counters(path) == {"env_frames": 4000}
