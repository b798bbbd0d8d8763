"""Headless Chromium (Debian's ``chromium`` + ``chromium-driver``, software WebGL through SwiftShader) driven by
Selenium, for the viewer's end-to-end test (tests/viewer/test_viewer_browser.py) and ``bench/viewer.py``.
``ensure_browser`` installs what is missing (apt-get, pip) when allowed, else says why it cannot."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time

CHROMIUM = ("chromium", "chromium-browser")
SELENIUM = "selenium==4.51.0"  # pinned in requirements.txt


def _which_chromium():
    for name in CHROMIUM:
        if shutil.which(name):
            return shutil.which(name)
    return None


def _run(cmd, timeout):
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout).returncode == 0


def ensure_browser(install: bool = True) -> str | None:
    """None when Chromium, chromedriver and Selenium are usable (installing them first if ``install`` and
    possible: apt-get needs root), else the reason they are not."""
    if install and (_which_chromium() is None or shutil.which("chromedriver") is None):
        if os.geteuid() != 0 or shutil.which("apt-get") is None:
            return "chromium / chromedriver not installed and no root apt-get to install them"
        env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
        subprocess.run(["apt-get", "update", "-qq"], capture_output=True, timeout=600, env=env)
        r = subprocess.run(
            ["apt-get", "install", "-y", "-qq", "-o", "DPkg::Lock::Timeout=600", "chromium", "chromium-driver"],
            capture_output=True,
            text=True,
            timeout=1200,
            env=env,
        )
        if r.returncode != 0:
            return f"apt-get install chromium chromium-driver failed: {r.stderr.strip()[-300:]}"
    if _which_chromium() is None or shutil.which("chromedriver") is None:
        return "chromium / chromedriver not found (apt-get install chromium chromium-driver)"
    try:
        import selenium  # noqa: F401
    except ImportError:
        if not install or not _run([sys.executable, "-m", "pip", "install", "-q", SELENIUM], 600):
            return f"selenium not importable (pip install '{SELENIUM}')"
    return None


def start_driver(width: int = 1280, height: int = 800):
    """A headless Chromium WebDriver with software WebGL (SwiftShader via ANGLE)."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = _which_chromium()
    for a in (
        "--headless=new",
        "--no-sandbox",
        "--disable-dev-shm-usage",
        "--use-angle=swiftshader",
        "--enable-unsafe-swiftshader",
        "--ignore-gpu-blocklist",
        f"--window-size={width},{height}",
        "--hide-scrollbars",
    ):
        opts.add_argument(a)
    return webdriver.Chrome(service=Service(shutil.which("chromedriver")), options=opts)


# -- where the object is in the page, and how much of it shows ----------------------------------------------------
def object_mask(points, eye, target, fov_deg: float, width: int, height: int, grow: int = 2):
    """[H, W] bool: the pixels within ``grow`` px of the projections of ``points`` [N, 3] in the browser's start
    view (a pinhole at ``eye`` looking at ``target``, z up, vertical field of view ``fov_deg``)."""
    import numpy as np

    from drops_core.cameras import intrinsics_matrix, look_at, project

    f = (height / 2) / np.tan(np.radians(fov_deg) / 2)
    K = intrinsics_matrix(f, f, width / 2 - 0.5, height / 2 - 0.5)
    uv, z = project(np.asarray(points, np.float64), K, look_at(eye, target))
    uv = np.round(uv[z > 0]).astype(int)
    mask = np.zeros((height, width), bool)
    ok = (uv[:, 0] >= 0) & (uv[:, 0] < width) & (uv[:, 1] >= 0) & (uv[:, 1] < height)
    mask[uv[ok, 1], uv[ok, 0]] = True
    for _ in range(grow):  # 4-neighbour dilation
        m = mask.copy()
        m[1:] |= mask[:-1]
        m[:-1] |= mask[1:]
        m[:, 1:] |= mask[:, :-1]
        m[:, :-1] |= mask[:, 1:]  # noqa: E702
        mask = m
    return mask


def foreground_share(png: bytes, mask, background=(255, 255, 255), tol: int = 24) -> float:
    """Share of the ``mask`` pixels of a screenshot (PNG bytes) that differ from ``background`` by more than
    ``tol`` in some channel."""
    import cv2
    import numpy as np

    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1]
    if img.shape[:2] != mask.shape:
        img = cv2.resize(img, (mask.shape[1], mask.shape[0]), interpolation=cv2.INTER_AREA)
    fg = (np.abs(img.astype(int) - np.asarray(background)) > tol).any(-1)
    return float(fg[mask].mean()) if mask.any() else 0.0


def wait_for_object(driver, mask, min_share: float, timeout: float) -> tuple[float | None, float, bytes]:
    """Screenshot until the object covers ``min_share`` of its mask: (seconds until then or None, last share,
    last screenshot PNG). Time counts from this call (call it right after ``driver.get``)."""
    t0 = time.perf_counter()
    while True:
        png = driver.get_screenshot_as_png()
        share = foreground_share(png, mask)
        if share >= min_share:
            return time.perf_counter() - t0, share, png
        if time.perf_counter() - t0 > timeout:
            return None, share, png
        time.sleep(0.05)


def start_view_cli(results, port: int, *extra: str):
    """``drops view RESULTS --port PORT --paused`` as a subprocess, once its URL line is printed (or it exited)."""
    import subprocess

    env = dict(os.environ)
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
    proc = subprocess.Popen(
        [sys.executable, "-m", "drops_core.cli", "view", str(results), "--port", str(port), *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
    )
    line = proc.stdout.readline()
    return proc, line


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
