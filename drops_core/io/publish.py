"""Safe publishing: the one way drops writes a file outside the artifact store (``outputs/``, ``--out``, run.log,
bench and batch results).

* **No link is followed** below the folder published into (``base``): every folder on the way is opened with
  ``O_NOFOLLOW`` relative to its parent's descriptor and the file is created with ``O_EXCL | O_NOFOLLOW``; a symbolic
  link where a folder or the file should be is refused with one line naming it (drops never writes through a link).
  ``base`` itself may be a link (e.g. ``outputs/`` on another disk).
* **Atomic:** the content goes to a temporary name in the destination folder and is renamed over the file, so a
  failed or interrupted write leaves the previous file (or none), never a truncated one.
* **Checked:** the free space is compared with the size before writing; a full disk, a read-only folder or a
  permission error is a :class:`~drops_core.errors.DiskWriteError` naming the final file and the fix.
* **No stale file:** a writer that deliberately leaves out a file it publishes other times (skipped for size, turned
  off) records it with :func:`mark_withdrawn` in the folder it writes (an artifact, a staging folder); publishing that
  folder removes the destination's earlier copy (:func:`withdraw_stale`, :func:`withdraw`: no link followed, only a
  regular file removed) and logs why, so no file from an earlier run looks current. A published *folder* (e.g.
  ``frames/``) is the writer's whole set: after it is published the destination folder holds its files and no
  others (:func:`prune_tree`), and a folder recorded as left out loses every file of an earlier run.
"""

from __future__ import annotations

import contextlib
import errno
import json
import logging
import os
import shutil
import stat
import time
from collections.abc import Iterator
from pathlib import Path

from drops_core.errors import DiskWriteError, InputError
from drops_core.io.checked import free_space, newest_file, os_write_error

log = logging.getLogger("drops")

WHERE = "DROPS_OUTPUTS (or --out)"  # what a user points elsewhere when the destination cannot be written


class LinkRefused(InputError):
    """A symbolic link (or a non-folder) stands where drops would write."""


def _relative(dst: Path, base: Path) -> list[str]:
    rel = Path(os.path.abspath(dst)).relative_to(os.path.abspath(base))  # ValueError: dst outside base
    parts = list(rel.parts)
    if not parts or any(p in ("", ".", "..") for p in parts):
        raise InputError(f"refusing to write {dst}: it is not a file inside {base}")
    return parts


def _open_base(base: Path, where: str) -> int:
    try:
        Path(base).mkdir(parents=True, exist_ok=True)
        return os.open(base, os.O_RDONLY | os.O_DIRECTORY)
    except OSError as e:
        raise os_write_error(base, e, where) from e


def _open_subdir(parent_fd: int, name: str, shown: Path, where: str) -> int:
    """The folder ``name`` under ``parent_fd`` (created if absent), opened without following a link."""
    try:
        os.mkdir(name, 0o777, dir_fd=parent_fd)
    except FileExistsError:
        pass
    except OSError as e:
        raise os_write_error(shown, e, where) from e
    try:
        return os.open(name, os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW, dir_fd=parent_fd)
    except OSError as e:
        if e.errno in (errno.ELOOP, errno.ENOTDIR):
            raise _refuse(shown, parent_fd, name) from None
        raise os_write_error(shown, e, where) from e


def _refuse(shown: Path, parent_fd: int, name: str) -> LinkRefused:
    try:
        target = os.readlink(name, dir_fd=parent_fd)
        what = f"is a symbolic link (to {target})"
    except OSError:
        what = "is not a folder"
    return LinkRefused(f"{shown} {what}: drops does not write through links; remove it and re-run")


@contextlib.contextmanager
def _dest_dir(dst: Path, base: Path, where: str) -> Iterator[tuple[int, str]]:
    """(descriptor of dst's folder, dst's name), every folder below ``base`` checked not to be a link."""
    parts = _relative(dst, base)
    fd = _open_base(base, where)
    try:
        shown = Path(base)
        for name in parts[:-1]:
            shown = shown / name
            sub = _open_subdir(fd, name, shown, where)
            os.close(fd)
            fd = sub
        yield fd, parts[-1]
    finally:
        os.close(fd)


