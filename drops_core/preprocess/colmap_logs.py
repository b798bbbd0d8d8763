"""pycolmap without log files: COLMAP logs through glog, which by default also writes
``.<host>.<user>.log.INFO.<time>.<pid>`` files into the system temp folder on every run. Every drops module imports
pycolmap through :func:`import_pycolmap`, which turns the files off (messages at WARNING and above still reach
stderr as before)."""

from __future__ import annotations

_quiet = False


def import_pycolmap():
    """The pycolmap module, its glog file logging off for every severity (once per process)."""
    global _quiet
    import pycolmap

    if not _quiet:
        log = pycolmap.logging
        for level in (log.INFO, log.WARNING, log.ERROR, log.FATAL):
            log.set_log_destination(level, "")  # glog: an empty base name = no file for this severity
        _quiet = True
    return pycolmap
