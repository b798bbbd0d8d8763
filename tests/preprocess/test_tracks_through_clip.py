"""Queries through the clip (issue 26): later query frames add tracks where no visible track covers the mask,
tracked forward and backward; the forward–backward check drops a track that drifts."""

import numpy as np

from drops_core.formats.tracks import Tracks2D
from drops_core.pipeline.config import stage_config
from drops_core.preprocess.flow import FlowEstimator
from drops_core.preprocess.tracking import track_points_depth
from drops_core.preprocess.tracking.clip import MaskQueries, query_frames, query_spacing, track_through_clip, uncovered
from drops_core.preprocess.tracking.common import CachedFlow
from drops_core.preprocess.tracking.fb_check import drop_inconsistent, round_trip_errors
from drops_core.preprocess.tracking.opencv import OpenCVClip
from tests.helpers.tracking_scenes import moving_disc, spinning_sphere

CFG = stage_config("tracks")


def _clip(frames, masks, depths, intrinsics):
    flow = CachedFlow(FlowEstimator(CFG.flow_method, iterations=CFG.flow_iterations))
    return OpenCVClip(frames, masks, depths, [intrinsics] * len(frames), CFG, flow)


def test_query_frames_and_cover():
    assert query_frames(30, 10) == [0, 10, 20] and query_frames(30, 0) == [0] and query_frames(5, 10) == [0]
    q = np.array([[0, 0], [2, 0], [0, 2], [9, 9]], np.float32)
    assert query_spacing(q) == 2.0
    tracks = Tracks2D(q[None], np.array([[True, True, True, False]]), np.ones((1, 4), np.float32), q, np.arange(4))
    pts = np.array([[1, 1], [9, 9], [5, 5]], np.float32)  # [9, 9] has a track there, but not a visible one
    assert uncovered(pts, tracks, 0, 2.0).tolist() == [False, True, True]


def test_later_query_frame_tracks_a_surface_that_turns_into_view():
    """The sphere turns by up to 80°: at frame 10 (71°) the side that faced away at frame 0 is in view, no
    frame-0 track covers it, and the query frame 10 puts tracks on it — accurate where it faces the camera,
    forward and backward, and occluded where it faced away (frame 0). The frame-0 tracks are those of the frame-0
    tracker alone."""
    frames, depths, masks, Kc, gt = spinning_sphere()
    clip = _clip(frames, masks, depths, Kc)
    sampler = MaskQueries(masks, 150, seed=0)
    tracks = track_through_clip(clip.track_from, sampler, len(frames), 10)
    later = tracks.query_frame == 10
    assert later.sum() > 20 and set(tracks.query_frame.tolist()) <= {0, 10, 20}
    assert np.array_equal(tracks.xy[10, later], tracks.queries[later])
    xy, cos = gt(tracks.queries[later], frame=10)
    assert (cos[0] < 0).mean() > 0.6  # the new surface faced away at frame 0
    front, back = cos > 0.3, cos < -0.2
    err = np.linalg.norm(tracks.xy[:, later] - xy, axis=2)
    assert np.median(err[front]) < 1.0 and np.median(err[:10][front[:10]]) < 1.0  # backward too
    assert tracks.visible[:, later][front].mean() > 0.8
    assert (~tracks.visible[:, later][back]).mean() > 0.9
    first = tracks.query_frame == 0
    alone = track_points_depth(frames, tracks.queries[first], depths, Kc, CFG, masks=masks)
    assert np.array_equal(tracks.xy[:, first], alone.xy) and np.array_equal(tracks.visible[:, first], alone.visible)


def test_forward_backward_check_drops_a_planted_drifting_track():
    """Exact tracks of a moving disc come back to their queries when re-tracked; a planted track that slides off
    its point (0.8 px per frame) does not, and its cells go invisible once it has drifted a few pixels."""
    frames, masks, affs = moving_disc(T=8)
    depths = [np.where(m, 2.0, 0.0).astype(np.float32) for m in masks]
    clip = _clip(frames, masks, depths, (80.0, 80.0, 47.5, 47.5))
    q = np.array([[30, 40], [42, 44], [36, 36], [40, 50], [34, 46]], np.float32)
    xy = np.stack([q @ A[:, :2].T + A[:, 2] for A in affs]).astype(np.float32)  # [T, K, 2] exact
    drift = np.arange(len(frames), dtype=np.float32)[:, None] * np.float32([0.8, 0.0])
    xy[:, 2] += drift
    vis = np.ones(xy.shape[:2], bool)
    tracks = Tracks2D(xy, vis, np.ones(vis.shape, np.float32), q, np.arange(len(q)))
    err = round_trip_errors(tracks, clip.track_from)
    assert np.isnan(err[0]).all()  # the query frame is not checked
    checked = drop_inconsistent(tracks, err, 1.5)
    assert not checked.visible[4:, 2].any() and (checked.confidence[4:, 2] == 0).all()
    assert checked.visible[:, [0, 1, 3, 4]].all()
