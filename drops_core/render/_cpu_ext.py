"""Build-on-first-use loader for the C++ CPU rasteriser kernel (``_cpu_kernel.cpp``; the mechanism:
drops_core.native).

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
from pathlib import Path

from drops_core.native import NativeKernel


def _declare(lib: ctypes.CDLL) -> None:
    i64, ptr = ctypes.c_int64, ctypes.c_void_p
    for suf in ("f32", "f64"):
        getattr(lib, f"drops_bin_count_{suf}").argtypes = [i64, i64, ptr, ptr, i64, i64, i64, ptr]
        getattr(lib, f"drops_bin_fill_{suf}").argtypes = [i64, i64, ptr, ptr, ptr, i64, i64, i64, ptr, ptr]
        getattr(lib, f"drops_forward_{suf}").argtypes = [i64] * 6 + [ptr] * 11 + [i64]
        getattr(lib, f"drops_backward_{suf}").argtypes = [i64] * 6 + [ptr] * 18 + [i64]
        for name in ("bin_count", "bin_fill", "forward", "backward"):
            getattr(lib, f"drops_{name}_{suf}").restype = None


KERNEL = NativeKernel(
    "raster",
    Path(__file__).with_name("_cpu_kernel.cpp"),
    stem="drops_raster",
    abi=1,
    declare=_declare,
    disable_env="DROPS_RASTER_NO_CPP",
)


def load() -> ctypes.CDLL | None:
    """Return the loaded kernel library, building it if needed; None if unavailable."""
    return KERNEL.load()


def available() -> bool:
    return KERNEL.available()


def error() -> str | None:
    """Why the kernel is unavailable (None when it loaded or was not tried yet)."""
    return KERNEL.error()
