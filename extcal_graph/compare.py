"""Cross-validation of calibration results: are two results' camera poses the same within their
reported covariances? (docs/compare.md; the command: extcal_graph/tools/compare_cli.py)

Poses are compared relative to a reference camera that both results determine, so the world
frame's own choice (marker map, reference camera, ground) drops out. Per camera k, with the
result JSON's `world_from_cam` T_k and its marginal covariance S_k (GTSAM Pose3 tangent,
[rx ry rz tx ty tz], body frame):

    T_rk = T_r^-1 T_k,   S_rk = Ad(T_kr) S_r Ad(T_kr)^T + S_k      (T_kr = T_rk^-1)
    delta = Log(T_rk^A^-1 T_rk^B),   S_delta = S_rk^A + S_rk^B + sum_p (u_p^B - u_p^A)(..)^T
    d^2 = delta^T S_delta^-1 delta   ~ chi-square(6) if both covariances are honest

S_k is the covariance without the consider parts (`error_budget.covariance_without_consider`);
the inputs both results hold fixed (one rig: the same intrinsics and marker map) enter through
their per-parameter one-sigma shifts u_p of the relative pose (`error_budget.shifts`): an
error that moves both results alike cancels in the difference, one that moves them differently
(a tag that only one result's views rest on) does not (docs/compare.md).

The JSON holds per-camera marginals only, so the cross-covariance of the reference and camera k
inside one result is taken as zero (exact when the reference camera is that result's world:
`world.frame` = reference_camera); the two results are independent recordings (or disjoint parts
of one), so A and B add. S_delta is first order in delta (terms of relative size |delta|: 0.02
for a 1 deg difference are neglected).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import gtsam
import numpy as np
from scipy.stats import chi2

from extcal_graph.errors import ConfigError, InputError
from extcal_graph.geometry import invert_pose, rotation_angle_deg

DOF = 6
CONFIDENCE = 0.99
CHI2_THRESHOLD = float(chi2.ppf(CONFIDENCE, DOF))  # 16.81
FIX_RESULT = "give result JSON files written by extcal-graph (docs/output-json.md)"


@dataclass(frozen=True)
class CameraPose:
    """One camera of a result: world_from_cam and its 6x6 marginal (None: not determined)."""

    world_from_cam: np.ndarray
    covariance: np.ndarray | None  # without the consider parts (measurement noise only)
    # per considered parameter (intrinsics, tag placement) the one-sigma shift of the pose
    shifts: dict[str, np.ndarray] = field(default_factory=dict)


@dataclass(frozen=True)
class CalibrationPoses:
    """The cameras of one result JSON and the camera its world is (if it is one)."""

    path: Path
    cameras: dict[str, CameraPose]
    world_camera: str | None


@dataclass(frozen=True)
class CameraDifference:
    """Camera `name` relative to `reference`: B minus A."""

    name: str
    reference: str
    trans_diff_mm: float  # |t_rk^B - t_rk^A|, in the reference camera's frame
    rot_diff_deg: float  # angle of R_rk^A^T R_rk^B
    delta: np.ndarray  # Log(T_rk^A^-1 T_rk^B), [rad x3, m x3]
    cov_a: np.ndarray  # S_rk^A (6x6)
    cov_b: np.ndarray  # S_rk^B (6x6)
    cov_shared: np.ndarray  # what the inputs both hold fixed add (shared_input_covariance)
    mahalanobis: float  # sqrt(d^2) under cov_a + cov_b + cov_shared
    mahalanobis_a: float  # under cov_a + cov_shared ("has the rig moved since A?", B exact)
    mahalanobis_b: float  # under cov_b + cov_shared
    sigma_trans_mm: float  # predicted sigma of the translation difference: sqrt(tr S_tt)
    sigma_rot_deg: float  # predicted sigma of the rotation difference: sqrt(tr S_rr)

    @property
    def consistent(self) -> bool:
        """Inside chi-square(6)'s 99 % quantile."""
        return self.mahalanobis**2 <= CHI2_THRESHOLD

    @property
    def trans_ratio(self) -> float:
        """|translation difference| / its predicted sigma (about 1 if the sigmas are honest)."""
        return self.trans_diff_mm / self.sigma_trans_mm

    @property
    def rot_ratio(self) -> float:
        return self.rot_diff_deg / self.sigma_rot_deg


@dataclass(frozen=True)
class Comparison:
    """Result B against result A, every camera both determine besides the reference."""

    a: Path
    b: Path
    reference: str
    cameras: list[CameraDifference]
    only_in_one: list[str]  # cameras not determined by both results

    @property
    def share_consistent(self) -> float:
        return float(np.mean([c.consistent for c in self.cameras])) if self.cameras else math.nan

    @property
    def median_trans_ratio(self) -> float:
        return float(np.median([c.trans_ratio for c in self.cameras])) if self.cameras else math.nan

    @property
    def median_rot_ratio(self) -> float:
        return float(np.median([c.rot_ratio for c in self.cameras])) if self.cameras else math.nan


