"""A lock file per run folder, so that two processes never train the same checkpoint."""

from __future__ import annotations

import os
import socket
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def run_lock(out: Path) -> Iterator[None]:
    """Hold ``<out>/lock`` while a process trains the run, so that a second sweep on the same folder stops with a
    clear error instead of training the same checkpoint twice. A lock left by a dead process on this host is taken
    over, also when a later process (after a reboot, say) has the same PID: on Linux the lock names the process by
    its PID, the boot and its start time. One from another host has to be removed by hand."""
    out.mkdir(parents=True, exist_ok=True)
    pid = os.getpid()
    lock, owner = out / "lock", f"{socket.gethostname()}:{pid}:{_process_identity(pid) or ''}"
    try:
        descriptor = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        host, _, rest = lock.read_text().partition(":")
        owner_pid, _, identity = rest.partition(":")  # locks written before 2026-12-16 hold no identity
        if host != socket.gethostname() or _holds_lock(int(owner_pid or 0), identity):
            raise RuntimeError(
                f"{out} is being trained by {host}:{owner_pid} (see {lock}); wait for it, or delete the lock if that "
                "process is gone."
            ) from None
        lock.unlink()
        descriptor = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    os.write(descriptor, owner.encode())
    os.close(descriptor)
    try:
        yield
    finally:
        lock.unlink(missing_ok=True)


def _process_identity(pid: int) -> str | None:
    """What tells process ``pid`` apart from a later one with the same PID: the boot and its start time (Linux's
    ``/proc``); None where that cannot be read."""
    try:
        boot = Path("/proc/sys/kernel/random/boot_id").read_text().strip()
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return f"{boot}/{stat.rsplit(')', 1)[1].split()[19]}"  # field 22, starttime, counted after the command name


def _holds_lock(pid: int, identity: str) -> bool:
    """Whether the process that wrote a lock with ``pid`` and ``identity`` still runs."""
    if not _process_alive(pid):
        return False
    return not identity or _process_identity(pid) in (None, identity)


def _process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return pid > 0
