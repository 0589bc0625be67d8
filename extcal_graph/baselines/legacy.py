"""The seed's per-camera calibration (the "old method") and the variants towards the graph.

The old method, as the seed ran it, per camera and independently of the others:
1. take the LATEST frame with a valid detection (a tag of the marker map);
2. `cv2.solvePnP` (default SOLVEPNP_ITERATIVE) on all corners of every map tag in that frame;
3. refine the pose with `scipy.optimize.minimize(method="L-BFGS-B")` over a 6-vector
   (rotation vector, translation offsets) bounded to +-5 deg / +-5 cm per component; the cost
   is the sum of plain squared depth residuals (measured Z at the tag pixels minus the Z of the
   pose's tag plane along the same ray): no robust loss, no weighting, no depth scale, and the
   corners play no part in the refinement.

The 6-vector perturbs PnP's cam_from_world: R = Rodrigues(dr) R_pnp, t = t_pnp + dt (metres,
camera frame). No analytic gradient is passed (scipy's finite differences).

Variants keep the same optimiser and bounds and change one ingredient at a time:
`loss` (Huber / soft-L1 on residuals in depth sigmas), `confidence_weighting` (each residual
divided by the graph's depth sigma model k z^2 (1 + confidence / c)) and `frame` ("best": the
frame with the highest quality score instead of the latest).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace

import cv2
import numpy as np
from scipy.optimize import minimize

from extcal_graph.collect import frame_quality
from extcal_graph.depth_samples import DepthSamplingConfig, median_depth_5x5
from extcal_graph.geometry import (
    invert_pose,
    make_pose,
    pinhole_pixels,
    project_points,
    transform_points,
)
from extcal_graph.markers import MarkerMap, tag_planes
from extcal_graph.observations import CameraObservations, FrameObservation


@dataclass(frozen=True)
class LegacyConfig:
    frame: str = "latest"  # latest | best
    refine_depth: bool = True  # False: stop after PnP
    loss: str = "linear"  # linear (the seed: plain squares) | huber | soft_l1
    robust_k: float = 2.0  # robust threshold, in depth sigmas
    confidence_weighting: bool = False
    depth_sigma_k_per_m: float = 0.001  # sigma_z = k z^2 (1 + confidence / confidence_scale)
    depth_confidence_scale: float = 25.0
    rot_bound_deg: float = 5.0
    trans_bound_m: float = 0.05
    min_depth_samples: int = 6


#: The variant matrix of docs/benchmarks.md, in order from the seed to the graph.
VARIANTS: dict[str, LegacyConfig] = {
    "old_pnp_only": LegacyConfig(refine_depth=False),
    "old": LegacyConfig(),
    "robust": LegacyConfig(loss="huber"),
    "robust_conf": LegacyConfig(loss="huber", confidence_weighting=True),
    "robust_conf_best": LegacyConfig(loss="huber", confidence_weighting=True, frame="best"),
}


@dataclass
class LegacyCameraResult:
    """One camera's outcome. status: ok | at_bound | not_converged | no_detection |
    pnp_failed | no_depth (the PnP pose is kept when the refinement cannot run)."""

    name: str
    world_from_cam: np.ndarray | None
    pnp_world_from_cam: np.ndarray | None
    frame_index: int
    status: str
    message: str = ""
    iterations: int = 0
    evaluations: int = 0
    n_corners: int = 0
    n_depth_samples: int = 0
    fit_rmse_before_m: float | None = None  # RMSE of the frame's depth residuals at the PnP pose
    fit_rmse_after_m: float | None = None
    wall_s: float = 0.0

    @property
    def solved(self) -> bool:
        return self.world_from_cam is not None


def _map_detections(f: FrameObservation, corners_by_id: dict[int, np.ndarray]) -> list[int]:
    return [i for i, t in enumerate(f.ids) if int(t) in corners_by_id]


def _correspondences(
    f: FrameObservation, corners_by_id: dict[int, np.ndarray], det: list[int]
) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) map corners and (N, 2) their pixels, of the frame's detections `det`."""
    obj = np.concatenate([corners_by_id[int(f.ids[i])] for i in det])
    img = np.concatenate([f.corners_px[i] for i in det])
    return obj, img


def _pnp(obj: np.ndarray, img: np.ndarray, K: np.ndarray) -> np.ndarray | None:
    """cam_from_world by cv2.solvePnP (ITERATIVE) on 3D-2D corner pairs."""
    try:
        ok, rvec, tvec = cv2.solvePnP(
            obj.reshape(-1, 1, 3).astype(np.float64),
            img.reshape(-1, 1, 2).astype(np.float64),
            K,
            None,
        )
    except cv2.error:
        return None
    if not ok:
        return None
    if not (np.all(np.isfinite(rvec)) and np.all(np.isfinite(tvec))):
        return None
    # no cheirality or reprojection check: the seed took whatever solvePnP returned
    return make_pose(cv2.Rodrigues(rvec)[0], tvec.reshape(3))