def _matrix(path: Path, name: str, key: str, value: object, shape: tuple[int, int]) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float).reshape(shape)
    except (TypeError, ValueError):
        arr = None
    if arr is None or not np.all(np.isfinite(arr)):
        raise InputError(
            path,
            f"camera {name!r}: `{key}` is not a {shape[0]}x{shape[1]} matrix of numbers",
            FIX_RESULT,
        )
    return arr


def load_result(path: str | Path) -> CalibrationPoses:
    """The camera poses and covariances of a result JSON; InputError naming the file."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(path, "does not exist", "check the path") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(path, f"cannot be read ({exc})", FIX_RESULT) from None
    except json.JSONDecodeError as exc:
        raise InputError(path, f"not valid JSON ({exc})", FIX_RESULT) from None
    if not isinstance(doc, dict) or doc.get("schema") != "extcal-graph/result":
        raise InputError(path, "is not an extcal-graph result (no schema extcal-graph/result)",
                         FIX_RESULT)  # fmt: skip
    cams = doc.get("cameras")
    if not isinstance(cams, dict) or not cams:
        raise InputError(path, "holds no cameras", FIX_RESULT)
    out = {}
    for name, c in cams.items():
        if not isinstance(c, dict) or c.get("world_from_cam") is None:
            continue  # a camera the run could not place
        T = _matrix(path, name, "world_from_cam", c["world_from_cam"], (4, 4))  # noqa: N806
        # the covariance without the intrinsics' and the map's consider parts: results of one
        # rig share those errors, they do not show in a difference (docs/compare.md)
        budget = c.get("error_budget")
        key = "covariance"
        cov = c.get("covariance")
        if isinstance(budget, dict) and budget.get("covariance_without_consider") is not None:
            key, cov = (
                "error_budget.covariance_without_consider",
                budget["covariance_without_consider"],
            )
        cov = None if cov is None else _matrix(path, name, key, cov, (6, 6))
        shifts = budget.get("shifts") if isinstance(budget, dict) else None
        shifts = {
            str(p): _matrix(path, name, f"error_budget.shifts.{p}", v, (1, 6))[0]
            for p, v in (shifts.items() if isinstance(shifts, dict) else ())
        }
        out[str(name)] = CameraPose(T, cov, shifts)
    world = doc.get("world") or {}
    ref = world.get("reference_camera") if world.get("frame") == "reference_camera" else None
    return CalibrationPoses(path, out, ref if ref in out else None)


def relative_pose(
    world_from_ref: np.ndarray, cov_ref: np.ndarray, world_from_cam: np.ndarray, cov_cam: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(ref_from_cam, its 6x6 covariance in cam's body frame); the two inputs uncorrelated."""
    ref_from_cam = invert_pose(world_from_ref) @ world_from_cam
    ad = gtsam.Pose3(invert_pose(ref_from_cam)).AdjointMap()  # Ad(cam_from_ref)
    return ref_from_cam, ad @ cov_ref @ ad.T + cov_cam


