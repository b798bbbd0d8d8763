"""Shared fixtures: a tiny valid scene written with the scene-format writer (no renderer needed)."""

from __future__ import annotations

import numpy as np
import pytest

from drops_core.cameras import look_at
from drops_core.io import write_exr, write_png
from drops_core.scene import write_scene


def make_tiny_scene(root, size=16, frames=3, prescan=2, name="tiny"):
    """A valid scene-format v1 folder: ``prescan`` views at frame 0, a ``frames``-frame video, one test view."""
    rng = np.random.default_rng(0)
    rows = []
    f = float(size)
    specs = (
        [("prescan", 0, v) for v in range(prescan)]
        + [("video", t, 0) for t in range(frames)]
        + [("test", t, 0) for t in range(frames)]
    )
    for split, frame, view in specs:
        ang = 0.3 * view + 0.1 * frame + (1.0 if split == "test" else 0.0)
        w2c = look_at([2.0 * np.cos(ang), 2.0 * np.sin(ang), 0.5], [0, 0, 0])
        stem = f"{split}/{frame:04d}_{view:02d}"
        img = rng.integers(0, 255, size=(size, size, 3), dtype=np.uint8)
        mask = np.zeros((size, size), dtype=bool)
        mask[size // 4 : 3 * size // 4, size // 4 : 3 * size // 4] = True
        depth = np.where(mask, 2.0, 0.0).astype(np.float32)
        write_png(root / f"{stem}.png", img)
        write_png(root / f"{stem}_mask.png", mask)
        write_exr(root / f"{stem}_depth.exr", depth)
        rows.append(
            dict(
                split=split,
                frame=frame,
                view=view,
                image=f"{stem}.png",
                mask=f"{stem}_mask.png",
                depth=f"{stem}_depth.exr",
                width=size,
                height=size,
                fx=f,
                fy=f,
                cx=size / 2 - 0.5,
                cy=size / 2 - 0.5,
                w2c=w2c,
            )
        )
    write_scene(root, name=name, fps=10.0, num_frames=frames, background=[1.0, 1.0, 1.0], rows=rows)
    return root


def pytest_configure(config):
    """Under pytest-xdist (``make test``: ``-n auto``), each worker gets its share of the cores as torch threads,
    and so do the ``drops`` processes its tests start (OMP_NUM_THREADS), unless the caller set OMP_NUM_THREADS: N
    workers of two threads each on N cores spin against each other many times slower than one thread each."""
    import os

    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "0") or 0)
    if workers < 2 or "OMP_NUM_THREADS" in os.environ:
        return
    import torch

    share = max(1, (os.cpu_count() or 1) // workers)
    os.environ["OMP_NUM_THREADS"] = str(share)
    torch.set_num_threads(share)


def pytest_collection_modifyitems(config, items):
    """``cuda``-marked tests are skipped on a machine without CUDA (the marker's promise in pyproject.toml)."""
    import torch

    if torch.cuda.is_available():
        return
    skip = pytest.mark.skip(reason="no CUDA device")
    for item in items:
        if item.get_closest_marker("cuda") is not None:
            item.add_marker(skip)


@pytest.fixture(scope="module")
def one_torch_thread():
    """One torch thread for a test module of tiny tensors (intra-op threading only adds overhead there and
    oversubscribes shared CPUs); the previous count is restored afterwards."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture
def tiny_scene(tmp_path):
    return make_tiny_scene(tmp_path / "tiny")
