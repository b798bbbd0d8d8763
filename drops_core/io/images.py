"""8-bit images (PNG/JPEG) through OpenCV. Arrays are RGB ``[H, W, 3]`` uint8; masks ``[H, W]`` bool."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from drops_core.errors import InputError
from drops_core.io.checked import checked_write, require


def _read_8bit(path, kind: str, expected: str) -> np.ndarray:
    """Decode an 8-bit image file as stored (cv2 channel order); errors name the file and what was expected."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{kind} not found: {path}")
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise InputError(f"cannot decode {kind} {path} (expected {expected})")
    if img.dtype != np.uint8:
        raise InputError(f"{kind} {path} is {img.dtype}, expected 8-bit")
    return img


def read_image(path) -> np.ndarray:
    """Read an 8-bit RGB image as ``[H, W, 3]`` uint8 (grey images are expanded, alpha dropped)."""
    img = _read_8bit(path, "image", "an 8-bit RGB PNG or JPEG")
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    elif img.shape[2] == 4:
        img = img[:, :, :3]
    return np.ascontiguousarray(img[:, :, ::-1])


def read_mask(path) -> np.ndarray:
    """Read an 8-bit mask PNG as ``[H, W]`` bool (value > 127 = object)."""
    m = _read_8bit(path, "mask", "an 8-bit PNG, >127 = object")
    if m.ndim == 3:
        m = m[:, :, 0]
    return m > 127


def write_png(path, image) -> Path:
    """Write ``[H, W]`` / ``[H, W, 3]`` / ``[H, W, 4]`` (RGB[A]) uint8, bool or float in [0, 1] as PNG (a failed
    write raises DiskWriteError and leaves no partial file)."""
    path = Path(path)
    arr = np.asarray(image)
    if arr.dtype == bool:
        arr = arr.astype(np.uint8) * 255
    elif arr.dtype != np.uint8:
        arr = (np.clip(arr, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    if arr.ndim == 3 and arr.shape[2] == 3:
        arr = arr[:, :, ::-1]
    elif arr.ndim == 3 and arr.shape[2] == 4:
        arr = arr[:, :, [2, 1, 0, 3]]
    path.parent.mkdir(parents=True, exist_ok=True)
    with checked_write(path):
        require(cv2.imwrite(str(path), np.ascontiguousarray(arr)), path, "writing the PNG")
    return path
