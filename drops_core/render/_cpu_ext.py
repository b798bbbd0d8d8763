"""Build-on-first-use loader for the C++ CPU rasteriser kernel (``_cpu_kernel.cpp``).

The kernel has no torch/pybind dependency: it is compiled with the system C++ compiler
(``$CXX`` or ``g++``) into a shared library and called through :mod:`ctypes` on the
``data_ptr()`` of contiguous CPU tensors (ctypes releases the GIL during the call).
The library is cached, keyed by a hash of the source and compiler flags, under
``$DROPS_CACHE_DIR/raster`` (default ``$XDG_CACHE_HOME/drops/raster`` or
``~/.cache/drops/raster``).  Set ``DROPS_RASTER_NO_CPP=1`` to disable the kernel
(the pure-torch path is used instead).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
import threading
from pathlib import Path

_SRC = Path(__file__).with_name("_cpu_kernel.cpp")
_FLAGS = [
    "-O3",
    "-std=c++17",
    "-shared",
    "-fPIC",
    "-pthread",
    "-ffp-contract=off",
    "-fno-math-errno",
    "-fvisibility=hidden",
]
_ABI = 1

_lock = threading.Lock()
_lib: ctypes.CDLL | None = None
_error: str | None = None


def _cache_dir() -> Path:
    root = os.environ.get("DROPS_CACHE_DIR")
    if root:
        return Path(root) / "raster"
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg) if xdg else Path.home() / ".cache"
    return base / "drops" / "raster"


def _compiler() -> str | None:
    for cand in (os.environ.get("CXX"), "g++", "c++", "clang++"):
        if cand and shutil.which(cand):
            return cand
    return None


def _build(cxx: str) -> Path:
    src = _SRC.read_bytes()
    tag = hashlib.sha256(src + " ".join([cxx, *_FLAGS]).encode()).hexdigest()[:16]
    out_dir = _cache_dir()
    out = out_dir / f"drops_raster_{tag}.so"
    if out.exists():
        return out
    out_dir.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=".so", dir=out_dir)
    os.close(fd)
    try:
        cmd = [cxx, *_FLAGS, str(_SRC), "-o", tmp]
        res = subprocess.run(cmd, capture_output=True, text=True)
        if res.returncode != 0:
            raise RuntimeError(f"compiling {_SRC.name} failed:\n{' '.join(cmd)}\n{res.stderr[-4000:]}")
        os.replace(tmp, out)  # atomic: concurrent builders race harmlessly
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return out


def _declare(lib: ctypes.CDLL) -> None:
    i64, ptr = ctypes.c_int64, ctypes.c_void_p
    for suf in ("f32", "f64"):
        getattr(lib, f"drops_bin_count_{suf}").argtypes = [i64, i64, ptr, ptr, i64, i64, i64, ptr]
        getattr(lib, f"drops_bin_fill_{suf}").argtypes = [i64, i64, ptr, ptr, ptr, i64, i64, i64, ptr, ptr]
        getattr(lib, f"drops_forward_{suf}").argtypes = [i64] * 6 + [ptr] * 11 + [i64]
        getattr(lib, f"drops_backward_{suf}").argtypes = [i64] * 6 + [ptr] * 18 + [i64]
        for name in ("bin_count", "bin_fill", "forward", "backward"):
            getattr(lib, f"drops_{name}_{suf}").restype = None


def load() -> ctypes.CDLL | None:
    """Return the loaded kernel library, building it if needed; None if unavailable."""
    global _lib, _error
    if _lib is not None or _error is not None:
        return _lib
    with _lock:
        if _lib is not None or _error is not None:
            return _lib
        if os.environ.get("DROPS_RASTER_NO_CPP", "") not in ("", "0"):
            _error = "disabled by DROPS_RASTER_NO_CPP"
            return None
        cxx = _compiler()
        if cxx is None:
            _error = "no C++ compiler found (set $CXX or install g++)"
            return None
        try:
            lib = ctypes.CDLL(str(_build(cxx)))
            if lib.drops_kernel_abi_version() != _ABI:
                raise RuntimeError("kernel ABI mismatch")
            _declare(lib)
            _lib = lib
        except Exception as exc:  # noqa: BLE001 - reported through error()
            _error = str(exc)
    return _lib


def available() -> bool:
    return load() is not None


def error() -> str | None:
    """Why the kernel is unavailable (None when it loaded or was not tried yet)."""
    return _error
