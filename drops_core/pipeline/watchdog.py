"""An interrupted drops process always ends, so it never keeps its scene lock.

Ctrl-C (SIGINT) normally unwinds the command: the running stage leaves nothing cached and the lock is released.
But an interrupt can land where the unwinding cannot finish, e.g. inside the at-fork handling of a library that
forks while another thread (viser's) waits on a lock the interrupted thread holds: the process then hangs forever
and holds the lock (the lock is an ``flock``, so it only dies with its holder). The watchdog makes the process
that holder: the interpreter's C-level signal handler writes the signal's number to a pipe
(``signal.set_wakeup_fd``, even while the main thread is stuck), a daemon thread blocked on that pipe wakes up, and
if the process is still alive ``grace_s`` later it says so on stderr and ends it with ``os._exit(130)``. The
thread takes no lock and logs nothing (it only reads, sleeps, writes to fd 2 and exits)."""

from __future__ import annotations

import os
import signal
import threading
import time

GRACE_S = 10.0  # how long an interrupted command may take to unwind before it is ended
EXIT_CODE = 130


def install(grace_s: float = GRACE_S) -> bool:
    """Arm the watchdog for this process (the main thread only; once). Returns whether it was armed."""
    if threading.current_thread() is not threading.main_thread() or getattr(install, "_armed", False):
        return False
    r, w = os.pipe()
    os.set_blocking(w, False)
    signal.set_wakeup_fd(w, warn_on_full_buffer=False)
    threading.Thread(target=_watch, args=(r, grace_s), daemon=True, name="drops-interrupt-watchdog").start()
    install._armed = True
    return True


def _watch(fd: int, grace_s: float):
    while True:
        b = os.read(fd, 1)
        if not b or b[0] == signal.SIGINT:
            break
    time.sleep(grace_s)
    os.write(
        2,
        f"drops: interrupted {grace_s:g} s ago and still not finished (a stuck library thread): exiting now\n".encode(),
    )
    os._exit(EXIT_CODE)
