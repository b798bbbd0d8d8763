"""The ``oracle`` provider: the scene's ground-truth tracks projected into the video cameras (ablations only),
queried as the other providers are through the clip: at frame 0 every GT point visible there; at each later query
frame q the GT points visible at q that no oracle track visible at q covers (within the query spacing,
:mod:`~drops_core.preprocess.tracking.clip`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drops_core.errors import InputError
from drops_core.formats.tracks import Tracks2D
from drops_core.params.tracks import Params as TracksParams
from drops_core.preprocess.tracking.clip import query_spacing, track_through_clip, uncovered
from drops_core.preprocess.tracking.registry import TRACKERS, ProviderResult, TrackingInput


@dataclass
class _GroundTruth:
    """GT tracks in pixels: ``uv`` [T, N, 2] (NaN where unknown), ``visible`` [T, N]; queries are point indices."""

    uv: np.ndarray
    visible: np.ndarray
    spacing: float = float("inf")

    def first(self) -> np.ndarray:
        idx = np.nonzero(self.visible[0])[0]
        self.spacing = query_spacing(self.uv[0, idx])
        return idx

    def later(self, q: int, tracks: Tracks2D) -> np.ndarray:
        idx = np.nonzero(self.visible[q])[0]
        return idx[uncovered(self.uv[q, idx].astype(np.float32), tracks, q, self.spacing)]

    def track_from(self, q: int, idx: np.ndarray, span) -> Tracks2D:
        """The GT tracks of points ``idx`` (the whole clip whatever the span), queried at frame q."""
        xy = np.nan_to_num(self.uv[:, idx]).astype(np.float32)
        vis = self.visible[:, idx]
        k = len(idx)
        return Tracks2D(xy, vis, vis.astype(np.float32), xy[q].copy(), np.arange(k, dtype=np.int64), np.full(k, q))


@TRACKERS.register("oracle")
def oracle_tracks(inp: TrackingInput, cfg: TracksParams) -> ProviderResult:
    """The scene's GT tracks projected into the video cameras (ablations only): queried at frame 0 and every
    ``query_every`` frames; the queries are their projections there, the confidence their visibility."""
    from drops_core.preprocess.metrics import project_gt_tracks

    inp.log.warning("tracks: provider 'oracle' uses GROUND-TRUTH tracks (ablations only)")
    scene = inp.scene
    gt = scene.load_gt_tracks()
    if gt is None:
        raise InputError(f"tracks provider 'oracle' needs {scene.root}/gt_tracks.parquet, which is absent")
    xyz, vis, _ = gt
    cams = [scene.video_frame(t).camera for t in range(scene.num_frames)]
    uv = project_gt_tracks(xyz, cams)
    if vis is None:
        vis = np.isfinite(uv).all(-1)
    truth = _GroundTruth(uv, vis & np.isfinite(uv).all(-1))
    return ProviderResult(track_through_clip(truth.track_from, truth, scene.num_frames, cfg.query_every), oracle=True)
