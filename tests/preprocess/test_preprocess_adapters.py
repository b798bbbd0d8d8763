"""Learned-model adapters without their checkpoint fail with a message naming the file and how to provide it."""

import numpy as np
import pytest

from drops_core.errors import MissingCheckpointError
from drops_core.preprocess import adapters as A


def _frames():
    return [np.zeros((16, 16, 3), np.uint8) for _ in range(3)]


@pytest.mark.parametrize(
    "call,key",
    [
        (lambda p: A.sam2_video_masks(_frames(), np.ones((16, 16)), p), "masks.sam2_checkpoint"),
        (lambda p: A.cotracker_tracks(_frames(), np.zeros((2, 2), np.float32), p), "tracks.checkpoint"),
        (lambda p: A.alltracker_tracks(_frames(), np.zeros((2, 2), np.float32), p), "tracks.checkpoint"),
        (lambda p: A.foundationstereo_disparity(_frames()[0], _frames()[0], p), "depth.checkpoint"),
    ],
)
def test_missing_checkpoint_names_file_and_fix(tmp_path, call, key):
    missing = tmp_path / "weights" / "model.pt"
    with pytest.raises(MissingCheckpointError) as e:
        call(missing)
    msg = str(e.value)
    assert str(missing) in msg and f"--set {key}=" in msg and "http" in msg
    with pytest.raises(MissingCheckpointError) as e:
        call(None)
    assert f"--set {key}=" in str(e.value)
