"""Checks of a finished static-object run that no single factor can see (issue 17):

- `object_moved` (fails the camera's gates): the object (or the camera) was bumped during the
  recording. Each frame's own PnP pose of the camera, on the map tags most frames see together,
  is split at every frame; when the median poses before and after the best split differ by more
  than STILL_SIGMAS x the camera's solved sigma (Mahalanobis, of the rotation or of the camera
  centre) and by more than STEP_SCATTER x the step's own noise (from the frame-to-frame
  scatter), the camera fails with "the object moved at about frame N". When
  OBJECT_MOVED_CAMERAS or more cameras fail so at about one frame (within MOVED_FRAMES), it
  was the object, not one camera, that moved: every other camera with frames before and after
  fails too (its own step may hide in its frame-to-frame scatter).
- `target_moving` (fails the camera's gates): the target moves between frames (a hand-held
  board or wand run without target.moving=true): the camera's per-frame PnP poses (frames with
  >= 2 map tags) fall into MOVING_MIN_PLACES or more places MOVING_MM / MOVING_DEG apart and no
  place holds half of them; the static solve would keep one place's frames and drop the rest.
- `tag_off_map` (fails the gates of every camera that sees the tag): one tag of the object
  does not sit where the marker map says (a tag moved on the box, a map error). For each
  camera that sees >= 3 map tags, each tag in turn is left out: the camera's pose from the
  others (all frames) predicts it, and when the median offset of its centre exceeds
  TAG_OFF_MAP x what the noise and the map's stated placement allow - the other tags' own RMS
  residual of that fit (never below TAG_FLOOR_PX) and the placement sigma (consider.tag_sigma_mm,
  the map's metadata or its default; docs/method.md "Error budget") at the tag's distance, in
  quadrature - the tag is off the map (a tag within its stated placement is not). Its rigid
  offset is what the camera's pose and noise level otherwise absorb (docs/reliability.md,
  section 3).
- `level_above_rig` (fails the camera's gates): the camera's residuals, in units of their known
  scales (graph/edges.py tag_unit_rms), are more than LEVEL_ABOVE_RIG x the median of the
  rig's other cameras (>= 2 others; never below TAG_FLOOR_PX): something only this camera sees
  does not fit (a tag off the map that it sees with one other tag only, where no tag can be
  left out; its intrinsics), and its own noise level, estimated from those residuals, would
  otherwise absorb it.
- `identical_cameras` (a warning): two cameras with identical images, or poses equal within
  their noise (one recording copied under two names).
- `no_valid_depth` (a warning): depth maps were recorded but not one value on the tags was
  usable (NaN / <= 0 / inf / out of range / above the confidence threshold).

Plain data; the JSON is built in report/json_out.py. Called once after the gates
(extcal_graph/cli.py `run`).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import gtsam
import numpy as np

from extcal_graph.gates import GateResult
from extcal_graph.geometry import invert_pose, make_pose, project_points, rotation_angle_deg
from extcal_graph.graph.consider import ConsiderConfig, map_sigma
from extcal_graph.graph.result import CalibrationResult, CameraResult, DepthVerify
from extcal_graph.markers import MarkerMap
from extcal_graph.observations import CameraObservations

log = logging.getLogger(__name__)

STILL_SIGMAS = 3.0  # a step beyond this many solved sigmas fails the camera
STEP_SCATTER = 5.0  # ...and beyond this many sigmas of the step's own noise (frame scatter)
MIN_STILL_FRAMES = 4  # frames with the usual tag set needed to test stillness
IDENTICAL_SIGMAS = 3.0  # two poses closer than this (Mahalanobis, summed covariances)
MOVING_MM = 50.0  # two frame poses (camera centres in the target's frame) this far apart, or
MOVING_DEG = 3.0  # this much rotation apart, are two places of the target
MOVING_MIN_PLACES = 3  # a bumped object takes 2 places; a moving target many
OBJECT_MOVED_CAMERAS = 2  # cameras that see the step at one frame: the object moved
MOVED_FRAMES = 1  # "one frame": their step frames this close
TAG_OFF_MAP = 4.0  # a left-out tag's centre offset over the other tags' RMS residual
TAG_FLOOR_PX = 0.1  # that RMS never taken below this (rendered rigs fit to ~0.03 px)
TAG_MIN_TAGS = 3  # tags a camera must see to leave one out (two still pose it)
LEVEL_ABOVE_RIG = 5.0  # a camera's level over the rig's others' median (real rigs: <= 3x)


@dataclass
class RunCheck:
    # object_moved | target_moving | tag_off_map | level_above_rig | identical_cameras |
    # no_valid_depth
    kind: str
    cameras: list[str]
    message: str
    fails_gate: bool = False
    frame: int | None = None  # object_moved: the first frame after the step
    values: dict | None = None  # the measured numbers behind the message


# The depth effect and unit check of a run (computed by depth_effect.py, which runs a
# second solve); plain data here so report/ can read them.


@dataclass
class DepthEffect:
    """One camera: the joint (corners + depth) pose against the corners-only pose."""

    changed_pose: bool | None  # None: not determined (reason)
    change_sigmas: float | None  # Mahalanobis distance under the depth-free covariance
    delta_rotation_deg: float | None
    delta_translation_mm: float | None  # the camera centre's displacement
    verify_without_depth: DepthVerify  # depth_verify at the depth-free pose
    verify_with_depth: DepthVerify  # depth_verify at the joint pose (= depth_verify.after)
    depth_samples: int  # the camera's depth samples in the joint graph
    sigma_rot_deg_without_depth: list[float] | None = None
    sigma_trans_mm_without_depth: list[float] | None = None
    reason: str = ""

    @property
    def rmse_reduction_m(self) -> float | None:
        a, b = self.verify_without_depth.rmse_m, self.verify_with_depth.rmse_m
        return None if a is None or b is None else a - b


@dataclass
class UnitCheck:
    """The seed's unit diagnostic of one camera's depth."""

    status: str  # healthy | mismatch | inconclusive | no_depth | not_checked
    median_depth_m: float | None  # median of the sampled depth values
    rmse_m: float | None  # sampled depth vs predicted Z, no range limit
    n_valid: int
    reason: str = ""


def run_checks(
    observations: Sequence[CameraObservations],
    marker_map: MarkerMap,
    result: CalibrationResult,
    gates: dict[str, GateResult],
    moving_target: bool = False,
    use_depth: bool = True,
    map_refined: bool = False,
    consider: ConsiderConfig | None = None,
) -> list[RunCheck]:
    """Every check; failing ones are added to `gates` (in place); each is logged.
    map_refined (graph.refine_tag_poses): the solve moved the tags, so `tag_off_map`, which
    judges them against `marker_map`, does not run; consider: the run's consider settings
    (the map's placement sigma `tag_off_map` allows; None: the defaults)."""
    obs = {o.name: o for o in observations}
    checks: list[RunCheck] = []
    if not moving_target:
        corners_by_id = marker_map.corners_by_id()
        for cam in result.cameras:
            o = obs.get(cam.name)
            if o is None:
                continue
            c = _target_moving(o, cam, corners_by_id) or _stillness(o, cam, corners_by_id)
            if c is not None:
                checks.append(c)
        checks += _object_moved_for_all(checks, observations, result)
        if not map_refined:
            place_mm = map_sigma(marker_map, consider or ConsiderConfig()).tag_sigma_mm
            checks += _tags_off_map(observations, result, corners_by_id, place_mm)
        checks += _levels_above_rig(result, {n for c in checks if c.fails_gate for n in c.cameras})
        checks += _identical_cameras(observations, result)
    if use_depth:
        checks += [c for o in observations if (c := _no_valid_depth(o)) is not None]
    for c in checks:
        (log.error if c.fails_gate else log.warning)("%s", c.message)
        if c.fails_gate:
            for name in c.cameras:
                g = gates.get(name)
                if g is not None:
                    g.failed.append(c.message)
                    g.passed = False
    return checks


# ----------------------------------------------------------------------------- stillness


def _frame_pose(K: np.ndarray, obj: np.ndarray, img: np.ndarray) -> np.ndarray | None:
    """world_from_cam of one frame by PnP (SQPnP, then Levenberg-Marquardt refinement)."""
    try:
        ok, rvec, tvec = cv2.solvePnP(obj, img, K, None, flags=cv2.SOLVEPNP_SQPNP)
        if not ok:
            return None
        rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, None, rvec, tvec)
    except cv2.error:
        return None
    if not (np.all(np.isfinite(rvec)) and np.all(np.isfinite(tvec))):
        return None
    return invert_pose(make_pose(cv2.Rodrigues(rvec)[0], tvec.reshape(3)))