def _check_target(dir_fd: int, name: str, dst: Path):
    try:
        st = os.lstat(name, dir_fd=dir_fd)
    except FileNotFoundError:
        return
    if stat.S_ISLNK(st.st_mode) or not stat.S_ISREG(st.st_mode):
        raise (
            _refuse(dst, dir_fd, name)
            if stat.S_ISLNK(st.st_mode)
            else LinkRefused(f"{dst} exists and is not a regular file: remove it and re-run")
        )


def _check_space(dir_fd: int, dst: Path, size: int):
    if size <= 0:
        return
    try:
        vfs = os.fstatvfs(dir_fd)
    except OSError:
        return
    if vfs.f_bavail * vfs.f_frsize < size:
        raise DiskWriteError(
            f"cannot write {dst}: it needs {size / 1e6:.1f} MB and the disk has {free_space(dst)}; free some space"
        )


@contextlib.contextmanager
def publishing(dst, base, size: int = 0, where: str = WHERE) -> Iterator[Path]:
    """Yields a fresh temporary path beside ``dst`` (inside ``base``) to write; on success it is renamed over
    ``dst``. ``size``: the bytes about to be written (checked against the free space first). Any failure removes
    the temporary file and raises one line naming ``dst``."""
    dst, base = Path(dst), Path(base)
    with _dest_dir(dst, base, where) as (dir_fd, name):
        _check_target(dir_fd, name, dst)
        _check_space(dir_fd, dst, size)
        tmp = f".{name}.{os.getpid()}-{time.time_ns()}.part"
        try:
            os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o644, dir_fd=dir_fd))
        except OSError as e:
            raise os_write_error(dst, e, where) from e
        shown = Path(f"/proc/self/fd/{dir_fd}/{tmp}") if os.path.isdir("/proc/self/fd") else dst.parent / tmp
        try:
            yield shown
            _check_target(dir_fd, name, dst)  # a link planted meanwhile is refused, not replaced silently
            os.replace(tmp, name, src_dir_fd=dir_fd, dst_dir_fd=dir_fd)
        except OSError as e:
            _unlink(tmp, dir_fd)
            raise os_write_error(dst, e, where) from e
        except DiskWriteError as e:
            _unlink(tmp, dir_fd)
            raise DiskWriteError(str(e).replace(str(shown), str(dst))) from e
        except BaseException:
            _unlink(tmp, dir_fd)
            raise


def _unlink(name: str, dir_fd: int):
    with contextlib.suppress(OSError):
        os.unlink(name, dir_fd=dir_fd)


def publish_file(src, dst, base, where: str = WHERE, move: bool = False) -> Path:
    """Copy the regular file ``src`` to ``dst`` (inside ``base``) safely (see the module docstring); ``move``
    renames it instead where both are on one file system (a staged file: no second copy on a nearly full disk)."""
    src = Path(src)
    size = 0 if move else src.stat().st_size
    with publishing(dst, base, size=size, where=where) as tmp:
        if move:
            try:
                os.replace(src, tmp)
                return Path(dst)
            except OSError as e:
                if e.errno != errno.EXDEV:
                    raise
        shutil.copyfile(src, tmp)
        shutil.copystat(src, tmp)
    return Path(dst)


def publish_text(dst, text: str, base, where: str = WHERE) -> Path:
    """Write ``text`` (UTF-8) to ``dst`` (inside ``base``) safely."""
    data = text.encode("utf-8")
    with publishing(dst, base, size=len(data), where=where) as tmp:
        Path(tmp).write_bytes(data)
    return Path(dst)


def publish_tree(src_dir, dst_dir, base, where: str = WHERE, move: bool = False) -> list[Path]:
    """Publish every regular file under ``src_dir`` to the same relative path under ``dst_dir`` (links in
    ``src_dir`` are skipped). Returns the published paths."""
    src_dir, dst_dir = Path(src_dir), Path(dst_dir)
    out = []
    for p in sorted(src_dir.rglob("*")):
        if p.is_file() and not p.is_symlink():
            out.append(publish_file(p, dst_dir / p.relative_to(src_dir), base, where, move=move))
    return out


