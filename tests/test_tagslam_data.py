"""The real 8-camera TagSLAM aviary data set (tests/data/tagslam_test4), read from its bags.

Checks the readers and conventions end to end against TagSLAM's own result (reference.bag):
reprojection of the wand with the reference poses, an OpenCV PnP-chain baseline and a small
GTSAM bundle adjustment. `uv run python tests/test_tagslam_data.py` prints the figures quoted in
docs/detections-input.md.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest
from real_data import TAGSLAM_TEST4

from extcal_graph.geometry import invert_pose, make_pose, project_points, transform_points
from extcal_graph.markers import MarkerMap
from extcal_graph.observations import CameraObservations
from extcal_graph.sources.detections import (
    CameraDetections,
    detections_to_observations,
    read_apriltag_bag,
)
from extcal_graph.sources.kalibr_yaml import read_cameras_yaml
from extcal_graph.sources.tagslam import (
    CameraPosePrior,
    TagSlamReference,
    apriltag_object_corners_m,
    read_tagslam_body,
    read_tagslam_camera_poses,
    read_tagslam_reference,
    relative_pose_differences,
    tagslam_tag_corners_m,
)

DATA = TAGSLAM_TEST4  # in the repository: these tests never skip
CAMERAS = [f"cam{i}" for i in range(8)]
WAND_TAG_SIZE_M = 0.11986
# Per-camera median reprojection error of TagSLAM's reference, as measured here (README: 0.34-0.93).
REFERENCE_MEDIANS_PX = {
    "cam0": 0.897, "cam1": 0.350, "cam2": 0.928, "cam3": 0.600,
    "cam4": 0.344, "cam5": 0.380, "cam6": 0.442, "cam7": 0.430,
}  # fmt: skip


@dataclass
class Aviary:
    cams: list[CameraDetections]
    obs: list[CameraObservations]
    ref: TagSlamReference
    wand: MarkerMap
    priors: dict[str, CameraPosePrior]

    @property
    def rig_from_cam_ref(self) -> dict[str, np.ndarray]:
        return self.ref.rig_from_cam


def load_aviary(cache_dir: Path | None = None) -> Aviary:
    cams = read_apriltag_bag(
        DATA / "tag_detections.bag.bz2", DATA / "cameras.yaml", cache_dir=cache_dir
    )
    return Aviary(
        cams=cams,
        obs=detections_to_observations(cams),
        ref=read_tagslam_reference(DATA / "reference.bag.bz2", cache_dir=cache_dir),
        wand=read_tagslam_body(DATA / "tagslam.yaml", "wand"),
        priors=read_tagslam_camera_poses(DATA / "camera_poses.yaml"),
    )


@pytest.fixture(scope="session")
def aviary(tmp_path_factory) -> Aviary:
    return load_aviary(tmp_path_factory.mktemp("bag-cache"))


# ---------------------------------------------------------------------------------------------
# the readers


def test_detection_bag_has_eight_cameras_and_101_synchronised_frames(aviary):
    cams = aviary.cams
    assert [c.name for c in cams] == CAMERAS
    assert [c.topic for c in cams] == [f"/cam_sync/{n}/tags" for n in CAMERAS]
    stamps = [r.timestamp_ns for r in cams[0].frames]
    assert len(stamps) == 101 and stamps == sorted(stamps)
    for c in cams:
        assert [r.frame_index for r in c.frames] == list(range(101))
        assert [r.timestamp_ns for r in c.frames] == stamps  # hardware-synchronised
    np.testing.assert_array_equal(aviary.ref.timestamps_ns, stamps)
    assert sum(c.n_detections for c in cams) == 22379
    yaml_intr = read_cameras_yaml(DATA / "cameras.yaml")
    for c in cams:
        assert c.intrinsics.to_json() == yaml_intr[c.name].to_json()
        assert not c.intrinsics.is_rectified
    # wand tags 0-4: tag 4 is never seen; cam0 sees the wand once (one tag in one frame)
    wand_ids = set(aviary.wand.ids.tolist())
    seen = {c.name: [int(i) for r in c.frames for i in r.ids if int(i) in wand_ids] for c in cams}
    assert set().union(*map(set, seen.values())) == {0, 1, 2, 3}
    counts = {n: len(v) for n, v in seen.items()}
    assert counts == {
        "cam0": 1, "cam1": 53, "cam2": 39, "cam3": 46,
        "cam4": 123, "cam5": 181, "cam6": 101, "cam7": 78,
    }  # fmt: skip


def test_wand_marker_map_matches_tagslam_estimate(aviary):
    wand = aviary.wand
    assert wand.ids.tolist() == [0, 1, 2, 3, 4]
    assert [f.name for f in wand.faces] == [f"tag{i}" for i in range(5)]
    for i in range(5):
        assert wand.tag_size_m(i) == pytest.approx(WAND_TAG_SIZE_M, abs=1e-12)
    # TagSLAM refined the tag poses on the wand (noise 0.02 mm): they agree with tagslam.yaml
    corners = wand.corners_by_id()
    for i, body_from_tag in aviary.ref.body_from_tag.items():
        est = transform_points(body_from_tag, tagslam_tag_corners_m(WAND_TAG_SIZE_M))
        assert np.abs(est - corners[i]).max() < 1e-4
    # tag 4 sits on top of the wand, facing +z; tags 0-3 face sideways
    np.testing.assert_allclose(wand.face_of_id(4).normal, [0, 0, 1], atol=1e-12)
    for i in range(4):
        assert abs(wand.face_of_id(i).normal[2]) < 1e-6


def test_reference_cameras_static_and_within_priors(aviary):
    ref = aviary.ref
    assert sorted(ref.rig_from_cam) == CAMERAS
    np.testing.assert_allclose(ref.world_from_rig, np.eye(4), atol=1e-20)  # map == aviary
    assert ref.rig_from_body.shape == (101, 4, 4)
    diffs = relative_pose_differences(
        {n: p.world_from_cam for n, p in aviary.priors.items()}, ref.rig_from_cam, anchor="cam0"
    )
    # TagSLAM moved the cameras away from its priors by at most 7.7 mm / 0.021 deg
    assert max(d[0] for d in diffs.values()) < 9.0
    assert max(d[1] for d in diffs.values()) < 0.03
    sig = aviary.priors["cam0"].sigmas
    assert sig is not None and np.all(sig[:3] < 3e-4) and np.all(sig[3:] < 1e-3)  # 0.01 deg, 0.6 mm


# ---------------------------------------------------------------------------------------------
# conventions end to end: the reference reprojects into our detections as the README says


def reference_reprojection_px(
    aviary: Aviary, corner_order: list[int] | None = None, undistorted: bool = False
) -> dict[str, np.ndarray]:
    """Per camera, pixel errors of the wand corners projected with TagSLAM's poses."""
    corners = aviary.wand.corners_by_id()
    out = {}
    for cam, ob in zip(aviary.cams, aviary.obs, strict=True):
        errs = []
        cam_from_rig = invert_pose(aviary.ref.rig_from_cam[cam.name])
        for rec, fo in zip(cam.frames, ob.frames, strict=True):
            rig_from_wand = aviary.ref.body_pose_at(rec.timestamp_ns)
            cam_from_wand = cam_from_rig @ rig_from_wand
            for k, tag_id in enumerate(rec.ids.tolist()):
                if tag_id not in corners:
                    continue
                pts = corners[tag_id] if corner_order is None else corners[tag_id][corner_order]
                if undistorted:
                    uv = project_points(ob.intrinsics.K, cam_from_wand, pts)
                    errs.append(np.linalg.norm(uv - fo.corners_px[k], axis=1))
                    continue
                rvec, _ = cv2.Rodrigues(cam_from_wand[:3, :3])
                uv, _ = cv2.projectPoints(
                    pts, rvec, cam_from_wand[:3, 3], cam.intrinsics.K, cam.intrinsics.distortion
                )
                errs.append(np.linalg.norm(uv.reshape(4, 2) - rec.corners_px[k], axis=1))
        out[cam.name] = np.concatenate(errs)
    return out


