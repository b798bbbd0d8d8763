"""Build-on-first-use loading of drops' small C++ kernels (the CPU rasteriser, the isometry loss).

A kernel is one C++17 source with no torch/pybind dependency: it is compiled with the system C++ compiler
(``$CXX``, else g++ / c++ / clang++) into a shared library and called through :mod:`ctypes` on the ``data_ptr()``
of contiguous CPU tensors (ctypes releases the GIL during the call). The library is cached, keyed by a hash of the
source, the compiler and its flags, under ``$DROPS_CACHE_DIR/<name>`` (default ``$XDG_CACHE_HOME/drops/<name>`` or
``~/.cache/drops/<name>``). Every source exports ``int drops_kernel_abi_version()``; a library whose version is not
the loader's is refused. Each kernel has an environment variable that disables it (its pure-torch path is used).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
import threading
from collections.abc import Callable
from pathlib import Path

FLAGS = (
    "-O3",
    "-std=c++17",
    "-shared",
    "-fPIC",
    "-pthread",
    "-ffp-contract=off",
    "-fno-math-errno",
    "-fvisibility=hidden",
)


def cache_dir(name: str) -> Path:
    """Where the built libraries of kernel ``name`` are kept."""
    root = os.environ.get("DROPS_CACHE_DIR")
    if root:
        return Path(root) / name
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg) if xdg else Path.home() / ".cache"
    return base / "drops" / name


def compiler() -> str | None:
    """The C++ compiler to use, None when there is none."""
    for cand in (os.environ.get("CXX"), "g++", "c++", "clang++"):
        if cand and shutil.which(cand):
            return cand
    return None


class NativeKernel:
    """One C++ kernel: ``load()`` -> the ctypes library (built on first use) or None, with ``error()`` saying why.

    ``name``: the cache folder; ``stem``: the library's file-name prefix; ``abi``: the version its source exports;
    ``declare(lib)`` sets the argument and result types of its functions; ``disable_env``: the variable that turns
    it off."""

    def __init__(
        self, name: str, source: Path, *, stem: str, abi: int, declare: Callable[[ctypes.CDLL], None], disable_env: str
    ):
        self.name, self.source, self.stem, self.abi = name, Path(source), stem, int(abi)
        self.declare, self.disable_env = declare, disable_env
        self._lock = threading.Lock()
        self._lib: ctypes.CDLL | None = None
        self._error: str | None = None

    def _build(self, cxx: str) -> Path:
        src = self.source.read_bytes()
        tag = hashlib.sha256(src + " ".join([cxx, *FLAGS]).encode()).hexdigest()[:16]
        out_dir = cache_dir(self.name)
        out = out_dir / f"{self.stem}_{tag}.so"
        if out.exists():
            return out
        out_dir.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(suffix=".so", dir=out_dir)
        os.close(fd)
        try:
            cmd = [cxx, *FLAGS, str(self.source), "-o", tmp]
            res = subprocess.run(cmd, capture_output=True, text=True)
            if res.returncode != 0:
                raise RuntimeError(f"compiling {self.source.name} failed:\n{' '.join(cmd)}\n{res.stderr[-4000:]}")
            os.replace(tmp, out)  # atomic: concurrent builders race harmlessly
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
        return out

    def load(self) -> ctypes.CDLL | None:
        """The loaded library, building it if needed; None if unavailable (see :meth:`error`)."""
        if self._lib is not None or self._error is not None:
            return self._lib
        with self._lock:
            if self._lib is not None or self._error is not None:
                return self._lib
            if os.environ.get(self.disable_env, "") not in ("", "0"):
                self._error = f"disabled by {self.disable_env}"
                return None
            cxx = compiler()
            if cxx is None:
                self._error = "no C++ compiler found (set $CXX or install g++)"
                return None
            try:
                lib = ctypes.CDLL(str(self._build(cxx)))
                if lib.drops_kernel_abi_version() != self.abi:
                    raise RuntimeError("kernel ABI mismatch")
                self.declare(lib)
                self._lib = lib
            except Exception as exc:  # noqa: BLE001 - reported through error()
                self._error = str(exc)
        return self._lib

    def available(self) -> bool:
        return self.load() is not None

    def error(self) -> str | None:
        """Why the kernel is unavailable (None when it loaded or was not tried yet)."""
        return self._error
