"""One team per ROS domain on a host: a lock that the simulator and each robot's agent take before they join DDS.

The simulator refuses to start when other writers are on its team's topics, but that check watches DDS discovery,
which takes time: two teams started at the same instant on one domain both passed it and cross-talked (2 of 8
trials in the second review). A lock has no such window. Before creating its node, the simulator takes the lock
``sim`` of its ``ROS_DOMAIN_ID`` and each agent the lock ``agent-<agent_id>``: an exclusive ``flock`` on a file in
``$STSR_LOCK_DIR`` (default ``/tmp/stsr-ros-locks``, shared by every user of the host, sticky like ``/tmp``), held
until the process exits (the kernel releases it also on ``kill -9``, so a respawn takes it again at once). A second
simulator, or a second robot of the same name, on that domain refuses to start with a :class:`DomainBusyError`
naming the domain, the lock and the holder's pid; of two started at once exactly one gets it.

The lock covers one host. Teams on different hosts that share a domain (discovery beyond ``LOCALHOST``) are still
told apart only by the simulator's DDS check; a process that joins the domain without taking the lock (a rogue
writer) is not stopped by it: access control on the topics needs SROS2 (docs/DEPLOYMENT.md).
"""

from __future__ import annotations

import fcntl
import os
import re
from pathlib import Path
from typing import IO

from stsr_ros.errors import StsrRosError

__all__ = ["DEFAULT_LOCK_DIR", "DomainBusyError", "DomainLock", "hold_domain_lock", "lock_dir"]

DEFAULT_LOCK_DIR = Path("/tmp/stsr-ros-locks")  # one place every user of the host sees (made sticky, as /tmp)


class DomainBusyError(StsrRosError):
    """Another process of this host holds the lock (another team's simulator, or a robot of the same name)."""


def lock_dir() -> Path:
    """Where the lock files are: ``$STSR_LOCK_DIR``, else ``/tmp/stsr-ros-locks``."""
    return Path(os.environ.get("STSR_LOCK_DIR") or DEFAULT_LOCK_DIR)


class DomainLock:
    """A held lock; it stays held while this object (and its file) lives, or until :meth:`release`."""

    def __init__(self, path: Path, stream: IO[str]) -> None:
        self.path = path
        self._stream: IO[str] | None = stream

    def release(self) -> None:
        if self._stream is not None:
            fcntl.flock(self._stream, fcntl.LOCK_UN)
            self._stream.close()
            self._stream = None


def _domain() -> str:
    domain = os.environ.get("ROS_DOMAIN_ID", "").strip() or "0"
    return domain if domain.isdigit() else "0"


def hold_domain_lock(role: str) -> DomainLock:
    """Take the lock ``role`` (``sim``, ``agent-zealot_0``) of this process's ``ROS_DOMAIN_ID``, or raise
    :class:`DomainBusyError` at once (never waits) when another process holds it."""
    safe_role = re.sub(r"[^A-Za-z0-9_.-]", "_", role)[:200]
    directory = lock_dir()
    domain = _domain()
    path = directory / f"domain-{domain}-{safe_role}.lock"
    mode = "r+"
    try:
        if not directory.is_dir():
            directory.mkdir(parents=True, exist_ok=True)
            if directory == DEFAULT_LOCK_DIR:
                os.chmod(directory, 0o1777)  # every user's teams lock here; nobody removes another's files
        descriptor = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except PermissionError:
        descriptor = os.open(path, os.O_RDONLY)  # another user's lock file: a read-only descriptor can flock it
        mode = "r"
    except OSError as error:
        raise DomainBusyError(
            f"cannot open the domain lock {str(path)!r} ({type(error).__name__}: {error}); set STSR_LOCK_DIR to a "
            "directory every team on this host can write"
        ) from error
    stream = os.fdopen(descriptor, mode)
    try:
        fcntl.flock(stream, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = _holder(path)
        stream.close()
        raise DomainBusyError(
            f"ROS_DOMAIN_ID={domain}: {role!r} is already held on this host{holder} (lock {str(path)!r}): another "
            "team runs on this domain. Give each team its own ROS_DOMAIN_ID, or stop the other one first"
        ) from None
    if stream.writable():
        stream.seek(0)
        stream.truncate()
        stream.write(f"{os.getpid()}\n")
        stream.flush()
    return DomainLock(path, stream)


def _holder(path: Path) -> str:
    try:
        pid = path.read_text().strip()
    except OSError:
        return ""
    return f" by pid {pid}" if pid.isdigit() else ""
