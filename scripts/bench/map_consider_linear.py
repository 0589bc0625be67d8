#!/usr/bin/env python3
"""Why a linear solve does not yet replace the map consider term's re-solves (issues 14 / 18).

The case of tests/test_consider.py::test_moving_target_map_consider_matches_a_re_solve (a 2x2
board, 3 cameras, 30 sets, consider.map=considered at 0.1 mm). For tag1.tz it prints the
one-sigma shift of cam1 and cam2 (translation, um) from:
- the re-solve (graph/consider.py's Levenberg-Marquardt, central difference), at several steps h;
- k Gauss-Newton steps from the solution (central difference), k = 1, 2, 4, 8, as a ratio
  |GN| / |re-solve|;
- a one-sided difference from the solution (the measurement graph's own optimum);
- the measurement graph's cost at the solution and at its own optimum;
- one linear solve dx = -H^-1 dg/dp at the solution, with H the Gauss-Newton Hessian (J^T J of the
  linearised graph) and with the full Hessian (central differences of the exact gradient, the
  linearised graph's gradientAtZero), dg/dp a central difference of that gradient (h = 1e-6).

With --tagslam: on each TagSLAM half (the cache of scripts/bench/real.py), the map term's
covariance per camera (sqrt of the trace, translation mm / rotation mdeg) and its time, from the
re-solves (graph/consider.py) and from the linear solve with the full Hessian (`linear_shifts`
here: the Hessian from central differences of the gradient, hub columns one by one and the other
variables' blocks together; dg/dp with a tenth of the re-solve's step).

    python3 -m uv run python scripts/bench/map_consider_linear.py
    python3 -m uv run python scripts/bench/map_consider_linear.py --tagslam \\
        --cache /tmp/real_cache_mapfast
"""

from __future__ import annotations

import argparse
import pickle
import sys
import time
from pathlib import Path

import gtsam
import numpy as np

from extcal_graph.graph import consider as consider_mod
from extcal_graph.graph.moving import MovingConfig, calibrate_moving
from extcal_graph.sim.moving import grid_board_map, ring_rig, simulate_moving_target


def capture():
    """(solution values, camera keys, consider parameters) of the test's engine run."""
    cap = {}
    orig = consider_mod.consider_shifts

    def spy(values, cam_keys, params):
        cap.update(values=values, cam_keys=cam_keys, params=params)
        return orig(values, cam_keys, params)

    consider_mod.consider_shifts = spy
    consider_mod.linear_shifts = spy
    board = grid_board_map(2, 2)
    obs, _ = simulate_moving_target(board, ring_rig(3, 3), 30, 3)
    cfg = consider_mod.ConsiderConfig(intrinsics="fixed", map="considered", tag_sigma_mm=0.1)
    calibrate_moving(obs, board, MovingConfig(consider=cfg))
    consider_mod.consider_shifts = orig
    return cap["values"], cap["cam_keys"], cap["params"]


def gauss_newton(steps: int):
    def run(graph, start):
        p = gtsam.GaussNewtonParams()
        p.setMaxIterations(steps)
        p.setRelativeErrorTol(0)
        p.setAbsoluteErrorTol(0)
        p.setErrorTol(0)
        return gtsam.GaussNewtonOptimizer(graph, start, p).optimize()

    return run


def converged(graph, start):
    p = gtsam.LevenbergMarquardtParams()
    p.setMaxIterations(50)
    p.setRelativeErrorTol(1e-15)
    p.setAbsoluteErrorTol(1e-16)
    return gtsam.LevenbergMarquardtOptimizer(graph, start, p).optimize()


