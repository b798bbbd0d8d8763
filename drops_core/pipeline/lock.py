"""Advisory file locks for the artifact store (``fcntl.flock``; released by the kernel when the holder dies).

* :class:`SceneLock` — one per scene folder of a store (``<store>/<scene>/.lock``), held by a run for its whole
  length, so two runs on one scene are serialised (``wait=True``) or the second is refused with a message naming
  the holder; ``drops gc`` skips a scene whose lock is held.
* :func:`short_lock` — a brief exclusive lock around the read-modify-write of a stage's bookkeeping files
  (``refs.json``, ``last.json``) and the rename of a committed artifact, so concurrent commits never interleave.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import time
from pathlib import Path

from drops_core.errors import DropsError


class StoreBusyError(DropsError):
    """Another live process holds the lock of the scene this run needs."""


def _holder(path: Path) -> dict:
    try:
        return json.loads(path.read_text() or "{}")
    except (OSError, ValueError):
        return {}


def describe_holder(info: dict) -> str:
    """``since <time> (pid <pid>)`` for a holder record (what the busy message and ``gc`` print)."""
    since = info.get("since")
    when = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(since)) if isinstance(since, (int, float)) else "?"
    return f"since {when} (pid {info.get('pid', '?')})"


class SceneLock:
    """Exclusive lock of ``<store>/<scene>/``. Use as a context manager; ``wait`` blocks until it is free."""

    def __init__(self, scene_dir: Path, what: str = "run"):
        self.scene_dir = Path(scene_dir)
        self.path = self.scene_dir / ".lock"
        self.what = what
        self._fd: int | None = None

    def acquire(self, wait: bool = False, poll_s: float = 0.2) -> SceneLock:
        try:
            self.scene_dir.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
        except OSError as e:  # a read-only or full store: one line naming the file, not a traceback
            from drops_core.io.checked import os_write_error

            raise os_write_error(self.path, e, "DROPS_ARTIFACTS") from e
        announced = False
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                msg = f"another {self.held_by()}"
                if not wait:
                    os.close(fd)
                    raise StoreBusyError(
                        f"{msg}; wait for it to finish, or pass --wait (drops run / drops stage) to queue behind it"
                    ) from None
                if not announced:
                    import logging

                    logging.getLogger("drops").info("%s; waiting (--wait)", msg)
                    announced = True
                time.sleep(poll_s)
        os.ftruncate(fd, 0)
        os.write(fd, json.dumps({"pid": os.getpid(), "since": time.time(), "what": self.what}).encode())
        self._fd = fd
        return self

    def held_by(self) -> str:
        """``run holds <scene dir> since T (pid P)`` from the holder record."""
        info = _holder(self.path)
        return f"{info.get('what', 'run')} holds {self.scene_dir} {describe_holder(info)}"

    def release(self):
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None

    def __enter__(self):
        return self.acquire() if self._fd is None else self

    def __exit__(self, *exc):
        self.release()


@contextlib.contextmanager
def short_lock(folder: Path, name: str = ".commit.lock"):
    """Block until the exclusive lock file ``folder/name`` is ours; released on exit."""
    folder.mkdir(parents=True, exist_ok=True)
    fd = os.open(folder / name, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)
