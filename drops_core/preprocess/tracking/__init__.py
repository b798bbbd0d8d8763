"""2D point tracking for the ``tracks`` stage: the provider registry :data:`TRACKERS` (``opencv``, ``cotracker``,
``alltracker``, ``oracle``), query sampling, and two trackers that chain dense optical flow: :func:`track_points`
(2D only: forward–backward occlusion marking and re-finding by long-range flow) and :func:`track_points_depth`
(with depth maps: every point moves in 3D with the local rigid motion of the flow inside its surface; visibility is
a depth test). Every provider and tracker returns one :class:`~drops_core.formats.tracks.Tracks2D`.

Both trackers take the tracks stage's :class:`~drops_core.params.tracks.Params`: its flow fields (``flow_method``,
``flow_iterations``, ``fb_abs``, ``fb_rel``, ``mask_margin``, ``photo_tol``); :func:`track_points` also ``refind``
and ``neighbours``, :func:`track_points_depth` its ``depth_tracker`` group.

The providers query frame 0 and again every ``query_every`` frames where no visible track covers the mask, and
track every query forward and backward to both ends of the clip (``clip``).

Modules: ``registry`` (TRACKERS, TrackingInput, ProviderResult), ``queries`` (sampling), ``clip`` (queries
through the clip), ``common`` (what both trackers share), ``flow2d``, ``depth_aware`` (+ ``depth_geometry``), and
the providers ``opencv``, ``learned``, ``oracle``.

Conventions: points are (x, y) pixels, OpenCV pixel centres at integer coordinates; a tracker's queries are
defined on its first frame (a provider's at their ``query_frame``). Tracks hold ``xy [T, K, 2]`` float32,
``visible [T, K]`` bool and ``confidence [T, K]`` float32 in [0, 1].
"""

from drops_core.preprocess.tracking import learned, opencv, oracle  # noqa: F401  (they register their providers)
from drops_core.preprocess.tracking.depth_aware import track_points_depth
from drops_core.preprocess.tracking.flow2d import track_points
from drops_core.preprocess.tracking.queries import sample_queries
from drops_core.preprocess.tracking.registry import TRACKERS, ProviderResult, TrackingInput

__all__ = ["TRACKERS", "ProviderResult", "TrackingInput", "sample_queries", "track_points", "track_points_depth"]
