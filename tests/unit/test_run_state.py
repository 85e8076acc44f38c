"""One vocabulary of run states: read alike with and without the checkpoint's counters."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from phbench.rundir import lock, records, state


def _checkpoint(run_dir: Path, content: bytes | None = None) -> None:
    path = run_dir / records.CHECKPOINT_FILE
    path.parent.mkdir(parents=True)
    if content is not None:
        path.write_bytes(content)
        return
    loop = {"env_frames": 300, "wall_s": 12.0}
    torch.save({"state_dict": {}, "callbacks": {records.LOOP_STATE_KEY: loop}}, path)


@pytest.mark.parametrize("counters", [True, False])
def test_each_folder_reads_as_its_state_with_or_without_torch(tmp_path, counters) -> None:
    good, truncated, bare = tmp_path / "good", tmp_path / "truncated", tmp_path / "bare"
    _checkpoint(good)
    _checkpoint(truncated, b"PK\x03\x04")
    bare.mkdir()
    assert state.of_run(good, counters=counters).state == state.CHECKPOINTED
    assert state.of_run(truncated, counters=counters).state == state.CHECKPOINT_UNREADABLE
    assert state.of_run(bare, counters=counters).state == state.NO_CHECKPOINT
    assert state.of_run(tmp_path / "absent", counters=counters).state == state.NOT_STARTED
    assert state.of_run(good, counters=counters).frames == (300 if counters else 0)


def test_a_held_lock_is_training_now_and_a_finished_run_never_is(tmp_path) -> None:
    run = tmp_path / "run"
    with lock.acquire(run):
        held = state.of_run(run)
        records.atomic_write_json(
            run / records.SUMMARY_FILE, {"status": "complete", "env_frames": 10}
        )
        finished = state.of_run(run)
    assert held.state == state.NO_CHECKPOINT and held.training
    assert held.text().startswith("no checkpoint, training now (pid ")
    assert finished == state.RunState(state.COMPLETE, 10, 0.0)
    assert finished.text() == "complete"


def test_a_score_folder_makes_the_run_scored_before_its_run_folder_is_read(tmp_path) -> None:
    score_dir = tmp_path / "score"
    score_dir.mkdir()
    (score_dir / "score.json").write_text("not json")  # unreadable: scored, of unknown frames
    assert state.of_run(tmp_path / "absent", score_dir) == state.RunState(state.SCORED)


def test_counts_name_the_states_present_in_vocabulary_order() -> None:
    found = [state.NOT_STARTED, state.SCORED, state.NOT_STARTED, state.CHECKPOINTED]
    assert state.counts_text(found, 1) == (
        "1 scored, 1 checkpointed, 2 not started; 1 training now"
    )
    assert state.counts_text([], 0) == "no runs; 0 training now"