def main() -> None:
    values, cam_keys, params = capture()
    par = next(q for q in params if q.name == "tag1.tz")

    def tangent(v, key):
        return gtsam.Pose3.Logmap(values.atPose3(key).between(v.atPose3(key)))

    def central(h, solver):
        ends = [solver(*par.factors(s * h)) for s in (1.0, -1.0)]
        scale = par.sigma / (2 * h)
        return {ci: (tangent(ends[0], k) - tangent(ends[1], k)) * scale
                for ci, k in cam_keys.items()}  # fmt: skip

    h0 = min(par.sigma, par.step)
    ref = central(h0, consider_mod._resolve)
    for ci in (1, 2):
        print(f"re-solve h={h0:g}: cam{ci} t [um] {np.round(ref[ci][3:] * 1e6, 2)}")
    for h in (1e-4, 1e-5, 1e-6):
        s = central(h, converged)
        print(f"converged re-solve h={h:g}: cam1 t [um] {np.round(s[1][3:] * 1e6, 2)}, "
              f"cam2 t [um] {np.round(s[2][3:] * 1e6, 2)}")  # fmt: skip
        for k in (1, 2, 4, 8):
            g = central(h, gauss_newton(k))
            ratio = [float(np.linalg.norm(g[ci]) / np.linalg.norm(s[ci])) for ci in (1, 2)]
            print(f"  {k} GN steps / converged: cam1 {ratio[0]:.3f}, cam2 {ratio[1]:.3f}")
    for sign in (1.0, -1.0):
        end = consider_mod._resolve(*par.factors(sign * h0))
        one = {ci: sign * tangent(end, k) * par.sigma / h0 for ci, k in cam_keys.items()}
        err = [float(np.linalg.norm(one[ci] - ref[ci]) / np.linalg.norm(ref[ci])) for ci in (1, 2)]
        print(f"one-sided {sign:+.0f}h: |one-sided - central| / |central| cam1 {err[0]:.3f}, "
              f"cam2 {err[1]:.3f}")  # fmt: skip
    g0, s0 = par.factors(0.0)
    print(f"measurement graph cost: at the solution {g0.error(s0):.8f}, "
          f"at its own optimum {g0.error(converged(g0, s0)):.8f}")  # fmt: skip
    for sign in (1.0, -1.0):
        g, s = par.factors(sign * h0)
        print(f"graph with the tag moved {sign:+.0f}h: cost at the solution {g.error(s):.4f}, "
              f"after 1 GN step {g.error(gauss_newton(1)(g, s)):.4f}, "
              f"optimum {g.error(converged(g, s)):.4f}")  # fmt: skip

    full_hessian_check(par, cam_keys)


def full_hessian_check(par, cam_keys) -> None:
    """The implicit-function shift with the Gauss-Newton and with the full Hessian."""
    g0, s = par.factors(0.0)
    ks = list(s.keys())
    zero = s.zeroVectors()
    off, n = {}, 0
    for k in ks:
        off[k] = n
        n += zero.at(k).size

    def grad(graph, vals):
        vv = graph.linearize(vals).gradientAtZero()
        return np.concatenate([vv.at(k) for k in ks])

    def retract(vals, d):
        vv = gtsam.VectorValues()
        for k in ks:
            vv.insert(k, d[off[k] : off[k] + zero.at(k).size])
        return vals.retract(vv)

    eps = 1e-6
    H = np.zeros((n, n))
    for j in range(n):
        d = np.zeros(n)
        d[j] = eps
        H[:, j] = (grad(g0, retract(s, d)) - grad(g0, retract(s, -d))) / (2 * eps)
    H = (H + H.T) / 2
    J, _ = g0.linearize(s).jacobian(gtsam.Ordering(ks))
    Hgn = J.T @ J
    ev = np.linalg.eigvalsh(Hgn)
    print(f"Gauss-Newton Hessian eigenvalues {ev[0]:.3g} .. {ev[-1]:.3g}")
    h = 1e-6
    dg = (grad(par.factors(h)[0], s) - grad(par.factors(-h)[0], s)) / (2 * h) * par.sigma
    for name, M in (("full Hessian", H), ("Gauss-Newton Hessian", Hgn)):
        dx = -np.linalg.solve(M, dg)  # gradientAtZero: the cost's gradient at the values
        for ci in (1, 2):
            o = off[cam_keys[ci]]
            print(
                f"one linear solve, {name}: cam{ci} t [um] {np.round(dx[o + 3 : o + 6] * 1e6, 2)}"
            )


def _gradient(graph, at, order, dims):
    vv = graph.linearize(at).gradientAtZero()
    return np.concatenate(
        [vv.at(k) if vv.exists(k) else np.zeros(d) for k, d in zip(order, dims, strict=True)]
    )


def _hubs(graph):
    nb = {}
    for i in range(graph.size()):
        ks = list(graph.at(i).keys())
        for k in ks:
            nb.setdefault(k, set()).update(x for x in ks if x != k)
    hubs = set()
    while True:
        cand = [k for k in nb if k not in hubs and (nb[k] - hubs)]
        if not cand:
            return hubs
        hubs.add(max(cand, key=lambda x: len(nb[x] - hubs)))