def _frame_poses(
    o: CameraObservations, corners_by_id, tags_of
) -> tuple[list[int], list[np.ndarray]]:
    """(frame indices, world_from_cam) of the frames whose PnP on the tags `tags_of(frame)`
    picks (indices into f.ids; None: skip the frame) succeeds."""
    index, poses = [], []
    for f in o.frames:
        keep = tags_of(f)
        if keep is None:
            continue
        obj = np.concatenate([corners_by_id[int(f.ids[i])] for i in keep]).astype(np.float64)
        img = np.concatenate([f.corners_px[i] for i in keep]).astype(np.float64)
        T = _frame_pose(o.intrinsics.K, obj, img)
        if T is not None:
            index.append(f.frame_index)
            poses.append(T)
    return index, poses


def _stillness(o: CameraObservations, cam: CameraResult, corners_by_id) -> RunCheck | None:
    if cam.marginal is None or len(o.frames) < MIN_STILL_FRAMES:
        return None
    sets = [frozenset(int(t) for t in f.ids if int(t) in corners_by_id) for f in o.frames]
    core = _core_tags(sets)
    if core is None:
        return None

    def on_core(f) -> list[int] | None:  # the frames that see every core tag, on those tags
        keep = [i for i, t in enumerate(f.ids) if int(t) in core]
        return keep if {int(f.ids[i]) for i in keep} == core else None

    index, poses = _frame_poses(o, corners_by_id, on_core)
    if len(poses) < MIN_STILL_FRAMES:
        return None
    order = np.argsort(index)
    index = [index[i] for i in order]
    poses = [poses[i] for i in order]
    ref = poses[0]
    # tangent coordinates about the first frame: [rx ry rz] (rad), camera centre (m)
    xi = np.array([np.asarray(gtsam.Rot3.Logmap(gtsam.Rot3(ref[:3, :3].T @ T[:3, :3])))
                   for T in poses])  # fmt: skip
    # the camera centre in the first frame's camera axes: the solved covariance's body frame
    centre = np.array([ref[:3, :3].T @ (T[:3, 3] - ref[:3, 3]) for T in poses])
    cov = cam.marginal.covariance
    inv_r = np.linalg.pinv(cov[:3, :3])
    inv_t = np.linalg.pinv(cov[3:, 3:])
    n = len(poses)

    def step(a: np.ndarray, s: int, centre_of=np.mean) -> np.ndarray:
        return centre_of(a[s:], 0) - centre_of(a[:s], 0)

    def sigmas(s: int, centre_of=np.mean) -> float:
        """The step in solved sigmas: Mahalanobis of rotation and of centre, the larger."""
        r, t = step(xi, s, centre_of), step(centre, s, centre_of)
        return math.sqrt(max(float(r @ inv_r @ r), float(t @ inv_t @ t), 0.0))

    # the step's place: the split with the largest mean step weighted by sqrt(s (n - s) / n)
    # (the change-point statistic); its size: the medians on either side
    s = max(range(1, n), key=lambda k: math.sqrt(k * (n - k) / n) * sigmas(k))
    d_rot = float(np.degrees(np.linalg.norm(step(xi, s, np.median))))
    d_t = 1e3 * float(np.linalg.norm(step(centre, s, np.median)))
    score = sigmas(s, np.median)
    # the step against its own noise: one frame's scatter from the frame-to-frame differences
    # (median: the step itself is one of them; a difference of two frames has sqrt(2) x the
    # scatter), times sqrt(1/n1 + 1/n2) for the two groups, x 1.25 for medians, not means
    step_r = np.degrees(np.linalg.norm(np.diff(xi, axis=0), axis=1))
    step_t = 1e3 * np.linalg.norm(np.diff(centre, axis=0), axis=1)
    scatter_r = float(np.median(step_r)) / math.sqrt(2.0)
    scatter_t = float(np.median(step_t)) / math.sqrt(2.0)
    group = 1.25 * math.sqrt(1.0 / s + 1.0 / (n - s))
    z = max(d_rot / max(scatter_r * group, 1e-12), d_t / max(scatter_t * group, 1e-12))
    beyond_noise = z > STEP_SCATTER
    if score <= STILL_SIGMAS or not beyond_noise:
        return None
    frame = int(index[s])
    values = {"rotation_deg": d_rot, "camera_centre_mm": d_t, "sigmas": score,
              "frames_before": s, "frames_after": len(poses) - s,
              "frame_scatter_deg": scatter_r, "frame_scatter_mm": scatter_t,
              "step_noise_sigmas": z}  # fmt: skip
    msg = (
        f"{cam.name}: the object (or this camera) moved at about frame {frame}: the camera's "
        f"pose relative to the object changes by {d_rot:.2f} deg / {d_t:.1f} mm between the "
        f"{s} frames before and the {len(poses) - s} after ({score:.0f} x the solved sigma); "
        "record again without touching the object or the cameras, or calibrate from the frames "
        f"before it (collect.max_frames={frame})"
    )
    return RunCheck("object_moved", [cam.name], msg, True, frame, values)


