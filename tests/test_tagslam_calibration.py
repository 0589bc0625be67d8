"""Our moving-target graph on the real 8-camera TagSLAM data (read from its bags), against
TagSLAM's reference. The reference is a trusted earlier calibration dominated by its camera
priors (within 0.8-7.6 mm of camera_poses.yaml, tests/test_tagslam_data.py), not ground truth;
cam0 sees the wand in one frame only, so it is located through the static wall tags (12-107,
treated as unknown static landmarks of 0.12 m, TagSLAM's default_tag_size for the aviary).

Tolerance: measured differences are 5.3-13.7 mm and 0.06-0.22 deg relative to cam0 (see
docs/detections-input.md); we assert 20 mm / 0.3 deg, i.e. that level, not a better one."""

from __future__ import annotations

import numpy as np
import pytest
from real_data import TAGSLAM_TEST4

from extcal_graph.graph.consider import ConsiderConfig
from extcal_graph.graph.moving import MovingConfig, calibrate_moving
from extcal_graph.observations.detections import detections_to_observations, read_apriltag_bag
from extcal_graph.observations.tagslam import (
    read_tagslam_body,
    read_tagslam_reference,
    relative_pose_differences,
)

DATA = TAGSLAM_TEST4  # in the repository: these tests never skip


@pytest.fixture(scope="module")
def solved():
    wand = read_tagslam_body(DATA / "tagslam.yaml")
    obs = detections_to_observations(
        read_apriltag_bag(DATA / "tag_detections.bag.bz2", DATA / "cameras.yaml")
    )
    # poses and residuals only: the map's consider term (consider.map=auto on this hand-built
    # wand) moves no pose and costs 12 re-solves per tag, so the map is held fixed here
    fixed = ConsiderConfig(map="fixed")
    res, rep = calibrate_moving(obs, wand, MovingConfig(static_tag_size_m=0.12, consider=fixed))
    ref = read_tagslam_reference(DATA / "reference.bag.bz2")
    return res, rep, ref


def test_poses_relative_to_cam0_agree_with_tagslam(solved):
    res, rep, ref = solved
    assert rep.static_tags > 60
    est = {c.name: c.world_from_cam for c in res.cameras}
    assert all(T is not None for T in est.values())
    diff = relative_pose_differences(est, ref.rig_from_cam, anchor="cam0")
    for name, (mm, deg) in diff.items():
        assert mm < 20.0 and deg < 0.3, (name, mm, deg)
    # the rig's scale agrees to 0.5 %
    names = sorted(est)
    ratios = [
        np.linalg.norm(est[a][:3, 3] - est[b][:3, 3])
        / np.linalg.norm(ref.rig_from_cam[a][:3, 3] - ref.rig_from_cam[b][:3, 3])
        for i, a in enumerate(names)
        for b in names[i + 1 :]
    ]
    assert abs(np.median(ratios) - 1.0) < 0.005


def test_reprojection_is_as_good_as_the_reference(solved):
    res, _, _ = solved
    for c in res.cameras:
        assert c.reprojection_rmse_px is not None and c.reprojection_rmse_px < 1.2, c.name


def test_without_static_tags_cam0_is_weak_and_the_gates_say_so():
    wand = read_tagslam_body(DATA / "tagslam.yaml")
    obs = detections_to_observations(
        read_apriltag_bag(DATA / "tag_detections.bag.bz2", DATA / "cameras.yaml")
    )
    # the measurement noise alone already fails them (the map's consider part would only add)
    res, _ = calibrate_moving(obs, wand, MovingConfig(consider=ConsiderConfig(map="fixed")))
    from extcal_graph.gates import GateConfig, evaluate_gates

    # relative to cam0 every other camera is then uncertain by > 3 mm: all fail their gates
    assert not any(evaluate_gates(c, GateConfig()).passed for c in res.cameras[1:])
