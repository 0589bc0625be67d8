"""Moving target with graph.refine_tag_poses: every tag of the target's map gets a pose
correction, estimated with the calibration under a prior at its map placement.

A hand-built multi-tag target (TagSLAM's wand: four tags on the faces of a bar, placed by hand
in inches) has tag placement errors of a millimetre or so. A view that sees one tag then places
its camera with that tag's error, and cameras seeing different tags disagree: on TagSLAM test_4
two-tag views of the wand fit at 0.22-1.18 px against 0.05-0.13 px for one-tag views
(docs/accuracy.md). Here tag t's corners in the target frame are M_t p (p: the map's corner,
M_t a Pose3, prior I +- graph.tag_prior_sigma_mm / _deg per axis), and the camera in the tag's
frame is M_t^-1 target_from_world world_from_cam. Between passes the map is re-expressed at the
current M_t and the pass solves for an increment D_t (M_t <- D_t M_t), its prior mean M_t^-1 so
that the prior stays on the whole correction. Covariances include the placement uncertainty the
data leave. Only the edge-row model (noise.corner_model=edges) is supported.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import gtsam
import numpy as np

from extcal_graph.errors import ConfigError
from extcal_graph.graph import keys
from extcal_graph.graph.edges import LocalEdges, edge_rows_factor


@dataclass
class MapRefinement:
    """The target map's per-tag corrections M_t (target frame) and their prior."""

    sigma_mm: float
    sigma_deg: float
    corrections: dict[int, np.ndarray] = field(default_factory=dict)  # tag -> M_t (4x4)

    @classmethod
    def create(cls, tag_ids, sigma_mm: float, sigma_deg: float, corner_model: str):
        if corner_model != "edges":
            raise ConfigError(
                None,
                "graph.refine_tag_poses with target.moving needs noise.corner_model=edges "
                f"(got {corner_model})",
                "set noise.corner_model=edges or graph.refine_tag_poses=false",
            )
        if not (sigma_mm > 0 and sigma_deg > 0):
            raise ConfigError(
                None,
                "graph.tag_prior_sigma_mm and graph.tag_prior_sigma_deg must be > 0 "
                f"(got {sigma_mm}, {sigma_deg})",
                "give the tags' placement sigma (defaults 1.0 mm, 0.2 deg)",
            )
        return cls(sigma_mm, sigma_deg, {int(t): np.eye(4) for t in tag_ids})

    def corners(self, corners_by_id: dict[int, np.ndarray]) -> dict[int, np.ndarray]:
        """The map's (4, 3) corners per tag at the current corrections."""
        out = {}
        for tid, c in corners_by_id.items():
            M = self.corrections.get(int(tid), np.eye(4))
            out[tid] = c @ M[:3, :3].T + M[:3, 3]
        return out

    def add_priors(self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values) -> None:
        """Each tag's increment D_t (initial I) with the prior that puts D_t M_t at I."""
        sig = np.r_[np.full(3, np.radians(self.sigma_deg)), np.full(3, self.sigma_mm / 1e3)]
        noise = gtsam.noiseModel.Diagonal.Sigmas(sig)
        for tid, M in self.corrections.items():
            key = keys.tag_pose(tid)
            values.insert(key, gtsam.Pose3())
            graph.add(gtsam.PriorFactorPose3(key, gtsam.Pose3(np.linalg.inv(M)), noise))

    def update(self, values: gtsam.Values) -> None:
        """M_t <- D_t M_t from a solve."""
        for tid in self.corrections:
            key = keys.tag_pose(tid)
            if values.exists(key):
                self.corrections[tid] = values.atPose3(key).matrix() @ self.corrections[tid]

    def summary(self) -> dict[str, dict[str, float]]:
        """Per tag the correction's translation (mm) and rotation (deg)."""
        out = {}
        for tid, M in sorted(self.corrections.items()):
            rot = float(np.degrees(np.linalg.norm(gtsam.Rot3.Logmap(gtsam.Rot3(M[:3, :3])))))
            out[str(tid)] = {"trans_mm": round(float(1e3 * np.linalg.norm(M[:3, 3])), 4),
                             "rot_deg": round(rot, 5)}  # fmt: skip
        return out


def split_by_tag(rows: LocalEdges, corner_tag: np.ndarray) -> dict[int, LocalEdges]:
    """The view's edge rows per tag (corner_tag: the tag id of each of rows.points_m)."""
    out = {}
    for tid in np.unique(corner_tag):
        idx = np.flatnonzero(corner_tag == tid)
        remap = np.full(len(corner_tag), -1)
        remap[idx] = np.arange(len(idx))
        sel = corner_tag[rows.a] == tid
        if not sel.any():
            continue
        out[int(tid)] = LocalEdges(
            rows.points_m[idx], rows.uv_px[idx], remap[rows.a[sel]], remap[rows.b[sel]],
            rows.kind[sel], rows.normal_px[sel], rows.scale[sel],
        )  # fmt: skip
    return out


def tag_edge_factor(
    K: np.ndarray,
    rows: LocalEdges,
    sigma: np.ndarray,
    huber_k: float,
    tag_id: int,
    base_keys: list[int],
    base_pose: Callable[[gtsam.Values], tuple[gtsam.Pose3, Callable]],
) -> gtsam.CustomFactor:
    """One tag's edge rows of a view with the tag's increment D_t: the camera in the tag's
    (refined) frame is D_t^-1 T, T = base_pose's camera in the target frame (its own keys:
    base_keys, e.g. [o_k, x_i] or the motion interpolation's)."""
    d_key = keys.tag_pose(tag_id)

    def camera_pose(values: gtsam.Values):
        T, chain = base_pose(values)
        C = values.atPose3(d_key).inverse().compose(T)
        A = -C.inverse().AdjointMap()
        return C, lambda J: [*chain(J), J @ A]

    return edge_rows_factor(K, rows, sigma, huber_k, [*base_keys, d_key], camera_pose, loss="huber")


def target_camera_pose(o_key: int, x_key: int):
    """(camera in the target frame = o_k x_i, its chain to [o_k, x_i]) as a function of values."""

    def pose(values: gtsam.Values):
        x = values.atPose3(x_key)
        A = x.inverse().AdjointMap()
        return values.atPose3(o_key).compose(x), lambda J: [J @ A, J]

    return pose