def shared_input_covariance(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> np.ndarray:
    """The covariance the inputs both results hold fixed (one rig: the same intrinsics, the
    same map) add to the difference B - A of a relative pose: sum over the parameters of
    (u_B - u_A)(u_B - u_A)^T, u the parameter's one-sigma shift of that result's relative pose
    (zero where a result does not hold the parameter). An error that moves both results alike
    cancels; one that moves only one (a tag only one half sees) does not."""
    out = np.zeros((6, 6))
    for p in set(a) | set(b):
        d = b.get(p, np.zeros(6)) - a.get(p, np.zeros(6))
        out += np.outer(d, d)
    return out


def relative_shifts(
    ref: CameraPose, cam: CameraPose, ref_from_cam: np.ndarray
) -> dict[str, np.ndarray]:
    """Each parameter's one-sigma shift of ref_from_cam (body frame of cam): the camera's own
    shift less the reference's carried over, u = xi_cam - Ad(cam_from_ref) xi_ref."""
    ad = gtsam.Pose3(invert_pose(ref_from_cam)).AdjointMap()
    zero = np.zeros(6)
    return {
        p: cam.shifts.get(p, zero) - ad @ ref.shifts.get(p, zero)
        for p in set(ref.shifts) | set(cam.shifts)
    }


def _mahalanobis(delta: np.ndarray, cov: np.ndarray) -> float:
    try:
        return float(math.sqrt(max(0.0, float(delta @ np.linalg.solve(cov, delta)))))
    except np.linalg.LinAlgError:
        return math.inf


def compare_cameras(
    a: CalibrationPoses, b: CalibrationPoses, reference: str | None = None
) -> Comparison:
    """Every camera both results determine (pose and covariance), relative to `reference`
    (default: the camera A's world is, if B determines it too; else the first shared camera)."""
    determined = [set(n for n, c in r.cameras.items() if c.covariance is not None) for r in (a, b)]
    shared = [n for n in a.cameras if n in determined[0] & determined[1]]
    if reference is None:
        for cand in (a.world_camera, b.world_camera, *shared):
            if cand in shared:
                reference = cand
                break
    if reference is None:
        raise InputError(
            b.path,
            f"shares no camera with a pose and covariance with {a.path}",
            "compare results of the same rig (camera names must match)",
        )
    if reference not in shared:
        raise ConfigError(
            None,
            f"reference camera {reference!r} is not determined by both results",
            f"choose one of {', '.join(shared)}",
        )
    ra, rb = a.cameras[reference], b.cameras[reference]
    diffs = []
    for name in shared:
        if name == reference:
            continue
        ca, cb = a.cameras[name], b.cameras[name]
        Ta, Sa = relative_pose(ra.world_from_cam, ra.covariance, ca.world_from_cam, ca.covariance)  # noqa: N806
        Tb, Sb = relative_pose(rb.world_from_cam, rb.covariance, cb.world_from_cam, cb.covariance)  # noqa: N806
        delta = np.asarray(gtsam.Pose3.Logmap(gtsam.Pose3(invert_pose(Ta) @ Tb)), dtype=float)
        s_shared = shared_input_covariance(relative_shifts(ra, ca, Ta), relative_shifts(rb, cb, Tb))
        S = Sa + Sb + s_shared  # noqa: N806
        diffs.append(
            CameraDifference(
                name=name,
                reference=reference,
                trans_diff_mm=1e3 * float(np.linalg.norm(Tb[:3, 3] - Ta[:3, 3])),
                rot_diff_deg=rotation_angle_deg(Ta[:3, :3].T @ Tb[:3, :3]),
                delta=delta,
                cov_a=Sa,
                cov_b=Sb,
                cov_shared=s_shared,
                mahalanobis=_mahalanobis(delta, S),
                mahalanobis_a=_mahalanobis(delta, Sa + s_shared),
                mahalanobis_b=_mahalanobis(delta, Sb + s_shared),
                sigma_trans_mm=1e3 * math.sqrt(float(np.trace(S[3:, 3:]))),
                sigma_rot_deg=math.degrees(math.sqrt(float(np.trace(S[:3, :3])))),
            )
        )
    names = set(a.cameras) | set(b.cameras)
    return Comparison(a.path, b.path, reference, diffs, sorted(names - set(shared)))


def compare_files(paths: list[str | Path], reference: str | None = None) -> list[Comparison]:
    """Every later file against the first (A = paths[0]); at least two paths."""
    if len(paths) < 2:
        raise ConfigError(None, "needs at least two result files", "give A.json B.json [...]")
    results = [load_result(p) for p in paths]
    return [compare_cameras(results[0], r, reference) for r in results[1:]]


# ----------------------------------------------------------------------------- sweeps


@dataclass(frozen=True)
class JobPose:
    """One job's pose of a camera relative to the sweep's reference camera, against the
    consensus of the other jobs."""

    job: Path
    ref_from_cam: np.ndarray
    covariance: np.ndarray  # 6x6, body frame of ref_from_cam
    trans_diff_mm: float  # |t - t_consensus|
    rot_diff_deg: float
    mahalanobis: float  # under this job's covariance + the consensus's
    in_consensus: bool  # one of the jobs the consensus is made of

    @property
    def moved(self) -> bool:
        """Outside chi-square(6)'s 99 % quantile of the other jobs' consensus."""
        return self.mahalanobis**2 > CHI2_THRESHOLD


@dataclass(frozen=True)
class SweepCamera:
    """One camera over the jobs of a sweep."""

    name: str
    reference: str
    consensus: np.ndarray  # ref_from_cam, information-weighted over the consistent jobs
    jobs: list[JobPose]

    @property
    def spread_trans_mm(self) -> float:
        """RMS over the jobs of |t - t_consensus|."""
        return float(np.sqrt(np.mean([j.trans_diff_mm**2 for j in self.jobs])))

    @property
    def spread_rot_deg(self) -> float:
        return float(np.sqrt(np.mean([j.rot_diff_deg**2 for j in self.jobs])))


@dataclass(frozen=True)
class SweepSummary:
    reference: str
    jobs: list[Path]
    cameras: list[SweepCamera]
    not_compared: list[str]  # cameras not determined by every job

    @property
    def flagged(self) -> list[tuple[str, Path]]:
        return [(c.name, j.job) for c in self.cameras for j in c.jobs if j.moved]


def _fuse(poses: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """Information-weighted mean of poses (4x4, 6x6 body-frame covariance) on the tangent space
    at the running mean (Gauss-Newton, 3 steps); its covariance (sum of informations)^-1."""
    mean = poses[0][0]
    infos = [np.linalg.inv(cov) for _, cov in poses]
    info_sum = np.sum(infos, axis=0)
    for _ in range(3):
        g = np.sum(
            [
                w @ np.asarray(gtsam.Pose3.Logmap(gtsam.Pose3(invert_pose(mean) @ T)))
                for (T, _), w in zip(poses, infos, strict=True)
            ],
            axis=0,
        )
        mean = mean @ gtsam.Pose3.Expmap(np.linalg.solve(info_sum, g)).matrix()
    return mean, np.linalg.inv(info_sum)


def _job_pose(job: Path, T: np.ndarray, S: np.ndarray, others: list, inside: bool) -> JobPose:  # noqa: N803
    mean, cov = _fuse(others)
    delta = np.asarray(gtsam.Pose3.Logmap(gtsam.Pose3(invert_pose(mean) @ T)), dtype=float)
    return JobPose(
        job=job,
        ref_from_cam=T,
        covariance=S,
        trans_diff_mm=1e3 * float(np.linalg.norm(T[:3, 3] - mean[:3, 3])),
        rot_diff_deg=rotation_angle_deg(mean[:3, :3].T @ T[:3, :3]),
        mahalanobis=_mahalanobis(delta, S + cov),
        in_consensus=inside,
    )


def sweep_camera(name: str, reference: str, jobs: list[Path], poses: list) -> SweepCamera:
    """One camera over the jobs. The consensus starts from every job; the job furthest from the
    consensus of the others leaves it while it is outside chi-square(6) 99 % (at least two jobs
    stay), so one moved camera does not drag the consensus towards itself. Every job is then
    judged against the consensus of the others (itself left out)."""
    keep = list(range(len(jobs)))
    while len(keep) > 2:
        rows = [
            _job_pose(jobs[i], *poses[i], [poses[k] for k in keep if k != i], True) for i in keep
        ]
        worst = max(range(len(rows)), key=lambda r: rows[r].mahalanobis)
        if not rows[worst].moved:
            break
        keep.pop(worst)
    out = [
        _job_pose(jobs[i], *poses[i], [poses[k] for k in keep if k != i] or [poses[i]], i in keep)
        for i in range(len(jobs))
    ]
    return SweepCamera(name, reference, _fuse([poses[k] for k in keep])[0], out)


def sweep_results(paths: list[Path], reference: str | None = None) -> SweepSummary:
    """Every job's per-camera pose relative to a reference camera every job determines, the
    spread over the jobs and each job's Mahalanobis distance to the consensus of the others."""
    if len(paths) < 3:
        raise ConfigError(None, "a sweep summary needs at least three results",
                          "give three or more result files, or a multirun folder")  # fmt: skip
    results = [load_result(p) for p in paths]
    determined = [{n for n, c in r.cameras.items() if c.covariance is not None} for r in results]
    shared = [n for n in results[0].cameras if all(n in d for d in determined)]
    if reference is None:
        worlds = [r.world_camera for r in results if r.world_camera in shared]
        reference = worlds[0] if worlds else (shared[0] if shared else None)
    if reference is None or reference not in shared:
        raise ConfigError(
            None,
            "no reference camera with a pose and covariance in every job"
            if reference is None
            else f"reference camera {reference!r} is not determined by every job",
            f"choose one of {', '.join(shared)}" if shared else "sweep results of one rig",
        )
    cameras = []
    for name in shared:
        if name == reference:
            continue
        poses = [
            relative_pose(r.cameras[reference].world_from_cam, r.cameras[reference].covariance,
                          r.cameras[name].world_from_cam, r.cameras[name].covariance)
            for r in results
        ]  # fmt: skip
        cameras.append(sweep_camera(name, reference, list(paths), poses))
    names = set().union(*(r.cameras for r in results))
    return SweepSummary(reference, list(paths), cameras, sorted(names - set(shared)))


def multirun_results(folder: Path) -> list[Path]:
    """The result.json of every job of a Hydra multirun folder, in job order."""
    jobs = sorted((p for p in folder.iterdir() if p.is_dir() and p.name.isdigit()),
                  key=lambda p: int(p.name))  # fmt: skip
    found = [p / "result.json" for p in jobs if (p / "result.json").is_file()]
    if not found:
        raise InputError(
            folder,
            "holds no job folders with a result.json",
            "give a multirun folder (multirun/<date>/<time>) or result files",
        )
    return found
