"""reproduce/_jobs.py: a schedule's jobs start once their needs are done, a job done before is not
run again, a failed need skips what hangs on it, and SIGTERM stops the pool's jobs."""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
from pathlib import Path

from tests.scripts import load_script


def _job(jobs, tmp_path: Path, name: str, code: str, needs=(), exported=None):
    """A job whose command runs `code` and whose output is the file named after it."""
    out = tmp_path / f"{name}.out"
    script = f"{code}\nfrom pathlib import Path; Path({str(out)!r}).write_text('')"
    return jobs.Job(
        name,
        [sys.executable, "-c", script],
        tmp_path / "logs" / f"{name}.log",
        list(needs),
        out.exists,
        (lambda: exported.append(name)) if exported is not None else (lambda: None),
    )


def test_a_schedule_runs_in_dependency_order_and_skips_what_a_failure_blocks(tmp_path) -> None:
    jobs = load_script("_jobs")
    exported: list[str] = []
    (tmp_path / "before.out").write_text("")  # done by an earlier start
    queue = [
        _job(jobs, tmp_path, "before", "raise SystemExit(1)", exported=exported),
        _job(jobs, tmp_path, "after", "", ["before"], exported),
        _job(jobs, tmp_path, "broken", "raise SystemExit(3)", exported=exported),
        _job(jobs, tmp_path, "blocked", "", ["broken"], exported),
        _job(jobs, tmp_path, "last", "", ["after"], exported),
    ]
    rewrites = []
    schedule = jobs.Schedule(queue, "test", after_done=lambda: rewrites.append(1))
    assert schedule.run(jobs.Pool("test", 1, poll_s=0.05)) is None
    assert exported == ["before", "after", "last"]  # 'before' exported, not run again
    assert schedule.failed == {"broken", "blocked"} and not (tmp_path / "blocked.out").exists()
    assert len(rewrites) == 2  # after each job that ran and ended done
    assert (tmp_path / "logs" / "broken.log").exists()


def test_sigterm_stops_the_jobs_in_progress_and_starts_no_other(tmp_path) -> None:
    jobs = load_script("_jobs")
    wait = (
        "import signal, sys, time\n"
        "signal.signal(signal.SIGTERM, lambda *a: sys.exit(143))\n"
        f"open({str(tmp_path / 'started')!r}, 'w').close()\n"
        "time.sleep(120)"
    )
    queue = [_job(jobs, tmp_path, "long", wait), _job(jobs, tmp_path, "next", "", ["long"])]
    schedule = jobs.Schedule(queue, "test")

    def term_once_started() -> None:
        deadline = time.monotonic() + 60
        while not (tmp_path / "started").exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        os.kill(os.getpid(), signal.SIGTERM)

    before = signal.getsignal(signal.SIGTERM)
    sender = threading.Thread(target=term_once_started)
    sender.start()
    start = time.monotonic()
    assert schedule.run(jobs.Pool("test", 2, poll_s=0.05)) == "SIGTERM"
    sender.join()
    assert time.monotonic() - start < 60  # the job was stopped, not waited for
    assert schedule.stopped == ["long"] and not schedule.failed  # stopped, not failed: it resumes
    assert [job.name for job in schedule.pending] == ["next"]
    assert signal.getsignal(signal.SIGTERM) == before


def test_a_job_exiting_143_unasked_has_failed(tmp_path) -> None:
    jobs = load_script("_jobs")
    schedule = jobs.Schedule([_job(jobs, tmp_path, "odd", "raise SystemExit(143)")], "test")
    assert schedule.run(jobs.Pool("test", 1, poll_s=0.05)) is None
    assert schedule.failed == {"odd"} and schedule.stopped == []
