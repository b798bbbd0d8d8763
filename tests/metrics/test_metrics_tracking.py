"""3D tracking metrics: nearest-Gaussian matching, EPE and δ thresholds over all and visible frames."""

from __future__ import annotations

import numpy as np
import pytest

from drops_core.metrics.tracking import match_tracks, tracking_metrics


def test_match_picks_nearest_at_first_defined_frame():
    pred = np.array([[[0, 0, 0], [1, 0, 0], [5, 5, 5]], [[9, 9, 9], [1, 1, 0], [0, 0, 0]]], float)  # [T=2, N=3, 3]
    gt = np.array([[[0.9, 0, 0], [np.nan] * 3], [[1, 1, 0], [0.1, 0, 0]]])  # [T=2, K=2, 3]; track 1 starts at frame 1
    assert match_tracks(gt, pred).tolist() == [1, 2]
    assert match_tracks(gt, pred, candidates=np.array([True, False, True])).tolist() == [0, 2]


def test_hand_computed_epe_and_deltas():
    T, K = 3, 2
    gt = np.zeros((T, K, 3))
    gt[:, 1, 0] = 10.0
    pred = gt.copy()  # Gaussians 0, 1 sit on the GT at frame 0
    pred[1, 0, 0] = 0.03  # error 0.03
    pred[2, 0, 0] = 0.07  # error 0.07
    pred[1, 1, 0] = 10.2  # error 0.2
    vis = np.array([[True, True], [False, True], [True, False]])
    r = tracking_metrics(gt, vis, pred)
    errs = np.array([0, 0, 0.03, 0.2, 0.07, 0])
    assert r.summary["epe_all"] == pytest.approx(errs.mean())
    assert r.summary["delta_0.05_all"] == pytest.approx(4 / 6)
    assert r.summary["delta_0.1_all"] == pytest.approx(5 / 6)
    vis_errs = np.array([0, 0, 0.2, 0.07])
    assert r.summary["epe_vis"] == pytest.approx(vis_errs.mean())
    assert r.summary["delta_0.05_vis"] == pytest.approx(2 / 4)
    assert r.summary["num_cells_all"] == 6 and r.summary["num_cells_vis"] == 4
    np.testing.assert_allclose(r.per_frame["epe_all"], [0, 0.115, 0.035])
    assert r.per_frame["n_vis"].tolist() == [2, 1, 1]


def test_missing_gt_cells_are_skipped_and_no_visibility():
    gt = np.zeros((2, 1, 3))
    gt[1] = np.nan
    pred = np.zeros((2, 1, 3))
    r = tracking_metrics(gt, None, pred)
    assert r.summary["num_cells_all"] == 1 and "epe_vis" not in r.summary