def _reprojection_rmse(obj: np.ndarray, img: np.ndarray, K: np.ndarray, cfw: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((project_points(K, cfw, obj) - img) ** 2, axis=1))))


def select_frame(
    cam: CameraObservations, marker_map: MarkerMap, how: str
) -> tuple[int | None, np.ndarray | None, int]:
    """(position in cam.frames, PnP cam_from_world, corners used) of the frame the method uses.

    latest: the last frame with a map tag whose PnP succeeds. best: of all such frames, the one
    with the highest frame_quality(corners, sharpness, valid depth) / (1 + PnP RMSE / 0.5 px),
    the score the graph's best-K selection uses.
    """
    cbi = marker_map.corners_by_id()
    K = cam.intrinsics.K
    if how not in ("latest", "best"):
        raise ValueError(f"frame must be 'latest' or 'best', got {how!r}")
    order = range(len(cam.frames) - 1, -1, -1)
    best: tuple[float, int, np.ndarray, int] | None = None
    for pos in order:
        f = cam.frames[pos]
        det = _map_detections(f, cbi)
        if not det:
            continue
        obj, img = _correspondences(f, cbi, det)
        n = len(obj)
        cfw = _pnp(obj, img, K)
        if cfw is None:
            continue
        if how == "latest":
            return pos, cfw, n
        rmse = _reprojection_rmse(obj, img, K, cfw)
        score = frame_quality(n, f.blur_px, f.valid_depth_ratio) / (1.0 + rmse / 0.5)
        if best is None or score > best[0]:
            best = (score, pos, cfw, n)
    if best is None:
        return None, None, 0
    return best[1], best[2], best[3]


@dataclass
class _DepthProblem:
    rays: np.ndarray  # (P, 3) K^-1 [u v 1], r_z = 1
    n_world: np.ndarray  # (P, 3) tag plane normal
    d_world: np.ndarray  # (P,)
    z_meas: np.ndarray  # (P,)
    sigma: np.ndarray  # (P,) residual scale (1 for the plain seed cost)

    def predicted_z(self, cam_from_world: np.ndarray) -> np.ndarray:
        """Z along each ray where it meets its tag plane, for a camera pose."""
        R, t = cam_from_world[:3, :3], cam_from_world[:3, 3]
        n_c = self.n_world @ R.T  # plane normal in the camera frame
        d_c = self.d_world - n_c @ t
        with np.errstate(divide="ignore", invalid="ignore"):
            return -d_c / np.einsum("ij,ij->i", n_c, self.rays)


def _depth_problem(
    f: FrameObservation, cam: CameraObservations, marker_map: MarkerMap, cfg: LegacyConfig
) -> _DepthProblem:
    planes = tag_planes(marker_map.corners_by_id())
    d = f.depth
    keep = np.isin(d.tag_ids, list(planes)) & np.isfinite(d.depth_m) & (d.depth_m > 0)
    uv, z, tags, conf = d.uv_px[keep], d.depth_m[keep], d.tag_ids[keep], d.confidence[keep]
    rays = np.column_stack([uv, np.ones(len(uv))]) @ np.linalg.inv(cam.intrinsics.K).T
    n = np.array([planes[int(t)][0] for t in tags]).reshape(-1, 3)
    off = np.array([planes[int(t)][1] for t in tags], dtype=float)
    if cfg.loss == "linear" and not cfg.confidence_weighting:
        sigma = np.ones(len(z))
    elif cfg.confidence_weighting:
        sigma = cfg.depth_sigma_k_per_m * z**2 * (1.0 + conf / cfg.depth_confidence_scale)
    else:  # robust without weighting: one sigma for the whole frame, at its median depth
        zm = float(np.median(z)) if len(z) else 1.0
        sigma = np.full(len(z), cfg.depth_sigma_k_per_m * zm**2)
    return _DepthProblem(rays, n, off, z, sigma)


def _robust_cost(e: np.ndarray, loss: str, k: float) -> float:
    if loss == "linear":
        return float(np.sum(e**2))
    a = np.abs(e)
    if loss == "huber":
        return float(np.sum(np.where(a <= k, e**2, 2.0 * k * a - k * k)))
    if loss == "soft_l1":
        return float(np.sum(2.0 * k * k * (np.sqrt(1.0 + (e / k) ** 2) - 1.0)))
    raise ValueError(f"loss must be linear, huber or soft_l1, got {loss!r}")


def _perturbed(cfw0: np.ndarray, x: np.ndarray) -> np.ndarray:
    R = cv2.Rodrigues(np.asarray(x[:3], dtype=np.float64))[0] @ cfw0[:3, :3]
    return make_pose(R, cfw0[:3, 3] + x[3:])