def test_reference_reprojection_medians_match_readme(aviary):
    errs = reference_reprojection_px(aviary)
    medians = {n: float(np.median(e)) for n, e in errs.items()}
    for n in CAMERAS:
        assert medians[n] == pytest.approx(REFERENCE_MEDIANS_PX[n], abs=0.005), n
    assert min(medians.values()) == pytest.approx(0.34, abs=0.005)  # README: 0.34-0.93 px
    assert max(medians.values()) == pytest.approx(0.93, abs=0.005)
    # projecting with a plain pinhole into the undistorted corners tells the same story
    ideal = reference_reprojection_px(aviary, undistorted=True)
    for n in CAMERAS:
        assert abs(np.median(ideal[n]) - medians[n]) < 0.06, n
    # a wrong corner order is not subtle: the other winding or start corner misses by > 30 px
    for order in ([3, 2, 1, 0], [1, 2, 3, 0], [2, 3, 0, 1]):
        wrong = reference_reprojection_px(aviary, corner_order=order)
        assert min(np.median(e) for e in wrong.values()) > 30.0, order


# ---------------------------------------------------------------------------------------------
# independent checks of the camera poses relative to cam0 (baselines, not the product)


def wand_pnp_poses(aviary: Aviary, max_rms_px: float = 3.0) -> dict[tuple[str, int], np.ndarray]:
    """cam_from_wand per (camera, frame) by OpenCV PnP on the undistorted wand corners."""
    corners = aviary.wand.corners_by_id()
    out = {}
    for ob in aviary.obs:
        K = ob.intrinsics.K
        for fo in ob.frames:
            sel = [k for k, i in enumerate(fo.ids.tolist()) if i in corners]
            if not sel:
                continue
            obj = np.concatenate([corners[int(fo.ids[k])] for k in sel])
            img = fo.corners_px[sel].reshape(-1, 2)
            flags = [cv2.SOLVEPNP_IPPE] if len(sel) == 1 else [cv2.SOLVEPNP_SQPNP]
            best = None
            for flag in flags:
                _, rvecs, tvecs, _ = cv2.solvePnPGeneric(obj, img, K, None, flags=flag)
                for rvec, tvec in zip(rvecs, tvecs, strict=True):
                    rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, None, rvec.copy(), tvec.copy())
                    proj, _ = cv2.projectPoints(obj, rvec, tvec, K, None)
                    rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img) ** 2, 1))))
                    if tvec[2, 0] > 0 and (best is None or rms < best[0]):
                        best = (rms, make_pose(cv2.Rodrigues(rvec)[0], tvec.ravel()))
            if best is not None and best[0] < max_rms_px:
                out[(ob.name, fo.frame_index)] = best[1]
    return out


