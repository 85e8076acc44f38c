"""One training process per run folder: `<run dir>/run.lock`.

The lock is an exclusive `flock` on the file, held for the life of the process, and the file
says who holds it (pid, host, start time). The kernel drops a flock when its process dies, however
it dies, so a lock left by a process killed with SIGKILL (or preempted) is free at once; the next
process finds the dead holder's details still in the file, says so, and takes it over. A process
that finds the lock held refuses to start, naming the folder and the holder.

The file is removed on release while the lock is still held; an acquirer therefore checks, once it
holds the flock, that the path still names the file it locked (else another process removed or
replaced it in between) and tries again.

A flock belongs to the open file description, which a forked child shares: the descriptor is
opened close-on-exec, and the env workers are forked from multiprocessing's fork server, which is
itself started by exec, so no worker keeps a dead trainer's lock alive.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import socket
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

LOCK_FILE = "run.lock"


class RunLocked(RuntimeError):
    """Another live process holds the run folder's lock; the message names folder and holder."""


@dataclass
class RunLock:
    """A held lock on a run folder; `release` (or leaving the `with` block) frees it.

    Attributes:
        path: The lock file.
        previous: What a dead holder had written in the lock file (pid, host, started), if
            there was one: the lock was taken over from it.
    """

    path: Path
    fd: int
    previous: dict | None

    def release(self) -> None:
        if self.fd < 0:
            return
        try:
            if _same_file(self.fd, self.path):
                self.path.unlink()
        finally:
            os.close(self.fd)  # drops the flock
            self.fd = -1

    def __enter__(self) -> RunLock:
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def _same_file(fd: int, path: Path) -> bool:
    try:
        on_disk = os.stat(path)
    except FileNotFoundError:
        return False
    held = os.fstat(fd)
    return (held.st_dev, held.st_ino) == (on_disk.st_dev, on_disk.st_ino)


def _holder(text: str) -> dict | None:
    try:
        info = json.loads(text)
    except json.JSONDecodeError:
        return None
    return info if isinstance(info, dict) else None


def describe_holder(info: dict | None) -> str:
    if not info:
        return "another process (no details in the lock file)"
    return (
        f"process {info.get('pid', '?')} on {info.get('host', '?')} "
        f"(started {info.get('started', '?')})"
    )


def holder(run_dir: Path | str) -> dict | None:
    """The lock file's contents (pid, host, start) if a live process holds the run's lock, else
    None. Read from /proc/locks, so the caller takes no lock itself and cannot make a starting
    trainer find the folder busy (a flock dies with its process, so a stale file left by a killed
    one reads as free); elsewhere than Linux a run always reads as not held."""
    path = Path(run_dir) / LOCK_FILE
    try:
        stat = os.stat(path)
        locks = Path("/proc/locks").read_text()
    except OSError:
        return None
    key = f"{os.major(stat.st_dev):02x}:{os.minor(stat.st_dev):02x}:{stat.st_ino}"
    if not any(
        line.split()[1:2] == ["FLOCK"] and key in line.split() for line in locks.splitlines()
    ):
        return None
    try:
        info = json.loads(path.read_text())
    except (OSError, ValueError):
        info = None
    return info if isinstance(info, dict) else {}


def acquire(run_dir: Path | str) -> RunLock:
    """Lock `run_dir` for this process (creating the folder), or raise `RunLocked`.

    Raises:
        RunLocked: If a live process holds the lock; the message names the folder and it.
    """
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    path = run_dir / LOCK_FILE
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as error:
            if error.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                os.close(fd)
                raise
            holder = _holder(_read(fd))
            os.close(fd)
            raise RunLocked(
                f"{run_dir} is being trained by {describe_holder(holder)}; "
                "one process per run folder: wait for it to finish or stop it first"
            ) from None
        if _same_file(fd, path):
            break
        os.close(fd)  # the file was released and removed between open and flock: retry
    left = _read(fd)
    mine = {
        "pid": os.getpid(),
        "host": socket.gethostname(),
        "started": datetime.now(UTC).isoformat(timespec="seconds"),
    }
    os.ftruncate(fd, 0)
    os.pwrite(fd, (json.dumps(mine) + "\n").encode(), 0)
    os.fsync(fd)
    return RunLock(path, fd, previous=(_holder(left) or {}) if left.strip() else None)


def _read(fd: int) -> str:
    size = os.fstat(fd).st_size
    return os.pread(fd, size, 0).decode("utf-8", errors="replace") if size else ""