def _rmse(r: np.ndarray) -> float | None:
    r = r[np.isfinite(r)]
    return float(np.sqrt(np.mean(r**2))) if len(r) else None


def legacy_calibrate_camera(
    cam: CameraObservations, marker_map: MarkerMap, cfg: LegacyConfig | None = None
) -> LegacyCameraResult:
    """The old method (or a variant, see LegacyConfig) on one camera's observations."""
    cfg = cfg or LegacyConfig()
    t0 = time.perf_counter()
    pos, cfw0, n_corners = select_frame(cam, marker_map, cfg.frame)
    if pos is None:
        any_tag = any(_map_detections(f, marker_map.corners_by_id()) for f in cam.frames)
        status = "pnp_failed" if any_tag else "no_detection"
        msg = "solvePnP failed on every frame" if any_tag else "no frame shows a map tag"
        return LegacyCameraResult(
            cam.name, None, None, -1, status, msg, wall_s=time.perf_counter() - t0
        )
    f = cam.frames[pos]
    pnp_T = invert_pose(cfw0)
    res = LegacyCameraResult(
        cam.name, pnp_T, pnp_T, f.frame_index, "ok", "PnP only", n_corners=n_corners
    )
    prob = _depth_problem(f, cam, marker_map, cfg)
    res.n_depth_samples = len(prob.z_meas)
    res.fit_rmse_before_m = _rmse(prob.z_meas - prob.predicted_z(cfw0))
    if not cfg.refine_depth:
        res.wall_s = time.perf_counter() - t0
        return res
    if res.n_depth_samples < cfg.min_depth_samples:
        res.status, res.message = "no_depth", f"{res.n_depth_samples} valid depth samples"
        res.wall_s = time.perf_counter() - t0
        return res

    def cost(x: np.ndarray) -> float:
        e = (prob.z_meas - prob.predicted_z(_perturbed(cfw0, x))) / prob.sigma
        e = np.where(np.isfinite(e), e, 1e3)  # a ray parallel to its plane: large, finite
        return _robust_cost(e, cfg.loss, cfg.robust_k)

    rb, tb = math.radians(cfg.rot_bound_deg), cfg.trans_bound_m
    bounds = [(-rb, rb)] * 3 + [(-tb, tb)] * 3
    opt = minimize(cost, np.zeros(6), method="L-BFGS-B", bounds=bounds)
    cfw = _perturbed(cfw0, opt.x)
    res.world_from_cam = invert_pose(cfw)
    res.iterations, res.evaluations = int(opt.nit), int(opt.nfev)
    res.message = str(opt.message)
    res.fit_rmse_after_m = _rmse(prob.z_meas - prob.predicted_z(cfw))
    limit = np.array([rb] * 3 + [tb] * 3)
    if np.any(np.abs(opt.x) >= limit * (1.0 - 1e-6)):
        res.status = "at_bound"
    elif not opt.success:
        res.status = "not_converged"
    res.wall_s = time.perf_counter() - t0
    return res


def legacy_calibrate(
    observations: Sequence[CameraObservations],
    marker_map: MarkerMap,
    cfg: LegacyConfig | None = None,
) -> list[LegacyCameraResult]:
    """Every camera on its own (the old method has no joint step)."""
    return [legacy_calibrate_camera(c, marker_map, cfg) for c in observations]


def depth_verify_rmse_m(
    cam: CameraObservations,
    world_from_cam: np.ndarray | None,
    marker_map: MarkerMap,
    tag_ids: Sequence[int] | None = None,
    cfg: DepthSamplingConfig | None = None,
) -> float | None:
    """The seed's depth check: measured depth (5x5 median of the camera's verify frame) at the
    projected map corners vs the Z the pose predicts, RMSE in metres (None: no depth map).
    Same measure as the graph's `depth_verify` (extcal_graph/graph/calibrate.py)."""
    if world_from_cam is None or cam.verify_depth_m is None:
        return None
    cbi = marker_map.corners_by_id()
    ids = sorted(cbi) if tag_ids is None else sorted(int(t) for t in tag_ids if int(t) in cbi)
    if not ids:
        return None
    pc = transform_points(invert_pose(world_from_cam), np.concatenate([cbi[t] for t in ids]))
    pc = pc[pc[:, 2] > 1e-6]
    K = cam.intrinsics.K
    uv = pinhole_pixels(K, pc)
    h, w = cam.verify_depth_m.shape
    inside = (uv[:, 0] >= 0) & (uv[:, 0] <= w - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= h - 1)
    z = median_depth_5x5(cam.verify_depth_m, uv[inside], cfg or DepthSamplingConfig())
    ok = np.isfinite(z)
    if not ok.any():
        return None
    return float(np.sqrt(np.mean((z[ok] - pc[inside][ok, 2]) ** 2)))


def variant(name: str, **changes) -> LegacyConfig:
    """A named variant of VARIANTS with some fields changed."""
    return replace(VARIANTS[name], **changes)