def robust_mean_pose(poses: list[np.ndarray]) -> np.ndarray:
    """Mean of the poses whose translation is within 3 MAD (>= 1 mm) of the median."""
    T = np.asarray(poses)
    t = T[:, :3, 3]
    dist = np.linalg.norm(t - np.median(t, axis=0), axis=1)
    keep = dist <= max(3.0 * 1.4826 * np.median(dist), 1e-3)
    U, _, Vt = np.linalg.svd(T[keep, :3, :3].sum(axis=0))
    R = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    return make_pose(R, t[keep].mean(axis=0))


def pnp_chain_baseline(aviary: Aviary) -> tuple[dict[str, np.ndarray], dict[str, int], str]:
    """hub_from_cam per camera: per frame hub_from_wand @ wand_from_cam, robust-averaged.

    The hub is the camera that sees the wand most often; cam0 relative to camN is then
    inv(hub_from_cam0) @ hub_from_camN (cam0 shares one wand frame with cams 3-7, none with 1-2).
    """
    poses = wand_pnp_poses(aviary)
    per_cam: dict[str, int] = {}
    for cam, _ in poses:
        per_cam[cam] = per_cam.get(cam, 0) + 1
    hub = max(per_cam, key=per_cam.get)
    est, used = {hub: np.eye(4)}, {hub: per_cam[hub]}
    for cam in sorted(per_cam):
        if cam == hub:
            continue
        rel = [
            poses[(hub, f)] @ invert_pose(poses[(c, f)])
            for (c, f) in poses
            if c == cam and (hub, f) in poses
        ]
        if rel:
            est[cam], used[cam] = robust_mean_pose(rel), len(rel)
    return est, used, hub


