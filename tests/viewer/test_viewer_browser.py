"""End to end in a real browser: `drops view` on a fitted toy result, loaded by headless Chromium (software WebGL),
shows the object where it projects; the offline viewer.html shows it too, opened from disk. Slow (`make
test-browser` or `make test-slow`); installs Chromium / Selenium if it can, else skips saying why."""

from __future__ import annotations

import os
import shutil

import pytest

from drops_core.viewer import browser

pytestmark = pytest.mark.slow
MIN_SHARE = 0.5  # of the pixels where the object's Gaussian centres project (grown by 2 px) must be non-white


@pytest.fixture(scope="module")
def driver():
    why = browser.ensure_browser(install=os.environ.get("DROPS_NO_INSTALL") is None)
    if why:
        pytest.skip(f"no headless browser: {why}")
    try:
        d = browser.start_driver(960, 640)
    except Exception as e:  # a browser that will not start (no sandbox support, missing libraries, ...)
        pytest.skip(f"headless Chromium did not start: {str(e).splitlines()[0]}")
    yield d
    d.quit()


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    from drops_core.export import export_all
    from drops_core.pipeline.config import stage_config
    from drops_core.scene import load_scene
    from tests.helpers.toy_dynamic import make_toy_scene, toy_model

    root = tmp_path_factory.mktemp("browser")
    model = toy_model()
    scene = load_scene(make_toy_scene(root / "scene", model, size=24))
    out = root / "outputs" / "toy"
    export_all(model, scene, out, stage_config("export", orbit_frames=4, num_tracks=20, num_previews=1))
    return out


def _mask(results, size):
    """Where the object's frame-0 Gaussian centres project in the viewer's start view."""
    from drops_core.viewer.data import load_results
    from drops_core.viewer.geometry import scene_extent, start_view
    from drops_core.viewer.scene import START_FOV_DEG

    data = load_results(results)
    eye, target = start_view(data.cameras, *scene_extent(data.model), START_FOV_DEG)
    return browser.object_mask(data.model.means[0].numpy(), eye, target, START_FOV_DEG, *size)


def _save(png: bytes, name: str):
    d = os.environ.get("DROPS_SCREENSHOTS")
    if d:
        os.makedirs(d, exist_ok=True)
        with open(os.path.join(d, name), "wb") as f:
            f.write(png)


def test_drops_view_shows_the_object(driver, results):
    port = browser.free_port()
    proc, line = browser.start_view_cli(results, port, "--paused")
    try:
        assert f"127.0.0.1:{port}" in line, line + (proc.stdout.read() if proc.poll() is not None else "")
        driver.get(f"http://127.0.0.1:{port}/")
        size = tuple(driver.execute_script("return [window.innerWidth, window.innerHeight]"))
        seconds, share, png = browser.wait_for_object(driver, _mask(results, size), MIN_SHARE, timeout=90)
        _save(png, "drops_view_toy.png")
        assert seconds is not None, f"the object covers only {share:.0%} of where it projects after 90 s"
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def test_offline_recording_shows_the_object_from_disk(driver, results):
    driver.get((results / "viewer.html").resolve().as_uri())
    size = tuple(driver.execute_script("return [window.innerWidth, window.innerHeight]"))
    seconds, share, png = browser.wait_for_object(driver, _mask(results, size), MIN_SHARE, timeout=90)
    _save(png, "viewer_html_toy.png")
    assert seconds is not None, f"viewer.html: the object covers only {share:.0%} of where it projects"


def test_skips_cleanly_without_chromium(monkeypatch):
    monkeypatch.setattr(shutil, "which", lambda name: None)
    assert "chromium" in browser.ensure_browser(install=False)
