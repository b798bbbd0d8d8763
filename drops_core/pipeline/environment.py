"""The device a run uses and the numeric environment in every stage's key: what besides code, params and data
changes a stage's numbers (library versions, the device kind, the CPU thread count)."""

from __future__ import annotations


def resolve_device(device: str) -> str:
    if device != "auto":
        return device
    try:
        import torch

        return "cuda" if torch.cuda.is_available() else "cpu"
    except ImportError:  # pragma: no cover
        return "cpu"


# Libraries that compute artifacts besides torch and numpy, by distribution name (the first installed one counts):
# OpenCV (flow, SGBM, GrabCut, PnP), pyarrow (tables), OpenImageIO (EXR), pycolmap (SfM).
COMPUTING_LIBRARIES = {
    "opencv": (
        "opencv-python-headless",
        "opencv-python",
        "opencv-contrib-python-headless",
        "opencv-contrib-python",
    ),
    "pyarrow": ("pyarrow",),
    "openimageio": ("OpenImageIO",),
    "pycolmap": ("pycolmap",),
}


def library_version(dists: tuple[str, ...]) -> str:
    """The installed version of the first of ``dists`` (package metadata; nothing is imported), else "absent"."""
    from importlib import metadata

    for d in dists:
        try:
            return metadata.version(d)
        except metadata.PackageNotFoundError:
            continue
    return "absent"


def numeric_environment(device: str) -> dict:
    """What besides code, params and data changes a stage's numbers: library versions (torch, numpy and
    :data:`COMPUTING_LIBRARIES`), the device kind and, on the CPU (where runs are bit-for-bit deterministic), the
    intra-op thread count."""
    import numpy
    import torch

    env = {"torch": torch.__version__, "numpy": numpy.__version__, "device": device.split(":")[0]}
    env.update({name: library_version(dists) for name, dists in COMPUTING_LIBRARIES.items()})
    if env["device"] == "cpu":
        env["threads"] = torch.get_num_threads()
    elif env["device"] == "cuda" and torch.cuda.is_available():
        env["gpu"] = torch.cuda.get_device_name(torch.device(device))
    return env