def bundle_adjust(
    aviary: Aviary, init_hub_from_cam: dict[str, np.ndarray], hub: str, use_priors: bool
) -> tuple[dict[str, np.ndarray], dict[str, float]]:
    """GTSAM: static cameras + one wand pose per frame, plain 1 px reprojection factors on the
    undistorted corners (TagSLAM uses no robust loss). use_priors adds camera_poses.yaml as
    TagSLAM did; otherwise the hub camera is held at the origin. Returns rig_from_cam and the
    per-camera median pixel residual."""
    import gtsam
    import gtsam_unstable
    from gtsam.symbol_shorthand import C, L, W

    corners = aviary.wand.corners_by_id()
    pnp = wand_pnp_poses(aviary)
    names = [ob.name for ob in aviary.obs]
    world = aviary.priors[hub].world_from_cam if use_priors else np.eye(4)
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    point_key, n = {}, 0
    tight = gtsam.noiseModel.Isotropic.Sigma(3, 1e-8)
    for tag_id, quad in corners.items():
        for q in range(4):
            point_key[(tag_id, q)] = L(n)
            values.insert(L(n), gtsam.Point3(*quad[q]))
            graph.add(gtsam.PriorFactorPoint3(L(n), gtsam.Point3(*quad[q]), tight))
            n += 1
    for ci, name in enumerate(names):
        values.insert(C(ci), gtsam.Pose3(world @ init_hub_from_cam[name]))
        if use_priors:
            prior = aviary.priors[name]
            noise = gtsam.noiseModel.Gaussian.SqrtInformation(prior.sqrt_information)
            graph.add(gtsam.PriorFactorPose3(C(ci), gtsam.Pose3(prior.world_from_cam), noise))
        elif name == hub:
            noise = gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)
            graph.add(gtsam.PriorFactorPose3(C(ci), gtsam.Pose3(np.eye(4)), noise))
    frames = sorted({f for _, f in pnp})
    for j, f in enumerate(frames):
        cam = next(c for c in [hub, *names] if (c, f) in pnp)
        hub_from_wand = init_hub_from_cam[cam] @ pnp[(cam, f)]
        values.insert(W(j), gtsam.Pose3(invert_pose(world @ hub_from_wand)))  # wand_from_rig
    frame_key = {f: W(j) for j, f in enumerate(frames)}
    pixel = gtsam.noiseModel.Isotropic.Sigma(2, 1.0)
    for ci, ob in enumerate(aviary.obs):
        i = ob.intrinsics
        K = gtsam.Cal3_S2(i.fx, i.fy, 0.0, i.cx, i.cy)
        for fo in ob.frames:
            if fo.frame_index not in frame_key:
                continue
            for k, tag_id in enumerate(fo.ids.tolist()):
                if tag_id not in corners:
                    continue
                for q in range(4):
                    graph.add(
                        gtsam_unstable.ProjectionFactorPPPCal3_S2(
                            gtsam.Point2(*fo.corners_px[k, q]), pixel,
                            frame_key[fo.frame_index], C(ci), point_key[(tag_id, q)], K,
                        )
                    )  # fmt: skip
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(100)
    params.setRelativeErrorTol(1e-10)
    result = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
    rig_from_cam = {name: result.atPose3(C(ci)).matrix() for ci, name in enumerate(names)}
    medians = {}
    for ob in aviary.obs:
        errs = []
        for fo in ob.frames:
            if fo.frame_index not in frame_key:
                continue
            wand_from_rig = result.atPose3(frame_key[fo.frame_index]).matrix()
            cam_from_wand = invert_pose(wand_from_rig @ rig_from_cam[ob.name])
            for k, tag_id in enumerate(fo.ids.tolist()):
                if tag_id in corners:
                    uv = project_points(ob.intrinsics.K, cam_from_wand, corners[tag_id])
                    errs.append(np.linalg.norm(uv - fo.corners_px[k], axis=1))
        medians[ob.name] = float(np.median(np.concatenate(errs)))
    return rig_from_cam, medians


def test_real_apriltag_corner_noise_has_the_edge_line_structure(aviary):
    """The graph's corner model (graph/edges.py): corners are intersections of fitted edge
    lines, so an edge's two end corners scatter in opposite directions along its normal. On
    the real detections (AprilTag 3; the static wall tags, frame to frame) they do; the control
    pair (one corner along the edge, the other along the normal) does not correlate."""
    from extcal_graph.graph.edges import temporal_edge_correlation

    wand_ids = {int(i) for i in aviary.wand.corners_by_id()}
    r = temporal_edge_correlation(aviary.obs, wand_ids)
    print(f"\nreal corner scatter along edge normals: {np.round(r.along_normal, 3)}, "
          f"control {r.control:.3f}, {r.n_groups} (camera, tag) groups")  # fmt: skip
    assert r.n_groups > 100 and r.n_samples > 5000
    assert np.all(r.along_normal < -0.25), r.along_normal
    assert abs(r.control) < 0.1


def test_apriltag_object_corners_are_tagslam_order():
    h = WAND_TAG_SIZE_M / 2
    np.testing.assert_array_equal(
        apriltag_object_corners_m(WAND_TAG_SIZE_M)[:, :2], [[-h, -h], [h, -h], [h, h], [-h, h]]
    )