def _object_moved_for_all(
    checks: list[RunCheck], observations: Sequence[CameraObservations], result: CalibrationResult
) -> list[RunCheck]:
    """The object moved when several cameras see the step at about one frame: fail the rest."""
    moved = [c for c in checks if c.kind == "object_moved" and c.frame is not None]
    if len(moved) < OBJECT_MOVED_CAMERAS:
        return []
    frames = sorted(c.frame for c in moved)
    frame = frames[len(frames) // 2]
    near = [c for c in moved if abs(c.frame - frame) <= MOVED_FRAMES]
    if len(near) < OBJECT_MOVED_CAMERAS:
        return []
    named = {n for c in checks for n in c.cameras}
    by = [n for c in near for n in c.cameras]
    obs = {o.name: o for o in observations}
    out = []
    for cam in result.cameras:
        o = obs.get(cam.name)
        if cam.name in named or o is None or cam.world_from_cam is None:
            continue
        idx = [f.frame_index for f in o.frames]
        if not idx or min(idx) >= frame or max(idx) < frame:
            continue  # no frames on one side of the step
        msg = (
            f"{cam.name}: the object moved at about frame {frame} ({', '.join(by)} see the step; "
            "this camera's own frames do not show it above their scatter, but it sees the same "
            "object): record again without touching the object, or calibrate from the frames "
            f"before it (collect.max_frames={frame})"
        )
        values = {"seen_by": by, "frame": frame}
        out.append(RunCheck("object_moved", [cam.name], msg, True, frame, values))
    return out


def _target_moving(o: CameraObservations, cam: CameraResult, corners_by_id) -> RunCheck | None:
    """The target takes many places in this camera's frames: a moving target in a static run."""

    def mapped(f) -> list[int] | None:  # one tag alone may flip (planar ambiguity): not a place
        keep = [i for i, t in enumerate(f.ids) if int(t) in corners_by_id]
        return keep if len(keep) >= 2 else None

    index, poses = _frame_poses(o, corners_by_id, mapped)
    places: list[list[int]] = []  # greedy: a frame joins the first place it is close to
    for k, T in enumerate(poses):
        for p in places:
            R = poses[p[0]]
            d_mm = 1e3 * float(np.linalg.norm(T[:3, 3] - R[:3, 3]))
            if d_mm <= MOVING_MM and rotation_angle_deg(R[:3, :3].T @ T[:3, :3]) <= MOVING_DEG:
                p.append(k)
                break
        else:
            places.append([k])
    n = len(poses)
    if len(places) < MOVING_MIN_PLACES or 2 * max(len(p) for p in places) >= n:
        return None
    first = [poses[p[0]] for p in places]
    far_mm = max(1e3 * float(np.linalg.norm(a[:3, 3] - b[:3, 3])) for a in first for b in first)
    far_deg = max(rotation_angle_deg(a[:3, :3].T @ b[:3, :3]) for a in first for b in first)
    values = {"places": len(places), "frames_posed": n, "largest_place_frames":
              max(len(p) for p in places), "max_apart_mm": far_mm, "max_apart_deg": far_deg,
              "first_frames": [int(index[p[0]]) for p in places][:10]}  # fmt: skip
    msg = (
        f"{cam.name}: the target moves between frames: in {n} frames its pose takes "
        f"{len(places)} places up to {far_mm:.0f} mm / {far_deg:.0f} deg apart (a static object "
        f"stays in one); the static solve keeps one place and drops the rest. A hand-held board "
        "or wand: set target.moving=true; a static object: it was moved while recording, "
        "record again without touching it"
    )
    return RunCheck("target_moving", [cam.name], msg, True, None, values)


def _core_tags(sets: list[frozenset]) -> frozenset | None:
    """The set of >= 2 map tags seen together in the most frames (ties: the larger set), when
    at least MIN_STILL_FRAMES frames see it: tags that come and go are left out, so each
    frame's pose is fitted to the same corners."""
    cands = {s for s in sets if len(s) >= 2}
    cands |= {a & b for a in cands for b in cands if len(a & b) >= 2}
    best = max(cands, key=lambda c: (sum(c <= s for s in sets), len(c)), default=None)
    if best is None or sum(best <= s for s in sets) < MIN_STILL_FRAMES:
        return None
    return best


# ----------------------------------------------------------------------------- tag off map


def _used_tags(o: CameraObservations, cam: CameraResult, corners_by_id) -> list[int]:
    """The map tags the camera's solve used (its per-tag residuals), else all it saw."""
    seen = {int(t) for f in o.frames for t in f.ids if int(t) in corners_by_id}
    used = set(cam.tag_rmse_px) if cam.tag_rmse_px else seen
    return sorted(seen & used)


def _left_out_offsets(
    o: CameraObservations, tags: list[int], corners_by_id, place_mm: float
) -> dict:
    """tag -> (median centre offset px, the other tags' RMS residual px, the placement sigma
    place_mm per axis in px at the tag's distance) with the tag left out."""
    K = o.intrinsics.K
    out = {}
    for t in tags:
        obj, img, t_img = [], [], []
        for f in o.frames:
            for i, tid in enumerate(int(x) for x in f.ids):
                if tid == t:
                    t_img.append(f.corners_px[i])
                elif tid in tags:
                    obj.append(corners_by_id[tid])
                    img.append(f.corners_px[i])
        if not t_img or not obj:
            continue
        obj_m = np.concatenate(obj).astype(np.float64)
        img_px = np.concatenate(img).astype(np.float64)
        T = _frame_pose(K, obj_m, img_px)
        if T is None:
            continue
        cam_from_obj = invert_pose(T)
        rest = img_px - project_points(K, cam_from_obj, obj_m)
        pred = project_points(K, cam_from_obj, corners_by_id[t])
        offset = np.median(np.stack(t_img) - pred[None], axis=0)  # (4, 2) over frames
        centre_z_m = (cam_from_obj[:3, :3] @ corners_by_id[t].mean(axis=0) + cam_from_obj[:3, 3])[2]
        focal_px = 0.5 * (K[0, 0] + K[1, 1])
        out[t] = (
            float(np.linalg.norm(offset.mean(axis=0))),
            float(np.sqrt(np.mean(np.sum(rest**2, axis=1)))),
            float(focal_px * place_mm * 1e-3 / max(centre_z_m, 1e-6)),
        )
    return out


def _tags_off_map(
    observations: Sequence[CameraObservations],
    result: CalibrationResult,
    corners_by_id,
    place_mm: float,
) -> list[RunCheck]:
    obs = {o.name: o for o in observations}
    seen_by: dict[int, list[str]] = {}
    flagged: dict[int, list[tuple[str, float, float, float]]] = {}
    for cam in result.cameras:
        o = obs.get(cam.name)
        if o is None or cam.world_from_cam is None:
            continue
        tags = _used_tags(o, cam, corners_by_id)
        for t in tags:
            seen_by.setdefault(t, []).append(cam.name)
        if len(tags) < TAG_MIN_TAGS:
            continue
        for t, (off_px, rest_px, place_px) in _left_out_offsets(
            o, tags, corners_by_id, place_mm
        ).items():
            # the centre offset's 2-D norm: sqrt(2) x the per-axis placement sigma
            allowed_px = math.hypot(max(rest_px, TAG_FLOOR_PX), math.sqrt(2.0) * place_px)
            ratio = off_px / allowed_px
            if ratio > TAG_OFF_MAP:
                flagged.setdefault(t, []).append((cam.name, off_px, rest_px, ratio))
    out = []
    for t, hits in sorted(flagged.items()):
        name, off_px, rest_px, ratio = max(hits, key=lambda h: h[3])
        cams = seen_by[t]
        msg = (
            f"tag {t} does not sit where the marker map says: with it left out, {name}'s pose "
            f"from its other tags puts it {off_px:.2f} px off ({ratio:.1f} x what those tags' "
            f"{rest_px:.2f} px RMS residual and the map's {place_mm:g} mm placement sigma allow; "
            f"limit {TAG_OFF_MAP:g}"
            + (f"; also {', '.join(h[0] for h in hits if h[0] != name)}" if len(hits) > 1 else "")
            + f"); it biases {', '.join(cams)}: re-measure the object, remove the tag from the "
            "map, or refine the tags (graph.refine_tag_poses=true)"
        )
        values = {"tag": t, "offset_px": off_px, "rest_rmse_px": rest_px, "ratio": ratio,
                  "placement_sigma_mm": place_mm,
                  "cameras_flagging": [h[0] for h in hits]}  # fmt: skip
        out.append(RunCheck("tag_off_map", cams, msg, True, None, values))
    return out


def _unit_level(cam: CameraResult) -> float | None:
    """The camera's residual level: RMS of its tags' unit RMS (tag_rmse_px)."""
    v = [x for x in (cam.tag_rmse_px or {}).values() if np.isfinite(x)]
    return float(np.sqrt(np.mean(np.square(v)))) if v else None


def _levels_above_rig(result: CalibrationResult, failed: set[str]) -> list[RunCheck]:
    """Cameras whose residual level is far above the rig's other cameras' (not yet failed)."""
    levels = {c.name: lv for c in result.cameras if c.world_from_cam is not None
              and (lv := _unit_level(c)) is not None}  # fmt: skip
    out = []
    for name, level in levels.items():
        others = [v for n, v in levels.items() if n != name]
        if len(others) < 2 or name in failed:
            continue
        ref = max(float(np.median(others)), TAG_FLOOR_PX)
        ratio = level / ref
        if ratio <= LEVEL_ABOVE_RIG:
            continue
        cam = next(c for c in result.cameras if c.name == name)
        tags = ", ".join(str(t) for t in sorted(cam.tag_rmse_px or {}))
        msg = (
            f"{name}: its residuals are {ratio:.1f} x the rig's other cameras' ({level:.2f} vs "
            f"{ref:.2f} px in units of their known scales; limit {LEVEL_ABOVE_RIG:g}): something "
            f"only this camera sees does not fit: a tag off the marker map (it sees {tags}), "
            "its intrinsics, or an object that moved; re-measure the object or check the "
            "camera's intrinsics"
        )
        values = {"level_px": level, "rig_median_px": ref, "ratio": ratio}
        out.append(RunCheck("level_above_rig", [name], msg, True, None, values))
    return out


# ----------------------------------------------------------------------------- identical


def _identical_cameras(
    observations: Sequence[CameraObservations], result: CalibrationResult
) -> list[RunCheck]:
    obs = {o.name: o for o in observations}
    cams = [c for c in result.cameras if c.world_from_cam is not None]
    out = []
    for i, a in enumerate(cams):
        for b in cams[i + 1 :]:
            ia, ib = obs.get(a.name), obs.get(b.name)
            same_image = (
                ia is not None and ib is not None and ia.verify_image is not None
                and ib.verify_image is not None and ia.verify_image.shape == ib.verify_image.shape
                and np.array_equal(ia.verify_image, ib.verify_image)
            )  # fmt: skip
            sigmas = _pose_distance_sigmas(a, b)
            if not same_image and (sigmas is None or sigmas >= IDENTICAL_SIGMAS):
                continue
            dT = invert_pose(a.world_from_cam) @ b.world_from_cam
            d_t = 1e3 * float(np.linalg.norm(dT[:3, 3]))
            why = "identical images" if same_image else "the same pose"
            msg = (
                f"{a.name} and {b.name} have {why} ({d_t:.2f} mm / "
                f"{rotation_angle_deg(dT[:3, :3]):.3f} deg apart"
                + (f", {sigmas:.1f} sigmas" if sigmas is not None else "")
                + "): two cameras cannot stand in one place; is one recording listed twice or "
                "copied under another name? Check source.path"
            )
            out.append(RunCheck("identical_cameras", [a.name, b.name], msg,
                                values={"translation_mm": d_t, "sigmas": sigmas,
                                        "identical_images": same_image}))  # fmt: skip
    return out


def _pose_distance_sigmas(a: CameraResult, b: CameraResult) -> float | None:
    if a.marginal is None or b.marginal is None:
        return None
    dT = invert_pose(a.world_from_cam) @ b.world_from_cam
    xi = np.asarray(gtsam.Pose3.Logmap(gtsam.Pose3(dT)))
    # both covariances in a's body frame (b's rotated by the adjoint of a_from_b)
    ad = np.asarray(gtsam.Pose3(dT).AdjointMap())
    cov = a.marginal.covariance + ad @ b.marginal.covariance @ ad.T
    try:
        d2 = float(xi @ np.linalg.solve(cov, xi))
    except np.linalg.LinAlgError:
        return None
    return math.sqrt(d2) if d2 >= 0 and math.isfinite(d2) else None


# ----------------------------------------------------------------------------- depth


def _no_valid_depth(o: CameraObservations) -> RunCheck | None:
    # valid_depth_ratio is a number for every frame that had a depth map (NaN without one)
    had_depth = o.verify_depth_m is not None or any(
        math.isfinite(f.valid_depth_ratio) for f in o.frames
    )
    if not had_depth or any(len(f.depth) for f in o.frames) or not o.n_detections:
        return None
    what = ""
    values: dict = {}
    d = o.verify_depth_m
    if d is not None and d.size:
        with np.errstate(invalid="ignore"):
            values = {"nan": float(np.isnan(d).mean()), "inf": float(np.isinf(d).mean()),
                      "zero_or_negative": float((d <= 0).mean())}  # fmt: skip
        parts = [f"{100 * v:.0f} % {k.replace('_', ' ')}" for k, v in values.items() if v > 0]
        what = f" (frame {o.verify_frame_index}: {', '.join(parts) or 'values out of range'})"
    msg = (
        f"{o.name}: the recording has depth but not one depth value on the tags is usable"
        f"{what}: this camera is calibrated from its corners alone; check the depth export "
        "(metres, invalid = NaN) and depth.confidence_threshold"
    )
    return RunCheck("no_valid_depth", [o.name], msg, values=values)