STAGING = ".staging-"


@contextlib.contextmanager
def staged(out, base, where: str = WHERE) -> Iterator[Path]:
    """A fresh folder ``out/.staging-<pid>-<time>/`` for a writer that makes many files with many libraries
    (``drops export``); when the block succeeds every file in it is published into ``out`` (moved, one file at a
    time, each atomically). The folder is removed in every case, and a failure names the file under ``out``, not the
    staging folder. Leftovers of processes that died (``kill -9``) are removed first."""
    out = ensure_dir(out, base, where)
    _remove_dead_staging(out)
    stage = out / f"{STAGING}{os.getpid()}-{time.time_ns()}"
    try:
        stage.mkdir()
    except OSError as e:
        raise os_write_error(stage.parent, e, where) from e
    try:
        try:
            yield stage
        except DiskWriteError as e:
            raise DiskWriteError(str(e).replace(f"{stage}/", f"{out}/")) from e
        except OSError as e:
            name = getattr(e, "filename", None) or newest_file(stage) or stage
            raise os_write_error(str(name).replace(f"{stage}/", f"{out}/"), e, where) from e
        gone = withdrawn(stage)
        (stage / WITHDRAWN).unlink(missing_ok=True)
        folders = {p.name: _files_under(p) for p in stage.iterdir() if p.is_dir() and not p.is_symlink()}
        publish_tree(stage, out, base, where, move=True)
        for name, keep in sorted(folders.items()):  # a folder the writer made is its whole set (publish_mirror)
            _prune_logged(out / name, keep, base, where)
        _withdraw_all(gone, out, base, where)
    finally:
        shutil.rmtree(stage, ignore_errors=True)


WITHDRAWN = ".withdrawn.json"  # in a written folder: {file name: why it was left out this time}


def mark_withdrawn(folder, name: str, why: str) -> None:
    """Record in ``folder`` (an artifact, a staging folder) that its file ``name`` (a path relative to it) was
    deliberately left out this time, and ``why``: publishing the folder removes an earlier copy of ``name`` from the
    destination (:func:`withdraw_stale`; :func:`staged` does it itself)."""
    p = Path(folder) / WITHDRAWN
    marks = withdrawn(folder)
    marks[str(name)] = str(why)
    p.write_text(json.dumps(marks, indent=1, sort_keys=True) + "\n")


def withdrawn(folder) -> dict[str, str]:
    """{file name: why} that ``folder`` records as deliberately left out ({} if none)."""
    p = Path(folder) / WITHDRAWN
    if not p.is_file() or p.is_symlink():
        return {}
    try:
        marks = json.loads(p.read_text())
    except (OSError, ValueError):
        return {}
    return {str(k): str(v) for k, v in marks.items()} if isinstance(marks, dict) else {}


def withdraw(dst, base, where: str = WHERE) -> bool:
    """Remove the regular file ``dst`` (inside ``base``) if it is there, following no link on the way; True when a
    file was removed. A link or a folder at ``dst`` is left alone (LinkRefused: drops removes only its own files)."""
    dst = Path(dst)
    with _dest_dir(dst, base, where) as (dir_fd, name):
        try:
            st = os.lstat(name, dir_fd=dir_fd)
        except FileNotFoundError:
            return False
        if not stat.S_ISREG(st.st_mode):
            raise (
                _refuse(dst, dir_fd, name)
                if stat.S_ISLNK(st.st_mode)
                else LinkRefused(f"{dst} exists and is not a regular file: remove it and re-run")
            )
        try:
            os.unlink(name, dir_fd=dir_fd)
        except FileNotFoundError:
            return False
        except OSError as e:
            raise os_write_error(dst, e, where) from e
    return True


def withdraw_stale(src_dir, dst_dir, base, only=None, where: str = WHERE) -> list[Path]:
    """Remove from ``dst_dir`` each file ``src_dir`` records as left out (:func:`mark_withdrawn`; of those in
    ``only`` when given, e.g. a stage's ``publish`` list), one log line each with the reason; returns the paths
    removed."""
    marks = withdrawn(src_dir)
    if only is not None:
        marks = {k: v for k, v in marks.items() if k in set(only)}
    return _withdraw_all(marks, Path(dst_dir), base, where)


