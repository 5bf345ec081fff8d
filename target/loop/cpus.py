"""Which CPU a real-time loop runs on: one per target, claimed, so targets on one machine differ.

Five targets on one machine used to pin their loops to the same CPU at SCHED_FIFO 80 and
miss about 20 % of their ticks. Now a loop claims its CPU with an exclusive ``flock`` on
``/dev/shm/hbox-cpu-<N>.lock`` for as long as it runs (the kernel drops the lock when the
process ends, even by SIGKILL: nothing stale to clean). The file holds the claimant's pid,
for messages.

* ``claim_cpu(None, cpus)``: the last free CPU of ``cpus`` (the last ones are the least used by
  the rest of the system); when every CPU already runs a loop, the last one, *shared*, and the
  report says so (the loop then risks overruns, and its overrun-storm guard stays on);
* ``claim_cpu(n, cpus)``: CPU ``n``, refused (:class:`~hapticbox.common.errors.ParameterError`
  on ``--cpu``) if it is not one of ``cpus`` or another loop holds it.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import weakref
from collections.abc import Sequence
from pathlib import Path

from hapticbox.common.errors import ParameterError

#: where the claim files live (a tmpfs every user can write)
LOCK_DIR = Path("/dev/shm")


def lock_path(cpu: int, directory: Path | None = None) -> Path:
    return (directory or LOCK_DIR) / f"hbox-cpu-{cpu}.lock"


def _try_lock(path: Path) -> int | None:
    """An fd holding an exclusive lock on ``path``, or None when another process holds it (or
    the file cannot be opened at all: another user's, unreadable; counted as taken)."""
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
        with contextlib.suppress(OSError):
            os.fchmod(fd, 0o666)  # whatever the umask: other users' targets must open it too
    except OSError:
        try:  # another user's file: a read-only fd can still be locked
            fd = os.open(path, os.O_RDONLY)
        except OSError:
            return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        return None
    with contextlib.suppress(OSError):
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    return fd


def holder(cpu: int, directory: Path | None = None) -> str:
    """Who holds ``cpu``'s claim, for messages ("pid N", or "another process")."""
    try:
        text = lock_path(cpu, directory).read_text().strip()
    except OSError:
        text = ""
    return f"pid {text}" if text.isdigit() else "another process"


def _close(fd: int) -> None:
    with contextlib.suppress(OSError):
        os.close(fd)


class CpuClaim:
    """A CPU for one loop: ``cpu``, and whether it is ``shared`` with another loop's claim."""

    def __init__(self, cpu: int, fd: int | None, shared: bool, note: str) -> None:
        self.cpu = cpu
        self.shared = shared
        self.note = note  # for the clock's report
        self._fd = fd
        # a claim dropped without release() (a loop built and never run) still gives the CPU back
        self._finalizer = weakref.finalize(self, _close, fd) if fd is not None else None

    def release(self) -> None:
        self._fd = None
        if self._finalizer is not None:
            self._finalizer()  # closing drops the flock; runs once

    @property
    def held(self) -> bool:
        return self._fd is not None


def claim_cpu(requested: int | None, cpus: Sequence[int], directory: Path | None = None) -> CpuClaim:
    """Claim a CPU of ``cpus`` for a loop (see the module doc)."""
    allowed = sorted(cpus)
    if not allowed:
        raise ParameterError([("--cpu", "this process may run on no CPU at all")])
    if requested is not None:
        if requested not in allowed:
            raise ParameterError(
                [("--cpu", f"{requested}: not one of this process's CPUs ({', '.join(map(str, allowed))})")]
            )
        fd = _try_lock(lock_path(requested, directory))
        if fd is None:
            who = holder(requested, directory)
            raise ParameterError([("--cpu", f"CPU {requested} already runs another target's loop ({who})")])
        return CpuClaim(requested, fd, False, f"cpu {requested} as asked")
    taken: list[int] = []
    for cpu in reversed(allowed):
        fd = _try_lock(lock_path(cpu, directory))
        if fd is not None:
            others = f"; other targets' loops run on {', '.join(map(str, sorted(taken)))}" if taken else ""
            return CpuClaim(cpu, fd, False, f"cpu {cpu}, the last free one{others}")
        taken.append(cpu)
    cpu = allowed[-1]
    return CpuClaim(
        cpu,
        None,
        True,
        f"cpu {cpu} SHARED: every CPU ({', '.join(map(str, allowed))}) already runs a target's loop; "
        "expect missed ticks (give each target its own CPU)",
    )