def test_pnp_chain_baseline_against_reference(aviary):
    est, used, hub = pnp_chain_baseline(aviary)
    assert hub == "cam5" and sorted(est) == CAMERAS
    assert used["cam0"] == 1  # cam0's whole link to the others is one 12 cm tag in one frame
    rel0 = relative_pose_differences(est, aviary.rig_from_cam_ref, anchor="cam0")
    rel_hub = relative_pose_differences(est, aviary.rig_from_cam_ref, anchor=hub)
    # Measured: <= 73 mm / 1.07 deg relative to cam0; <= 42 mm / 0.90 deg among cams 1-7 via the
    # hub. Single-camera PnP of a 12 cm tag at 2-3.7 m is off by ~15 mm in depth and ~1 deg in
    # rotation per frame, and the rotation error acts over the 2-6 m between cameras.
    for n in CAMERAS:
        assert rel0[n][0] < 100.0 and rel0[n][1] < 1.5, (n, rel0[n])
        if n != "cam0":
            assert rel_hub[n][0] < 60.0 and rel_hub[n][1] < 1.2, (n, rel_hub[n])


def test_bundle_adjustment_with_tagslam_priors_reproduces_reference(aviary):
    init, _, hub = pnp_chain_baseline(aviary)
    rig_from_cam, medians = bundle_adjust(aviary, init, hub, use_priors=True)
    rel0 = relative_pose_differences(rig_from_cam, aviary.rig_from_cam_ref, anchor="cam0")
    # Measured: <= 3.5 mm / 0.094 deg (cam2; the rest <= 1.5 mm / 0.032 deg).
    for n in CAMERAS:
        assert rel0[n][0] < 5.0 and rel0[n][1] < 0.15, (n, rel0[n])
    for n in CAMERAS:  # same fit quality as TagSLAM's own result
        assert abs(medians[n] - REFERENCE_MEDIANS_PX[n]) < 0.07, (n, medians[n])
    # without the priors the wand alone fits the corners better than the reference does
    free, free_medians = bundle_adjust(aviary, init, hub, use_priors=False)
    assert np.median(list(free_medians.values())) < np.median(list(medians.values())) - 0.05
    rel_hub = relative_pose_differences(free, aviary.rig_from_cam_ref, anchor=hub)
    assert max(rel_hub[n][0] for n in CAMERAS if n != "cam0") < 35.0


# ---------------------------------------------------------------------------------------------


def _table(title: str, rel: dict[str, tuple[float, float]], extra: dict[str, str]) -> str:
    lines = [f"{title}", "| camera | mm | deg | |", "|---|---|---|---|"]
    for n in CAMERAS:
        lines.append(f"| {n} | {rel[n][0]:.1f} | {rel[n][1]:.3f} | {extra.get(n, '')} |")
    return "\n".join(lines)


def main() -> int:
    if not DATA.is_dir():
        print(f"no data at {DATA}")
        return 1
    aviary = load_aviary()
    ref = aviary.rig_from_cam_ref
    pri = {n: p.world_from_cam for n, p in aviary.priors.items()}
    print(_table("camera_poses.yaml priors vs reference, relative to cam0",
                 relative_pose_differences(pri, ref, "cam0"), {}))  # fmt: skip
    sig = np.array([p.sigmas for p in aviary.priors.values()])
    print(f"prior sigmas: rotation {np.degrees(sig[:, :3]).min():.4f}-"
          f"{np.degrees(sig[:, :3]).max():.4f} deg, position {1e3 * sig[:, 3:].min():.2f}-"
          f"{1e3 * sig[:, 3:].max():.2f} mm")  # fmt: skip
    wand_ids = set(aviary.wand.ids.tolist())
    wall = {c.name: {int(i) for r in c.frames for i in r.ids} - wand_ids for c in aviary.cams}
    print("wall tags seen by cam0:", len(wall["cam0"]), "shared with:",
          {n: len(wall["cam0"] & w) for n, w in wall.items() if n != "cam0"})  # fmt: skip
    errs = reference_reprojection_px(aviary)
    print("reference reprojection median px:", {n: round(float(np.median(e)), 3) for n, e in
                                                errs.items()})  # fmt: skip
    est, used, hub = pnp_chain_baseline(aviary)
    print(_table("PnP chain vs reference, relative to cam0", relative_pose_differences(
        est, ref, "cam0"), {n: f"{used[n]} frames" for n in used}))  # fmt: skip
    print(_table(f"PnP chain vs reference, relative to {hub}",
                 relative_pose_differences(est, ref, hub), {}))  # fmt: skip
    for use_priors in (True, False):
        ba, med = bundle_adjust(aviary, est, hub, use_priors)
        tag = "with camera_poses.yaml priors" if use_priors else "wand only (no priors)"
        extra = {n: f"median {med[n]:.3f} px" for n in med}
        print(_table(f"GTSAM BA {tag}, relative to cam0",
                     relative_pose_differences(ba, ref, "cam0"), extra))  # fmt: skip
        print(_table(f"GTSAM BA {tag}, relative to {hub}",
                     relative_pose_differences(ba, ref, hub), {}))  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