def full_hessian(graph, at, order, dims, eps=1e-6):
    off = np.concatenate([[0], np.cumsum(dims)]).astype(int)
    n = int(off[-1])
    H = np.zeros((n, n))
    hubs = _hubs(graph)
    where = {k: i for i, k in enumerate(order)}

    def moved(d):
        vv = gtsam.VectorValues()
        for i, k in enumerate(order):
            vv.insert(k, d[off[i] : off[i + 1]])
        return at.retract(vv)

    def column(d):
        return (
            _gradient(graph, moved(d), order, dims) - _gradient(graph, moved(-d), order, dims)
        ) / (2 * eps)

    count = 0
    for k in hubs:
        i = where[k]
        for a in range(dims[i]):
            j = off[i] + a
            d = np.zeros(n)
            d[j] = eps
            H[:, j] = column(d)
            H[j, :] = H[:, j]
            count += 1
    rest = [i for i, k in enumerate(order) if k not in hubs]
    for a in range(max((dims[i] for i in rest), default=0)):
        d = np.zeros(n)
        for i in rest:
            if a < dims[i]:
                d[off[i] + a] = eps
        y = column(d)
        count += 1
        for i in rest:
            if a < dims[i]:
                H[off[i] : off[i + 1], off[i] + a] = y[off[i] : off[i + 1]]
    return (H + H.T) / 2, count, len(hubs)


def linear_shifts(values, cam_keys, params, frac=0.1):
    out = consider_mod.ConsiderResult()
    params = [p for p in params if p.sigma > 0]
    graph0, at = params[0].factors(0.0)
    order = list(at.keys())
    zero = at.zeroVectors()
    dims = [int(zero.at(k).size) for k in order]
    off = np.concatenate([[0], np.cumsum(dims)]).astype(int)
    H, count, nh = full_hessian(graph0, at, order, dims)
    cams = {ci: int(off[order.index(k)]) for ci, k in cam_keys.items() if at.exists(k)}
    pick = np.concatenate([np.arange(o, o + 6) for o in cams.values()]).astype(int)
    E = np.zeros((int(off[-1]), len(pick)))
    E[pick, np.arange(len(pick))] = 1.0
    Z = np.linalg.solve(H, E)
    for p in params:
        h = frac * min(p.sigma, p.step)
        g = [_gradient(p.factors(s * h)[0], at, order, dims) for s in (1.0, -1.0)]
        dx = -(Z.T @ ((g[0] - g[1]) / (2 * h))) * p.sigma
        out.shift[p.name] = {ci: dx[6 * j : 6 * j + 6] for j, ci in enumerate(cams)}
    return out, count, nh


def tagslam(cache: Path) -> None:
    """Re-solve against linear map consider terms on the two TagSLAM halves."""
    sys.path.insert(0, str(Path(__file__).parent))
    import real

    from extcal_graph.pipeline import calibrate

    cap = {}
    orig = consider_mod.consider_shifts

    def spy(values, cam_keys, params):
        cap.update(values=values, cam_keys=cam_keys, params=params)
        raise SystemExit

    consider_mod.consider_shifts = spy
    obs, mm, _, inputs = pickle.loads((cache / "tagslam.pickle").read_bytes())
    cfg = real.engine_config(*inputs["overrides"])
    halves = real.split_halves(obs, set(mm.ids.tolist()))
    for name, half in zip(("first", "second"), halves[:2], strict=True):
        try:
            calibrate(half, mm, cfg)
        except SystemExit:
            pass
        values, cam_keys, params = cap["values"], cap["cam_keys"], cap["params"]
        t = time.perf_counter()
        ref = orig(values, cam_keys, params)
        t_ref = time.perf_counter() - t
        t = time.perf_counter()
        lin, count, nh = linear_shifts(values, cam_keys, params)
        t_lin = time.perf_counter() - t
        print(f"{name} half: {len(params)} parameters, re-solves {t_ref:.1f} s, linear "
              f"{t_lin:.1f} s ({2 * count} linearisations for the Hessian, {nh} hubs)")  # fmt: skip
        for ci in sorted(cam_keys):
            parts = []
            for res in (ref, lin):
                S = sum((np.outer(s[ci], s[ci]) for n, s in res.shift.items()
                         if ci in s and n.startswith("tag")), np.zeros((6, 6)))  # fmt: skip
                parts.append((1e3 * np.sqrt(np.trace(S[3:, 3:])),
                              1e3 * np.degrees(np.sqrt(np.trace(S[:3, :3])))))  # fmt: skip
            if parts[0][0] > 0:
                print(f"  cam{ci} map term: re-solve {parts[0][0]:.3f} mm / "
                      f"{parts[0][1]:.2f} mdeg, linear {parts[1][0]:.3f} mm / "
                      f"{parts[1][1]:.2f} mdeg")  # fmt: skip


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tagslam", action="store_true", help="compare on the TagSLAM halves")
    ap.add_argument("--cache", type=Path, default=Path("/tmp/real_cache_mapfast"))
    args = ap.parse_args()
    if args.tagslam:
        tagslam(args.cache)
    else:
        main()
