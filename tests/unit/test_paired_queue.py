"""reproduce/paired.py's families: a complete committed family is done wherever the queue runs; a
parent trained again gives back only what is missing when its kept pair is the same, and retires
the committed records it supersedes when it is not."""

from __future__ import annotations

import json
from pathlib import Path

from phbench.fork import pair_digest
from phbench.report import catalog
from tests.scripts import load_script


def _queue(tmp_path: Path):
    paired = load_script("paired")
    layout = paired.Layout(
        catalog.experiment("stage2_paired"), tmp_path / "runs", tmp_path / "scores"
    )
    return paired, layout


EVAL_HEADER = "method,task,seed,env_frames,episode,return,length,tec_work,tec_heat,msj,wall_s"


def _parent_here(paired, layout, seed: int, content: bytes) -> str:
    """The parent's run on this machine (its kept pair, an evaluation); the pair's digest."""
    (layout.parent(seed)).mkdir(parents=True, exist_ok=True)
    (layout.parent(seed) / "eval.csv").write_text(
        f"{EVAL_HEADER}\nph_dreamer,walker_stand,{seed},0,0,130.0,500,0.1,0.01,3.0e6,30.0\n"
    )
    path = paired.Family(layout, seed).pair_path
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(content)
    return pair_digest(path)


