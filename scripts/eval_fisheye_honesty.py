#!/usr/bin/env python3
"""Fisheye rig accuracy and sigma honesty (issue 16 item 9): the rendered box seen by 4
equidistant `camera.fisheye_1080p` cameras turned so that it lands 0 / 25 / 40 / 50 deg off their
axes (the rig of tests/test_fisheye.py), over seeds, calibrated; per camera the pose error
against the truth and z = error / sigma per world axis. Also, per off-axis bin, the detected
corners' systematic raw-image error (mean over the frames) against their true projection
(cv2.fisheye.projectPoints). Prints Markdown.

    uv run python scripts/eval_fisheye_honesty.py --seeds 1 2 3 4 5 6 7 8   # the default render
    uv run python scripts/eval_fisheye_honesty.py --seeds 1 2 3 4 5 6 7 8 --supersample 3 5 7 9
"""

from __future__ import annotations

import argparse

import numpy as np

from extcal_graph.bench.harness import calibrate_and_compare, render_and_observe
from extcal_graph.camera import fisheye_1080p
from extcal_graph.geometry import make_pose, rodrigues
from extcal_graph.markers import box_marker_map
from extcal_graph.pipeline import PipelineConfig
from extcal_graph.sim.render import default_supersample
from extcal_graph.sim.rig import default_rig
from extcal_graph.undistort import distort_pixels

YAWS_DEG = (0.0, 25.0, -40.0, 50.0)
THETA_BINS_DEG = ((0, 15), (15, 30), (30, 45), (45, 70))


def run_seed(seed: int, supersample: int | None, realism: str, frames: int) -> tuple[list, list]:
    """(rows (err mm, err deg, z_trans (3,), z_rot (3,)) per camera, corner rows (theta deg,
    systematic raw error px) per seen tag corner)."""
    mm = box_marker_map()
    rig = default_rig(mm, len(YAWS_DEG), seed)
    for cam, yaw in zip(rig.cameras, YAWS_DEG, strict=True):
        cam.intrinsics = fisheye_1080p()
        turn = make_pose(rodrigues(np.radians([0.0, yaw, 0.0])), np.zeros(3))
        cam.world_from_cam = cam.world_from_cam @ turn
    cfg = PipelineConfig()
    sess, obs = render_and_observe(
        mm, rig, frames, seed, cfg, (), realism=realism, supersample=supersample
    )
    corner_rows = []
    lens = fisheye_1080p()
    refined = [int(f.corner_refined.sum()) for c in obs for f in c.frames]
    total = [int(f.corner_refined.size) for c in obs for f in c.frames]
    for c in obs:
        truth = sess.truth.corners_px[c.name]
        per: dict = {}
        for f in c.frames:
            raw = distort_pixels(f.corners_px.reshape(-1, 2), lens).reshape(-1, 4, 2)
            for i, mid in enumerate(f.ids):
                for k in range(4):
                    per.setdefault((int(mid), k), []).append(raw[i, k] - truth[int(mid)][k])
        for (mid, k), errs in per.items():
            off = np.linalg.norm(truth[mid][k] - [lens.cx, lens.cy]) / lens.fx  # f-theta
            corner_rows.append((np.degrees(off), float(np.linalg.norm(np.mean(errs, axis=0)))))
    corner_rows.append((-1.0, sum(refined) / max(sum(total), 1)))  # the refined share
    _, _, cams = calibrate_and_compare(obs, mm, sess.truth.world_from_cam, cfg)
    rows = []
    for cmp in cams:
        c, e = cmp.camera, cmp.errors
        if e is None:
            rows.append(None)
            continue
        rows.append((
            e.trans_err_mm, e.rot_err_deg,
            np.asarray(e.trans_err_axes_mm) / c.marginal.sigma_trans_mm,
            np.asarray(e.rot_err_axes_deg) / c.marginal.sigma_rot_deg,
        ))  # fmt: skip
    return rows, corner_rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4, 5, 6, 7, 8])
    ap.add_argument(
        "--supersample", type=int, nargs="+", default=[None],
        help="render anti-aliasing n (default: the simulator's, chosen from the lens)",
    )  # fmt: skip
    ap.add_argument("--realism", default="ideal")
    ap.add_argument("--frames", type=int, default=3)
    a = ap.parse_args(argv)
    print(f"seeds {a.seeds}, realism {a.realism}, {a.frames} frames, yaws {YAWS_DEG} deg\n")
    for ss in a.supersample:
        rows, corners = [], []
        for seed in a.seeds:
            r, cr = run_seed(seed, ss, a.realism, a.frames)
            rows += [(seed, i, x) for i, x in enumerate(r)]
            corners += cr
        ok = [x for _, _, x in rows if x is not None]
        zt = np.array([x[2] for x in ok])
        zr = np.array([x[3] for x in ok])
        rms = lambda z: np.sqrt(np.mean(z**2, axis=0))  # noqa: E731
        label = ss if ss is not None else f"{default_supersample(fisheye_1080p())} (the default)"
        print(f"## supersample {label}: {len(ok)}/{len(rows)} cameras solved\n")
        print(f"- max error {max(x[0] for x in ok):.2f} mm / {max(x[1] for x in ok):.4f} deg")
        print(f"- RMS z per axis: trans {np.round(rms(zt), 2)}, rot {np.round(rms(zr), 2)}")
        print(f"- pooled RMS z: trans {rms(zt.ravel()):.2f}, rot {rms(zr.ravel()):.2f}")
        worst = max(((s, i, x) for s, i, x in rows if x is not None),
                    key=lambda t: max(np.abs(t[2][2]).max(), np.abs(t[2][3]).max()))  # fmt: skip
        print(f"- worst |z|: seed {worst[0]} cam{worst[1]} (yaw {YAWS_DEG[worst[1]]}): trans "
              f"{np.round(worst[2][2], 1)}, rot {np.round(worst[2][3], 1)}")  # fmt: skip
        for pos in range(len(YAWS_DEG)):
            zz = [x for _, i, x in rows if i == pos and x is not None]
            zpt, zpr = np.array([x[2] for x in zz]), np.array([x[3] for x in zz])
            print(
                f"  - yaw {YAWS_DEG[pos]:+.0f}: RMS z trans {np.round(rms(zpt), 2)}, "
                f"rot {np.round(rms(zpr), 2)}; max {max(x[0] for x in zz):.2f} mm"
            )
        c = np.array(corners)
        print(
            f"- corners refined by the edge fit: {c[c[:, 0] < 0, 1].mean():.4f} per seed mean, "
            f"min {c[c[:, 0] < 0, 1].min():.4f}"
        )
        c = c[c[:, 0] >= 0]
        print("\n| off-axis (deg) | corners | systematic raw error RMS (px) | p90 | max |")
        print("|---|---|---|---|---|")
        for lo, hi in THETA_BINS_DEG:
            m = c[(c[:, 0] >= lo) & (c[:, 0] < hi), 1]
            if len(m):
                print(
                    f"| {lo}-{hi} | {len(m)} | {np.sqrt(np.mean(m**2)):.3f} | "
                    f"{np.percentile(m, 90):.3f} | {m.max():.3f} |"
                )
        print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
