"""The files cameras.parquet names: images and masks checked without decoding their pixels (PNG/JPEG signature and
intact end marker, then OpenImageIO reads the header: size, bit depth, channels); depth EXRs decoded in full because
their values are checked (float, finite, >= 0)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from drops_core import bounds

_SIGNATURES = {"PNG": b"\x89PNG\r\n\x1a\n", "JPEG": b"\xff\xd8"}  # how each file starts
_TAIL_BYTES = 32  # how much of a file's end is searched for its end marker


def _image_header(path: Path):
    """(width, height, bit depth, channels) of a PNG/JPEG without decoding its pixels: the file's first bytes say
    which of the two it is, its last bytes must hold the format's end marker (else it is truncated), and
    OpenImageIO reads the header. Raises ValueError naming what is wrong."""
    import OpenImageIO as oiio

    with open(path, "rb") as f:
        head = f.read(8)
        f.seek(0, 2)
        f.seek(max(0, f.tell() - _TAIL_BYTES))
        tail = f.read()
    kind = next((name for name, signature in _SIGNATURES.items() if head.startswith(signature)), None)
    if kind is None:
        raise ValueError("not a PNG or JPEG file")
    if kind == "PNG" and not tail.endswith(b"IEND\xaeB`\x82"):  # the IEND chunk and its CRC
        raise ValueError("truncated PNG (no IEND chunk at the end)")
    if kind == "JPEG" and b"\xff\xd9" not in tail:  # end-of-image, possibly followed by padding
        raise ValueError("truncated JPEG (no end-of-image marker)")
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        reason = " ".join(oiio.geterror().split())  # (one line: a problem is one line)
        raise ValueError(f"corrupt {kind} ({reason})")
    try:
        spec = inp.spec()
    finally:
        inp.close()
    return spec.width, spec.height, spec.format.size() * 8, spec.nchannels


def image_problems(path: Path, width, height, mask: bool) -> list[str]:
    """Problems of an image (or, with ``mask``, a mask) file: not a PNG/JPEG or truncated, not 8-bit, or a size
    other than the row's ``width`` × ``height``."""
    what = "8-bit PNG mask (>127 = object)" if mask else "8-bit RGB PNG/JPEG"
    try:
        w, h, depth, channels = _image_header(path)
    except (OSError, ValueError) as e:
        return [f"cannot be decoded as an {what}: {e}"]
    out = []
    if depth != 8:
        out.append(f"has {depth}-bit channels, expected an {what}")
    if channels not in (1, 2, 3, 4):
        out.append(f"has an unsupported colour type, expected an {what}")
    if width is not None and height is not None and (w, h) != (width, height):
        out.append(f"is {w}×{h} pixels but the row says width={width}, height={height}")
    return out


def depth_problems(path: Path, width, height) -> list[str]:
    """Problems of a depth file: not a one-channel float OpenEXR of the row's size, or values that are not
    finite or negative (the pixels are decoded, after the size check)."""
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        return [f"cannot be decoded as a float32 EXR ({oiio.geterror()})"]
    try:
        spec = inp.spec()
        fmt = str(spec.format)
        file_format = inp.format_name()
        if (spec.width, spec.height) != (width, height):  # checked before decoding: a header may claim any size
            return [f"is {spec.width}×{spec.height} pixels but the row says width={width}, height={height}"]
        data = inp.read_image(0, 0, 0, 1, "float")
    finally:
        inp.close()
    out = []
    if file_format != "openexr":
        out.append(f"is a {file_format} file, expected a float32 OpenEXR")
    if fmt not in ("float", "half"):
        out.append(f"has pixel type {fmt}, expected float32")
    if spec.nchannels != 1:
        out.append(f"has {spec.nchannels} channels, expected 1 (metric z)")
    if data is None:
        out.append("pixel data cannot be decoded")
        return out
    d = np.asarray(data, dtype=np.float32)
    bad = ~np.isfinite(d)
    if bad.any():
        out.append(f"has {int(bad.sum())} non-finite values (NaN/inf); use 0 for invalid pixels")
    neg = np.sum(d[~bad] < 0)
    if neg:
        out.append(f"has {int(neg)} negative values; depth is metric z >= 0 (0 = invalid)")
    far = np.sum(d[~bad] > bounds.MAX_COORDINATE)
    if far:
        out.append(f"has {int(far)} values beyond {bounds.MAX_COORDINATE:g} (metres); use 0 for invalid pixels")
    return out