def _commit_evaluation(path: Path, pair: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(f"episode,pair,return\n0,{pair},1.0\n1,{pair},2.0\n")


def _commit_fork(folder: Path, pair: str) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    manifest = {"config": {"fork": {"pair_sha256": pair}}}
    (folder / "manifest.json").write_text(json.dumps(manifest))
    (folder / "summary.json").write_text(json.dumps({"status": "complete"}))


def _commit_family(paired, layout, seed: int, pair: str, arms=None) -> None:
    """Committed records of parent `seed`'s family from `pair`: all of it, or only `arms`."""
    family = paired.Family(layout, seed)
    _commit_evaluation(layout.evaluation(seed, "parent"), pair)
    gradient = layout.gradient(seed)
    gradient.parent.mkdir(parents=True, exist_ok=True)
    gradient.write_text("episode,step,dim,mujoco,model,action_l2,random\n")
    for arm, k in family.forks():
        if arms is None or arm in arms:
            _commit_fork(family.fork_scores(arm, k), pair)
            _commit_evaluation(layout.evaluation(seed, arm, k), pair)


def _family_jobs(queue, seed: int) -> list:
    """The jobs of parent `seed`'s family: 'parent p', 'gradient p', 'evaluate parent p', 'fork p
    arm k', 'evaluate p arm k'."""
    return [
        job
        for job in queue
        if job.name.split()[1] == str(seed) or job.name == f"evaluate parent {seed}"
    ]


def test_a_complete_committed_family_is_done_without_its_runs(tmp_path) -> None:
    paired, layout = _queue(tmp_path)
    _commit_family(paired, layout, 0, "a" * 16)
    queue = paired.jobs(layout, [0, 1], episodes=20, threads=1)
    assert paired.Family(layout, 0).complete()
    family0, family1 = _family_jobs(queue, 0), _family_jobs(queue, 1)
    assert len(family0) == len(family1) == 3 + 2 * 6
    assert all(job.done() for job in family0)
    assert not any(job.done() for job in family1)  # parent 1 not started


def test_a_parent_with_the_same_pair_gives_back_only_what_is_missing(tmp_path) -> None:
    paired, layout = _queue(tmp_path)
    digest = _parent_here(paired, layout, 0, b"the same parent")
    _commit_family(paired, layout, 0, digest, arms={"frozen", "paper"})
    queue = {job.name: job for job in paired.jobs(layout, [0], episodes=20, threads=1)}
    family = paired.Family(layout, 0)
    assert family.here() and not family.foreign() and not family.complete()
    assert queue["parent 0"].done() and queue["evaluate parent 0"].done()
    assert queue["fork 0 frozen 1"].done() and queue["evaluate 0 paper 0"].done()
    assert not queue["fork 0 strong 0"].done() and not queue["evaluate 0 r2_continue 0"].done()
    queue["parent 0"].export()  # nothing is retired
    assert layout.evaluation(0, "frozen", 1).exists()


def test_a_parent_trained_elsewhere_retires_the_records_it_supersedes(tmp_path) -> None:
    paired, layout = _queue(tmp_path)
    _commit_family(paired, layout, 0, "b" * 16, arms={"frozen", "paper", "strong"})
    queue = {job.name: job for job in paired.jobs(layout, [0], episodes=20, threads=1)}
    assert not queue["parent 0"].done()
    assert not queue["evaluate 0 paper 0"].done()  # no parent here: nothing below it counts
    new = _parent_here(paired, layout, 0, b"retrained on another CPU type")
    family = paired.Family(layout, 0)
    assert family.stale() and new in family.note() and "b" * 16 in family.note()
    assert queue["parent 0"].done() and not queue["evaluate 0 paper 0"].done()
    queue["parent 0"].export()
    assert not (layout.scores / "paired_eval" / "seed0" / "paper-fork_seed0.csv").exists()
    assert not (layout.scores / "forks" / "seed0").exists() and not layout.gradient(0).exists()
    assert (layout.scores / "parents" / "seed0" / "evaluations.csv").exists()  # the new parent's
    assert not family.stale() and family.note() is None
    assert not queue["gradient 0"].done() and not queue["fork 0 frozen 0"].done()


def test_a_complete_family_keeps_its_records_beside_a_foreign_parent(tmp_path) -> None:
    paired, layout = _queue(tmp_path)
    _commit_family(paired, layout, 0, "c" * 16)
    _parent_here(paired, layout, 0, b"some other parent")
    family = paired.Family(layout, 0)
    assert family.foreign() and family.complete() and not family.stale()
    assert "is not used" in family.note()
    family.export_parent()
    assert not (layout.scores / "parents" / "seed0").exists()  # the committed family's stay
    assert layout.evaluation(0, "strong", 0).exists()


def test_a_job_found_done_when_its_turn_comes_is_not_run(tmp_path) -> None:
    jobs = load_script("_jobs")
    out = tmp_path / "second.out"
    exported: list[str] = []
    first = jobs.Job(
        "first",
        ["python3", "-c", f"open({str(out)!r}, 'w').close()"],  # makes the second's output
        tmp_path / "first.log",
        [],
        (tmp_path / "first.log").exists,
    )
    second = jobs.Job(
        "second",
        ["python3", "-c", "raise SystemExit(5)"],
        tmp_path / "second.log",
        ["first"],
        out.exists,
        lambda: exported.append("second"),
    )
    schedule = jobs.Schedule([first, second], "test")
    assert schedule.pending == [first, second]
    assert schedule.run(jobs.Pool("test", 1, poll_s=0.05)) is None
    assert schedule.finished == {"first", "second"} and not schedule.failed
    assert exported == ["second"] and not (tmp_path / "second.log").exists()


def test_a_table_whose_records_were_retired_is_removed(tmp_path) -> None:
    from phbench.report import paired_report

    experiment = catalog.experiment("stage2_paired")
    scores, tables, figures = tmp_path / "scores", tmp_path / "tables", tmp_path / "figures"
    (scores / "action_gradient").mkdir(parents=True)
    rows = "episode,step,dim,mujoco,model,action_l2,random\n0,10,0,1.0,0.5,0.2,0.1\n"
    (scores / "action_gradient" / "seed0.csv").write_text(rows)
    folder = tables / "stage2_paired" / "cpu"
    stray = folder / "notes.txt"  # not a paired output: left alone
    folder.mkdir(parents=True)
    stray.write_text("")
    written = paired_report.write(scores, experiment.paired, tables, figures, experiment)
    assert sorted(p.name for p in written) == ["action_gradient.csv", "action_gradient.md"]
    (scores / "action_gradient" / "seed0.csv").unlink()  # retired
    assert paired_report.write(scores, experiment.paired, tables, figures, experiment) == []
    assert sorted(p.name for p in folder.iterdir()) == ["notes.txt"]
