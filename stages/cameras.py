"""Stage ``cameras``: intrinsics and world-to-camera poses of the pre-scan and video images.

Providers (drops_core.preprocess.cameras.CAMERAS): ``scene`` (the scene's cameras), ``colmap`` (pycolmap SfM on the
pre-scan images plus the video frames, the moving object masked out with the scene's masks where present;
intrinsics are the scene's, held fixed; ``mapper``: global (GLOMAP, default) or incremental), ``auto`` (= scene).
The SfM world is defined up to a similarity: its scale is fixed from the scene's depth maps (``scale_from: depth``)
or a user factor (``scale``: metres per SfM unit, e.g. from a known length); otherwise it is recorded
``similarity: unknown``. ``align_to_scene`` additionally moves the SfM result into the scene's frame (Umeyama on
the pre-scan camera centres; evaluation/ablation only).
Artifact: cameras.parquet (drops_core.formats.cameras; rows of registered images; test rows only in the scene's
frame).
"""

from __future__ import annotations

from drops_core.formats.cameras import camera_row, write_cameras
from drops_core.params.cameras import Params
from drops_core.preprocess.cameras import CAMERAS

PROVIDERS = CAMERAS


def run(ctx):
    cfg: Params = ctx.config
    posed, info = PROVIDERS.get(cfg.provider)(ctx.scene, cfg, ctx.log)
    write_cameras(ctx.out, [camera_row(v, w2c, ctx.scene.root) for v, w2c in posed])
    ctx.record(**info)
