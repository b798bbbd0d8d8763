"""Time to first frame and frame rate of `drops view` in headless Chromium (software WebGL), and the README's
screenshot. Usage: python bench/viewer.py RESULTS_FOLDER [--screenshot docs/figures/viewer.png] [--seconds 10]

Time to first frame: from the page request until a screenshot shows the object over at least half of where its
Gaussians project (screenshots every ~0.1 s, so it is an upper bound by about one screenshot). Frame rate while
playing: browser renders per second (requestAnimationFrame) and scene frames shown per second (changes of the
Frame slider in the page), over --seconds, with Play on."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from drops_core.viewer import browser

FRAME_RATE_JS = """
const done = arguments[arguments.length - 1];
const ms = arguments[0];
const slider = () => {
  const s = document.querySelector('[role=slider]');  // the first slider: Frame
  return s ? s.getAttribute('aria-valuenow') : null;
};
let renders = 0, changes = 0, last = slider();
const t0 = performance.now();
function tick() {
  renders += 1;
  const v = slider(); if (v !== last) { changes += 1; last = v; }
  if (performance.now() - t0 < ms) requestAnimationFrame(tick);
  else { const s = (performance.now() - t0) / 1000; done([renders / s, changes / s, slider()]); }
}
requestAnimationFrame(tick);
"""
# viser's own (hidden) settings come first; the drops GUI's checkboxes have element ids that are UUIDs, Play first
CLICK_PLAY_JS = (
    "const b = Array.from(document.querySelectorAll('input[type=checkbox]'))"
    ".filter(e => !e.id.startsWith('mantine-')); b[0].click(); return b[0].checked;"
)
CLOSE_NOTICE_JS = "document.querySelectorAll('button[class*=Notification-close]').forEach(b => b.click()); return 1;"


def main():
    from drops_core.viewer.data import load_results
    from drops_core.viewer.geometry import scene_extent, start_view
    from drops_core.viewer.scene import START_FOV_DEG

    ap = argparse.ArgumentParser()
    ap.add_argument("results")
    ap.add_argument("--screenshot", default=None)
    ap.add_argument("--seconds", type=float, default=10.0)
    a = ap.parse_args()
    why = browser.ensure_browser()
    if why:
        sys.exit(f"no browser: {why}")
    data = load_results(a.results)
    eye, target = start_view(data.cameras, *scene_extent(data.model), START_FOV_DEG)
    port = browser.free_port()
    t0 = time.perf_counter()
    proc, line = browser.start_view_cli(a.results, port, "--paused")
    t_server = time.perf_counter() - t0
    driver = browser.start_driver(1280, 800)
    try:
        t1 = time.perf_counter()
        driver.get(f"http://127.0.0.1:{port}/")
        t_load = time.perf_counter() - t1
        size = tuple(driver.execute_script("return [window.innerWidth, window.innerHeight]"))
        mask = browser.object_mask(data.model.means[0].numpy(), eye, target, START_FOV_DEG, *size)
        seconds, share, _ = browser.wait_for_object(driver, mask, 0.5, timeout=120)
        first = None if seconds is None else t_load + seconds
        print(
            f"{data.name}: {data.num_gaussians} Gaussians, {data.num_frames} frames at {data.fps:g} fps; "
            f"window {size[0]}x{size[1]}"
        )
        print(f"server up (process start to URL): {t_server:.2f} s")
        print(
            f"time to first frame (page request to object on screen, share {share:.2f}): "
            + ("not reached" if first is None else f"{first:.2f} s (page load {t_load:.2f} s)")
        )
        driver.execute_script(CLICK_PLAY_JS)
        time.sleep(1.0)
        renders, frames, now = driver.execute_async_script(FRAME_RATE_JS, int(a.seconds * 1000))
        print(
            f"playing: {renders:.1f} browser renders/s, {frames:.1f} scene frames/s shown "
            f"(scene fps {data.fps:g}) over {a.seconds:g} s"
        )
        html = Path(a.results) / "viewer.html"
        if html.is_file():  # the offline recording, from disk (it starts playing by itself)
            t2 = time.perf_counter()
            driver.get(html.resolve().as_uri())
            t_get = time.perf_counter() - t2
            # it starts playing at once: the object may be at any frame, so its mask is that of all frames
            every = browser.object_mask(data.model.means.numpy().reshape(-1, 3), eye, target, START_FOV_DEG, *size)
            seconds, share, _ = browser.wait_for_object(driver, every, 0.3, timeout=120)
            print(
                "viewer.html from disk: time to first frame (object over 30 % of its all-frames mask) "
                + ("not reached" if seconds is None else f"{t_get + seconds:.2f} s")
            )
            renders, _, _ = driver.execute_async_script(FRAME_RATE_JS, int(a.seconds * 1000))
            print(f"viewer.html playing: {renders:.1f} browser renders/s over {a.seconds:g} s")
            driver.get(f"http://127.0.0.1:{port}/")
            browser.wait_for_object(driver, mask, 0.5, timeout=120)
        if a.screenshot:
            driver.execute_script(CLOSE_NOTICE_JS)
            time.sleep(0.5)
            Path(a.screenshot).parent.mkdir(parents=True, exist_ok=True)
            driver.save_screenshot(a.screenshot)
            print(f"wrote {a.screenshot}")
    finally:
        driver.quit()
        proc.terminate()
        proc.wait(timeout=10)


if __name__ == "__main__":
    main()
