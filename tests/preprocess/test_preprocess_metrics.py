"""Track, mask and camera metrics on toy cases."""

import numpy as np

from drops_core.cameras import look_at
from drops_core.preprocess import metrics as M


def test_track_metrics_toy():
    gt = np.zeros((3, 2, 2))
    gv = np.ones((3, 2), bool)
    pred = gt.copy()
    pred[1:, 0, 0] = 1.0
    pred[1:, 1, 0] = 5.0
    pv = gv.copy()
    pv[2, 1] = False
    gv[2, 1] = False
    m = M.track_metrics(pred, pv, gt, gv)
    assert m["median_px"] == 1.0 and abs(m["within_3px"] - 2 / 3) < 1e-9 and m["visibility_accuracy"] == 1.0


def test_mask_metrics_toy():
    a = np.zeros((4, 4))
    a[:2] = 1
    b = np.zeros((4, 4))
    b[:1] = 1
    assert M.mask_metrics([a, a], [a, b])["mean_iou"] == 0.75


def test_camera_metrics_invariant_to_similarity():
    rng = np.random.default_rng(0)
    gt = {i: look_at(rng.normal(size=3) * 3, np.zeros(3)) for i in range(8)}
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    R *= np.sign(np.linalg.det(R))
    est = {k: M.apply_similarity_w2c(w, 0.3, R, np.array([1.0, 2.0, 3.0])) for k, w in gt.items()}
    m = M.camera_metrics(est, gt)
    assert m["fraction_ok"] == 1.0 and m["rot_err_max_deg"] < 1e-4 and m["centre_err_max_rel"] < 1e-6
    est.pop(0)
    assert abs(M.camera_metrics(est, gt)["fraction_ok"] - 7 / 8) < 1e-9


def test_umeyama_recovers_similarity():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(20, 3))
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    R *= np.sign(np.linalg.det(R))
    s, R2, t = M.umeyama(x, 2.0 * x @ R.T + 1.0)
    assert abs(s - 2.0) < 1e-9 and np.allclose(R2, R) and np.allclose(t, 1.0)
