"""The benchmark harness's one definition of a camera's error against the truth."""

from __future__ import annotations

import numpy as np

from extcal_graph.bench.harness import pose_errors
from extcal_graph.geometry import rodrigues


def test_pose_errors_world_axes():
    true = np.eye(4)
    true[:3, :3] = rodrigues(np.array([0.3, -0.2, 0.9]))
    true[:3, 3] = [2.0, -1.0, 0.5]
    est = np.eye(4)
    # a 0.05 deg rotation about world z, applied on the left (world frame), and a 3 mm shift
    est[:3, :3] = rodrigues(np.array([0.0, 0.0, np.radians(-0.05)])) @ true[:3, :3]
    est[:3, 3] = true[:3, 3] + [0.003, 0.0, -0.001]
    e = pose_errors(est, true)
    np.testing.assert_allclose(e.trans_err_axes_mm, [3.0, 0.0, -1.0], atol=1e-9)
    assert abs(e.trans_err_mm - np.sqrt(10.0)) < 1e-9
    np.testing.assert_allclose(e.rot_err_axes_deg, [0.0, 0.0, 0.05], atol=1e-8)
    assert abs(e.rot_err_deg - 0.05) < 1e-8
