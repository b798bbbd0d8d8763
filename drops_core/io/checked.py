"""Checked writes: a file drops writes is either complete or an error naming it and the free space left.

Writers whose libraries report failure only by a return value (OpenImageIO's ``close()``, ``cv2.imwrite``) or raise a
bare ``OSError`` (pyarrow, ``write_text``) go through :func:`checked_write`, which turns any failure into a
:class:`~drops_core.errors.DiskWriteError` and removes the partial file, so a truncated file is never cached.
"""

from __future__ import annotations

import contextlib
import errno
import shutil
from pathlib import Path

from drops_core.errors import DiskWriteError


def free_space(path) -> str:
    """Free space on the file system holding ``path`` (or its nearest existing parent), e.g. ``'12.3 MB free'``."""
    p = Path(path).absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    try:
        free = shutil.disk_usage(p).free
    except OSError:
        return "free space unknown"
    for unit in ("B", "kB", "MB", "GB", "TB"):
        if free < 1000 or unit == "TB":
            return f"{free:.0f} {unit} free" if unit == "B" else f"{free:.1f} {unit} free"
        free /= 1000.0
    return ""  # pragma: no cover


def disk_write_error(path, detail: str) -> DiskWriteError:
    return DiskWriteError(
        f"cannot write {path}: {detail} ({free_space(path)} on its file system); nothing was "
        "cached — free some space and re-run"
    )


def is_disk_full(e: BaseException) -> bool:
    return isinstance(e, OSError) and e.errno in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG)


# errno of a write the user's machine refused (not a bug of drops): the CLI prints these as one line
ENVIRONMENT_ERRNOS = (errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS, errno.EACCES, errno.EPERM)


def os_write_error(path, e: OSError, where: str = "the folder") -> DiskWriteError:
    """One line for an ``OSError`` writing ``path``: the file, the reason, the free space when the disk is full and
    the fix (``where``: what to point elsewhere, e.g. ``DROPS_OUTPUTS or --out``)."""
    reason = e.strerror or str(e)
    if is_disk_full(e):
        return DiskWriteError(f"cannot write {path}: {reason} ({free_space(path)} on its file system); free some space")
    if e.errno == errno.EROFS:
        return DiskWriteError(
            f"cannot write {path}: read-only file system; make it writable or point {where} elsewhere"
        )
    if e.errno in (errno.EACCES, errno.EPERM):
        return DiskWriteError(f"cannot write {path}: permission denied; fix its permissions or set {where} elsewhere")
    return DiskWriteError(f"cannot write {path}: {reason}")


def torch_write_failed(e: BaseException) -> bool:
    """torch.save reports a failed write (a full disk) as a RuntimeError from its zip writer (``inline_container.cc``:
    "PytorchStreamWriter failed writing file", "unexpected pos", "iostream error"), not an OSError."""
    msg = str(e)
    return isinstance(e, RuntimeError) and any(
        s in msg for s in ("inline_container.cc", "PytorchStreamWriter failed", "file write failed", "iostream error")
    )


def newest_file(*folders) -> Path | None:
    """The file written last under ``folders`` (the one a write that names no file failed on, e.g. a full disk)."""
    files = [p for d in map(Path, folders) if d.exists() for p in d.rglob("*") if p.is_file() and not p.is_symlink()]
    return max(files, key=lambda p: p.stat().st_mtime_ns, default=None)


def checked_torch_save(obj, path):
    """``torch.save(obj, path)``; a failed write (full disk, read-only folder) raises a :class:`DiskWriteError`
    naming ``path`` and the free space, and the partial file is removed."""
    import torch

    with checked_write(path):
        try:
            torch.save(obj, path)
        except RuntimeError as e:
            if torch_write_failed(e):
                raise OSError(errno.ENOSPC, "write failed (the disk may be full)", str(path)) from e
            raise


@contextlib.contextmanager
def checked_write(path):
    """Around the code writing ``path``: an ``OSError`` (or a :class:`DiskWriteError`) inside removes the partial
    file and raises a :class:`DiskWriteError` naming the file and the free space."""
    path = Path(path)
    try:
        yield path
    except DiskWriteError:
        _remove(path)
        raise
    except OSError as e:
        _remove(path)
        raise disk_write_error(path, e.strerror or str(e)) from e


def _remove(path: Path):
    with contextlib.suppress(OSError):
        path.unlink()


def require(ok: bool, path, what: str):
    """Raise a :class:`DiskWriteError` for ``path`` when a writer returned failure (``ok`` false)."""
    if not ok:
        raise disk_write_error(path, f"{what} failed (a short write: the disk may be full)")
