"""OpenEXR read/write through OpenImageIO.

Arrays are ``[H, W]`` or ``[H, W, C]`` float32 (or float16 when ``half=True``). Channel names are stored when
given (e.g. ``("X", "Y", "Z")`` for a position grid) and come back from :func:`read_exr_channels`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from drops_core.errors import InputError
from drops_core.io.checked import checked_write, require


def _oiio():
    try:
        import OpenImageIO as oiio
    except ImportError as e:  # pragma: no cover - dependency is pinned
        raise InputError("OpenImageIO is not installed: run `make setup` (pip package 'OpenImageIO')") from e
    return oiio


def write_exr(path, array, channels=None, half=False) -> Path:
    """Write ``array`` ([H, W] or [H, W, C]) to an EXR file, lossless (ZIP), with no timestamp (identical arrays
    give identical bytes). A failed or short write raises DiskWriteError (partial file removed). Returns the path."""
    oiio = _oiio()
    path = Path(path)
    arr = np.asarray(array)
    if arr.ndim == 2:
        arr = arr[:, :, None]
    if arr.ndim != 3:
        raise ValueError(f"write_exr expects [H,W] or [H,W,C], got shape {arr.shape}")
    h, w, c = arr.shape
    arr = np.ascontiguousarray(arr.astype(np.float16 if half else np.float32))
    spec = oiio.ImageSpec(w, h, c, "half" if half else "float")
    if channels is None and c > 4:
        channels = tuple(f"c{i:03d}" for i in range(c))
    if channels is not None:
        if len(channels) != c or len(set(channels)) != c:
            raise ValueError(f"need {c} distinct channel names, got {channels}")
        spec.channelnames = tuple(channels)
        # EXR stores channels sorted by name; remember the intended order so reading restores it.
        spec.attribute("drops:channels", ",".join(channels))
    spec.attribute("compression", "zip")
    spec.attribute("DateTime", "")  # OpenImageIO stamps the time otherwise: same content must give the same bytes
    path.parent.mkdir(parents=True, exist_ok=True)
    out = oiio.ImageOutput.create(str(path))
    if out is None or not out.open(str(path), spec):
        raise InputError(f"cannot write EXR {path}: {oiio.geterror()}")
    with checked_write(path):
        ok = out.write_image(arr)
        closed = out.close()  # the bytes reach the disk here: a full disk shows up as a failed close
        require(ok and closed, path, f"writing the EXR ({oiio.geterror() or 'no detail'})")
    return path


def read_exr_channels(path) -> tuple[np.ndarray, tuple[str, ...]]:
    """Read an EXR as float32 ``[H, W, C]`` with its channel names."""
    oiio = _oiio()
    path = Path(path)
    if not path.is_file():
        raise InputError(f"EXR file not found: {path}")
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise InputError(f"cannot read EXR {path}: {oiio.geterror()} (expected a float32/half OpenEXR file)")
    try:
        spec = inp.spec()
        data = inp.read_image(0, 0, 0, spec.nchannels, "float")
        names = tuple(spec.channelnames)
        order = spec.getattribute("drops:channels")
    finally:
        inp.close()
    if data is None:
        raise InputError(f"cannot decode EXR {path}")
    data = np.asarray(data, dtype=np.float32).reshape(spec.height, spec.width, spec.nchannels)
    if order:
        wanted = tuple(order.split(","))
        if sorted(wanted) == sorted(names):
            idx = [names.index(n) for n in wanted]
            data, names = np.ascontiguousarray(data[:, :, idx]), wanted
    return data, names


def read_exr(path) -> np.ndarray:
    """Read an EXR as float32: ``[H, W]`` for one channel, else ``[H, W, C]``."""
    data, _ = read_exr_channels(path)
    return data[:, :, 0] if data.shape[2] == 1 else data