def _withdraw_all(marks: dict[str, str], dst_dir: Path, base, where: str) -> list[Path]:
    out = []
    for name, why in sorted(marks.items()):
        dst = Path(dst_dir) / name
        if dst.is_dir() and not dst.is_symlink():  # a folder left out: every file an earlier run published in it
            gone = prune_tree(dst, set(), base, where)
            if gone:
                log.info("removed %d files from %s of an earlier run: this run left it out (%s)", len(gone), dst, why)
            out += gone
        elif withdraw(dst, base, where):
            log.info("removed %s from an earlier run: this run left it out (%s)", dst, why)
            out.append(dst)
    return out


def prune_tree(dst_dir, keep: set[str], base, where: str = WHERE) -> list[Path]:
    """Remove every regular file under ``dst_dir`` (inside ``base``) whose path relative to it is not in ``keep``
    (:func:`withdraw`: no link followed; a link inside is neither followed nor removed); returns the paths removed.
    Folders stay (they may hold a user's files)."""
    dst_dir = Path(dst_dir)
    if not dst_dir.is_dir() or dst_dir.is_symlink():
        return []
    out = []
    for root, dirs, files in os.walk(dst_dir, followlinks=False):
        dirs[:] = sorted(d for d in dirs if not (Path(root) / d).is_symlink())
        for f in sorted(files):
            path = Path(root) / f
            if str(path.relative_to(dst_dir)) in keep or path.is_symlink() or _in_flight(f):
                continue
            if withdraw(path, base, where):
                out.append(path)
    return out


def _in_flight(name: str) -> bool:
    """Whether ``name`` is a write in progress (:func:`publishing`'s temporary ``.<name>.<pid>-<ns>.part``)."""
    return name.startswith(".") and name.endswith(".part")


def publish_mirror(src_dir, dst_dir, base, where: str = WHERE, move: bool = False) -> list[Path]:
    """:func:`publish_tree`, then :func:`prune_tree` of the files ``src_dir`` does not have (one log line when an
    earlier run's files went): ``dst_dir`` holds this folder's files and no others. Returns the published paths."""
    keep = _files_under(Path(src_dir))
    written = publish_tree(src_dir, dst_dir, base, where, move=move)
    _prune_logged(Path(dst_dir), keep, base, where)
    return written


def _files_under(folder: Path) -> set[str]:
    """The paths, relative to ``folder``, of the regular files under it (links left out, as publish_tree does)."""
    return {str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file() and not p.is_symlink()}


def _prune_logged(dst_dir: Path, keep: set[str], base, where: str) -> list[Path]:
    gone = prune_tree(dst_dir, keep, base, where)
    if gone:
        log.info("removed %d files from %s that an earlier run wrote and this one did not", len(gone), dst_dir)
    return gone


def _remove_dead_staging(out: Path):
    for p in out.glob(f"{STAGING}*"):
        pid = p.name[len(STAGING) :].split("-")[0]
        if pid.isdigit() and not _alive(int(pid)) and not p.is_symlink():
            shutil.rmtree(p, ignore_errors=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def open_append(path, base, where: str = WHERE) -> int:
    """A descriptor appending to ``path`` (inside ``base``; created if absent), opened without following a link
    (a log file: appended, not replaced)."""
    path = Path(path)
    with _dest_dir(path, base, where) as (dir_fd, name):
        _check_target(dir_fd, name, path)
        try:
            return os.open(name, os.O_WRONLY | os.O_APPEND | os.O_CREAT | os.O_NOFOLLOW, 0o644, dir_fd=dir_fd)
        except OSError as e:
            if e.errno == errno.ELOOP:
                raise _refuse(path, dir_fd, name) from None
            raise os_write_error(path, e, where) from e


def ensure_dir(path, base, where: str = WHERE) -> Path:
    """Create the folder ``path`` inside ``base`` (and those on the way), refusing a link on the way or at it."""
    path = Path(path)
    if os.path.abspath(path) == os.path.abspath(base):
        os.close(_open_base(Path(base), where))
        return path
    with _dest_dir(path / "_", base, where):
        pass
    return path
