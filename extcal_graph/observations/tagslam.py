"""Readers for a TagSLAM data set: the body/tag layout (tagslam.yaml), the camera pose priors
(camera_poses.yaml) and TagSLAM's result as /tf messages in a bag (reference.bag).

TagSLAM poses are written as `position` (or `center`) and `rotation` (or `rotvec`, an angle-axis
vector, radians); a pose of X under body B maps points in X into B (`body_from_x`). In /tf a
transform parent -> child is likewise `parent_from_child`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from extcal_graph.errors import InputError
from extcal_graph.geometry import invert_pose, make_pose, pose_error, rodrigues, transform_points
from extcal_graph.markers import MarkerFace, MarkerMap
from extcal_graph.observations.detections import (
    APRILTAG_TO_OPENCV_CORNERS,
    decompressed_path,
    open_bag_reader,
)
from extcal_graph.sources.kalibr_yaml import load_yaml

TF_TYPES = ("tf2_msgs/msg/TFMessage", "tf/msg/tfMessage")
STATIC_TOLERANCE_M = 1e-6  # a "static" transform may not move more than this between messages


def apriltag_object_corners_m(size_m: float) -> np.ndarray:
    """Corners (4, 3) of a tag in its own frame in the detector's (and TagSLAM's) order:
    (-s/2,-s/2), (s/2,-s/2), (s/2,s/2), (-s/2,s/2), +z out of the tag towards the viewer."""
    h = size_m / 2.0
    return np.array([[-h, -h, 0.0], [h, -h, 0.0], [h, h, 0.0], [-h, h, 0.0]])


def tagslam_tag_corners_m(size_m: float) -> np.ndarray:
    """Corners (4, 3) of a tag in its own frame in our order TL, TR, BR, BL (OpenCV's labels),
    i.e. the detector-order corners permuted by APRILTAG_TO_OPENCV_CORNERS."""
    return apriltag_object_corners_m(size_m)[list(APRILTAG_TO_OPENCV_CORNERS)]


def _vec3(path: Path, where: str, d: object) -> np.ndarray:
    if not isinstance(d, Mapping) or not all(k in d for k in "xyz"):
        raise InputError(path, f"{where}: expected a mapping with x, y, z", "write x:, y:, z:")
    try:
        v = np.array([float(d[k]) for k in "xyz"])
    except (TypeError, ValueError) as exc:
        raise InputError(path, f"{where}: x, y, z must be numbers", "fix the values") from exc
    return v


def _pose(path: Path, where: str, d: object) -> np.ndarray:
    """4x4 from a TagSLAM pose block (position|center + rotation|rotvec angle-axis)."""
    if not isinstance(d, Mapping):
        raise InputError(path, f"{where}: pose is not a mapping", "write position: and rotation:")
    pos = d.get("position", d.get("center"))
    rot = d.get("rotation", d.get("rotvec"))
    if pos is None or rot is None:
        raise InputError(
            path, f"{where}: pose needs position (center) and rotation (rotvec)", "add both"
        )
    rotation = rodrigues(_vec3(path, f"{where}.rotation", rot))
    return make_pose(rotation, _vec3(path, f"{where}.position", pos))


def read_tagslam_body(path: str | Path, body: str = "wand") -> MarkerMap:
    """The tags of one TagSLAM body as a MarkerMap (one face per tag, corners in the body frame).

    Tags without a pose (TagSLAM would estimate them) are left out with a warning; the tag size is
    the tag's `size` or the body's `default_tag_size`.
    """
    path = Path(path)
    data = load_yaml(path)
    bodies = data.get("bodies") if isinstance(data, Mapping) else None
    if not isinstance(bodies, list):
        raise InputError(path, "no `bodies:` list", "give a TagSLAM tagslam.yaml")
    found = None
    names = []
    for item in bodies:
        if isinstance(item, Mapping):
            for name, spec in item.items():
                names.append(str(name))
                if str(name) == body:
                    found = spec
    if not isinstance(found, Mapping):
        raise InputError(path, f"no body named '{body}' (bodies: {names})", "pick one of those")
    default_size = found.get("default_tag_size")
    faces, warnings = [], []
    for k, tag in enumerate(found.get("tags") or []):
        where = f"bodies.{body}.tags[{k}]"
        if not isinstance(tag, Mapping) or "id" not in tag:
            raise InputError(path, f"{where}: a tag needs an `id`", "add id:")
        tag_id = int(tag["id"])
        size = tag.get("size", default_size)
        if size is None or float(size) <= 0:
            raise InputError(path, f"{where}: tag {tag_id} has no positive size", "add size:")
        if "pose" not in tag:
            warnings.append(f"tag {tag_id} of body '{body}' has no pose and is left out")
            continue
        body_from_tag = _pose(path, f"{where}.pose", tag["pose"])
        corners_body = transform_points(body_from_tag, tagslam_tag_corners_m(float(size)))
        faces.append(
            MarkerFace(name=f"tag{tag_id}", ids=np.array([tag_id]), corners_m=corners_body[None])
        )
    if not faces:
        raise InputError(path, f"body '{body}' has no tag with a pose", "give the tag poses")
    return MarkerMap(faces=faces, has_face_metadata=True, source=path, warnings=warnings)


@dataclass
class CameraPosePrior:
    """A camera pose given to TagSLAM: world_from_cam and its 6x6 sqrt information (GTSAM
    Pose3 tangent order [rx ry rz tx ty tz], body frame; R^T R = information)."""

    name: str
    world_from_cam: np.ndarray
    sqrt_information: np.ndarray | None

    @property
    def sigmas(self) -> np.ndarray | None:
        """Marginal std devs [rad x3, m x3] in the camera (tangent) frame."""
        if self.sqrt_information is None:
            return None
        info = self.sqrt_information.T @ self.sqrt_information
        return np.sqrt(np.diag(np.linalg.inv(info)))


def read_tagslam_camera_poses(path: str | Path) -> dict[str, CameraPosePrior]:
    """camera_poses.yaml: per camera `pose` (position, rotation angle-axis) and optional `R`
    (36 numbers row-major, the upper-triangular sqrt information)."""
    path = Path(path)
    data = load_yaml(path)
    if not isinstance(data, Mapping) or not data:
        raise InputError(path, "expected one top-level key per camera", "give camera_poses.yaml")
    out = {}
    for name, entry in data.items():
        if not isinstance(entry, Mapping) or "pose" not in entry:
            raise InputError(path, f"camera '{name}' has no `pose`", "add pose: for it")
        pose_block = entry["pose"]
        world_from_cam = _pose(path, f"{name}.pose", pose_block)
        R = pose_block.get("R")
        sqrt_info = None
        if R is not None:
            sqrt_info = np.asarray(R, dtype=float).reshape(-1)
            if sqrt_info.size != 36 or not np.all(np.isfinite(sqrt_info)):
                raise InputError(path, f"{name}.pose.R must have 36 numbers", "fix R or drop it")
            sqrt_info = sqrt_info.reshape(6, 6)
        out[str(name)] = CameraPosePrior(str(name), world_from_cam, sqrt_info)
    return out


# ----------------------------------------------------------------------------------------------
# /tf in a bag


@dataclass
class TfSeries:
    """All messages of one parent -> child transform: stamps (N,) and parent_from_child (N,4,4)."""

    parent: str
    child: str
    timestamps_ns: np.ndarray
    parent_from_child: np.ndarray

    def is_static(self, tol_m: float = STATIC_TOLERANCE_M) -> bool:
        T = self.parent_from_child
        moved = np.abs(T - T[0]).max(initial=0.0)
        return bool(moved <= tol_m)


def _quat_to_matrix(x: float, y: float, z: float, w: float) -> np.ndarray:
    q = np.array([w, x, y, z], dtype=float)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def read_tf_bag(
    bag_path: str | Path, cache_dir: str | Path | None = None
) -> dict[tuple[str, str], TfSeries]:
    """Every transform on /tf-type topics, keyed by (parent, child), leading '/' stripped."""
    shown = Path(bag_path)
    path = decompressed_path(bag_path, cache_dir)
    stamps: dict[tuple[str, str], list[int]] = {}
    poses: dict[tuple[str, str], list[np.ndarray]] = {}
    with open_bag_reader(path) as reader:
        conns = [c for c in reader.connections if c.msgtype in TF_TYPES]
        if not conns:
            raise InputError(shown, "no tf/tfMessage or tf2_msgs/TFMessage topic", "record /tf")
        for conn, _t, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            for tr in msg.transforms:
                key = (tr.header.frame_id.lstrip("/"), tr.child_frame_id.lstrip("/"))
                q, p = tr.transform.rotation, tr.transform.translation
                stamp = int(tr.header.stamp.sec) * 1_000_000_000 + int(tr.header.stamp.nanosec)
                stamps.setdefault(key, []).append(stamp)
                poses.setdefault(key, []).append(
                    make_pose(_quat_to_matrix(q.x, q.y, q.z, q.w), [p.x, p.y, p.z])
                )
    return {
        k: TfSeries(k[0], k[1], np.asarray(stamps[k], np.int64), np.stack(poses[k])) for k in stamps
    }


@dataclass
class TagSlamReference:
    """TagSLAM's result: static cameras in the rig frame, the moving body per frame."""

    rig_frame: str
    body: str
    rig_from_cam: dict[str, np.ndarray]
    timestamps_ns: np.ndarray  # (F,) one per distinct stamp of world -> body
    rig_from_body: np.ndarray  # (F, 4, 4)
    body_from_tag: dict[int, np.ndarray]  # TagSLAM's tag poses on the body
    world_from_rig: np.ndarray

    def body_pose_at(self, timestamp_ns: int) -> np.ndarray | None:
        k = int(np.searchsorted(self.timestamps_ns, timestamp_ns))
        if k < len(self.timestamps_ns) and self.timestamps_ns[k] == timestamp_ns:
            return self.rig_from_body[k]
        return None


def read_tagslam_reference(
    bag_path: str | Path,
    rig_frame: str = "aviary",
    body: str = "wand",
    cache_dir: str | Path | None = None,
) -> TagSlamReference:
    """Camera poses (rig_frame -> camN, must be static) and per-frame body poses from /tf.

    The body's parent (TagSLAM's `map`) is related to rig_frame through the world -> rig
    transform in the same bag (identity in TagSLAM's outputs for a static rig body at the origin).
    """
    shown = Path(bag_path)
    tf = read_tf_bag(bag_path, cache_dir)
    cams = {child: s for (parent, child), s in tf.items() if parent == rig_frame}
    if not cams:
        raise InputError(shown, f"no transforms {rig_frame} -> camera", "check rig_frame")
    moving = [c for c, s in cams.items() if not s.is_static()]
    if moving:
        raise InputError(
            shown,
            f"cameras {moving} move in {rig_frame} (more than {STATIC_TOLERANCE_M} m)",
            "give a reference with static cameras",
        )
    body_series = [s for (parent, child), s in tf.items() if child == body]
    if len(body_series) != 1:
        raise InputError(shown, f"expected one transform -> {body}, got {len(body_series)}", "")
    world = body_series[0].parent
    if (world, rig_frame) in tf:
        link = tf[(world, rig_frame)]
        if not link.is_static():
            raise InputError(shown, f"{world} -> {rig_frame} is not static", "")
        world_from_rig = link.parent_from_child[0]
    elif world == rig_frame:
        world_from_rig = np.eye(4)
    else:
        raise InputError(
            shown, f"no transform {world} -> {rig_frame} to place the body in the rig frame", ""
        )
    series = body_series[0]
    stamps, first = np.unique(series.timestamps_ns, return_index=True)
    rig_from_world = invert_pose(world_from_rig)
    rig_from_body = np.einsum("ij,njk->nik", rig_from_world, series.parent_from_child[first])
    body_from_tag = {}
    for (parent, child), s in tf.items():
        if parent == body and child.startswith("tag_") and child[4:].isdigit():
            body_from_tag[int(child[4:])] = s.parent_from_child[-1]
    return TagSlamReference(
        rig_frame=rig_frame,
        body=body,
        rig_from_cam={c: s.parent_from_child[0] for c, s in sorted(cams.items())},
        timestamps_ns=stamps,
        rig_from_body=rig_from_body,
        body_from_tag=body_from_tag,
        world_from_rig=world_from_rig,
    )


def relative_pose_differences(
    world_from_cam_est: Mapping[str, np.ndarray],
    world_from_cam_ref: Mapping[str, np.ndarray],
    anchor: str = "cam0",
) -> dict[str, tuple[float, float]]:
    """Origin-free comparison: for each camera, (translation mm, rotation deg) between
    anchor_from_cam of the estimate and of the reference."""
    if anchor not in world_from_cam_est or anchor not in world_from_cam_ref:
        raise KeyError(f"anchor camera {anchor!r} missing from the estimate or the reference")
    est0 = invert_pose(world_from_cam_est[anchor])
    ref0 = invert_pose(world_from_cam_ref[anchor])
    out = {}
    for name in sorted(set(world_from_cam_est) & set(world_from_cam_ref)):
        rot_deg, dt_m = pose_error(est0 @ world_from_cam_est[name], ref0 @ world_from_cam_ref[name])
        out[name] = (dt_m * 1000.0, rot_deg)
    return out
