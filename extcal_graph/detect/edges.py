"""Edge-line corner refinement of one tag.

Blur rounds a tag's corners, so corner refiners that look at the corner itself (OpenCV's SUBPIX)
carry a systematic error of a few tenths of a pixel. The straight edges of the outer black square
stay straight under blur: `refine_corners_edges` locates each edge sub-pixel along its central
part (mid-level crossing of step profiles sampled across it), fits a line per edge and intersects
adjacent lines. See docs/detection.md for the method and the measured accuracy.

Pixel convention: pixel centres at integer coordinates (OpenCV). Corner order: TL, TR, BR, BL.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from extcal_graph.camera import LENS_PINHOLE, PinholeIntrinsics
from extcal_graph.detect.config import DetectConfig
from extcal_graph.undistort import distort_pixels, undistort_corners_px

# Edge k of a tag runs from corner k to corner k+1 (TL->TR, TR->BR, BR->BL, BL->TL). In the tag's
# own square [0, n] x [0, n] (cells, x right, y down) its outward normal is:
_CANON_OUTWARD = np.array([[0.0, -1.0], [1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]])


@dataclass
class EdgeRefinement:
    """Result of `refine_corners_edges` for one tag (fields as in TagDetections)."""

    corners_px: np.ndarray
    refined: bool
    corner_refined: np.ndarray
    edge_residual_px: np.ndarray
    edge_sigma_px: float
    contrast: float
    polarity: float  # +1 dark square on light surround, -1 inverted, NaN unknown
    edge_points_px: list = field(default_factory=list)  # per edge (K, 2) inlier points
    # Outward shift of the fitted edges measured from the tag's own border width (px; removed
    # from the corners when DetectConfig.edge_border_correction is on), NaN if not measured.
    edge_bias_px: float = float("nan")


def quad_area(c: np.ndarray) -> float:
    """Area of a (4, 2) quadrilateral in square pixels (shoelace)."""
    x, y = c[:, 0], c[:, 1]
    return float(0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def _homography_square_to(corners: np.ndarray, n: float) -> np.ndarray:
    """Homography from the tag square [0, n]^2 (TL, TR, BR, BL) to the image corners (float64)."""
    src = np.array([[0.0, 0.0], [n, 0.0], [n, n], [0.0, n]])
    a = np.zeros((8, 8))
    b = np.zeros(8)
    for i, ((x, y), (u, v)) in enumerate(zip(src, corners, strict=True)):
        a[2 * i] = [x, y, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y]
        a[2 * i + 1] = [0.0, 0.0, 0.0, x, y, 1.0, -v * x, -v * y]
        b[2 * i], b[2 * i + 1] = u, v
    return np.append(np.linalg.solve(a, b), 1.0).reshape(3, 3)


def _apply_h(h: np.ndarray, pts: np.ndarray) -> np.ndarray:
    p = pts @ h[:, :2].T + h[:, 2]
    return p[..., :2] / p[..., 2:3]


def _bilinear(
    img: np.ndarray, lut: np.ndarray | None, x: np.ndarray, y: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Bilinear samples (float64 weights) at float coordinates, and a validity mask.

    img: (H, W) uint8; lut: optional 256-entry float table applied to the pixels first.
    """
    h, w = img.shape
    valid = (x >= 0.0) & (y >= 0.0) & (x <= w - 1.0) & (y <= h - 1.0)
    xc = np.clip(np.where(valid, x, 0.0), 0.0, w - 1.0)
    yc = np.clip(np.where(valid, y, 0.0), 0.0, h - 1.0)
    x0 = xc.astype(np.intp)
    y0 = yc.astype(np.intp)
    fx, fy = xc - x0, yc - y0
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    if lut is None:
        lut = _IDENTITY_LUT
    v00, v01 = lut[img[y0, x0]], lut[img[y0, x1]]
    v10, v11 = lut[img[y1, x0]], lut[img[y1, x1]]
    top = v00 + fx * (v01 - v00)
    bottom = v10 + fx * (v11 - v10)
    return top + fy * (bottom - top), valid


def _sample(
    img: np.ndarray, lut: np.ndarray | None, x: np.ndarray, y: np.ndarray, method: str
) -> tuple[np.ndarray, np.ndarray]:
    """Image samples at float coordinates and a validity mask ("linear" or "cubic")."""
    if method == "linear":
        return _bilinear(img, lut, x, y)
    h, w = img.shape
    valid = (x >= 1.0) & (y >= 1.0) & (x <= w - 2.0) & (y <= h - 2.0)
    x0 = int(np.clip(np.floor(x.min()) - 2, 0, w - 1))
    y0 = int(np.clip(np.floor(y.min()) - 2, 0, h - 1))
    x1 = int(np.clip(np.ceil(x.max()) + 3, x0 + 1, w))
    y1 = int(np.clip(np.ceil(y.max()) + 3, y0 + 1, h))
    patch = img[y0:y1, x0:x1]
    patch = lut.astype(np.float32)[patch] if lut is not None else patch.astype(np.float32)
    shape2d = (-1, x.shape[-1]) if x.ndim > 1 else (1, -1)
    mx = (x - x0).astype(np.float32).reshape(shape2d)
    my = (y - y0).astype(np.float32).reshape(shape2d)
    # Outside the patch (only where the sample is invalid anyway) the border is replicated.
    v = cv2.remap(patch, mx, my, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE)
    return v.reshape(x.shape).astype(np.float64), valid


_IDENTITY_LUT = np.arange(256, dtype=np.float64)
# Edge points may lie this far from the current edge estimate (the rest waits for the next round).
_RECENTRE_PX = 1.5


def _line_tls(x: np.ndarray, y: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, float]:
    """Weighted total-least-squares line n . p = d through points (x, y) (unit n)."""
    sw = float(w.sum())
    mx, my = float(w @ x) / sw, float(w @ y) / sw
    dx, dy = x - mx, y - my
    wdx, wdy = w * dx, w * dy
    sxx, syy, sxy = float(wdx @ dx), float(wdy @ dy), float(wdx @ dy)
    theta = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)  # direction of largest spread
    nrm = np.array([-np.sin(theta), np.cos(theta)])
    return nrm, float(nrm[0] * mx + nrm[1] * my)


def _fit_line_tls(pts: np.ndarray, k_sigma: float) -> tuple[np.ndarray, float, np.ndarray] | None:
    """Robust TLS line: refit without points beyond k_sigma robust (MAD) sigmas (floor 0.05 px).

    Returns (n, d, inlier mask) or None with fewer than 4 inliers."""
    if len(pts) < 4:
        return None
    x, y = pts[:, 0].copy(), pts[:, 1].copy()
    keep = np.ones(len(pts), dtype=bool)
    nrm, dd = _line_tls(x, y, keep.astype(np.float64))
    for _ in range(5):
        r = np.abs(nrm[0] * x + nrm[1] * y - dd)
        rk = r[keep]
        sig = 1.4826 * float(np.partition(rk, len(rk) // 2)[len(rk) // 2])
        new_keep = r <= max(k_sigma * sig, 0.05)
        if new_keep.sum() < 4:
            return None
        if np.array_equal(new_keep, keep):
            break
        keep = new_keep
        nrm, dd = _line_tls(x, y, keep.astype(np.float64))
    return nrm, dd, keep


def _edge_points(
    img: np.ndarray,
    lut: np.ndarray | None,
    corners: np.ndarray,
    h: np.ndarray,
    n: int,
    cfg: DetectConfig,
    blur_px: float = float("nan"),
    intrinsics: PinholeIntrinsics | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Sub-pixel points on the four edges: (4, P, 2) points, (4, P) usable mask, (4, P) signed
    contrasts and (4, P) blur sigmas (edge k from corner k to k+1).

    h maps the tag square to the image, or with a distorted `intrinsics` to the ideal pinhole
    image (the profile centres are then distorted onto the curved edges).

    Profiles run along the image normal of the current edge estimate through points spread over
    the central part of each edge. Each profile gets a light level (quiet zone side) and a dark
    level (border side) from two windows placed symmetrically about the current edge, far enough
    from it to skip most of the blurred transition and short enough to stay inside the quiet zone
    and the one-cell border; the edge point is where the profile crosses the mid level.
    """
    a, b = corners, np.roll(corners, -1, axis=0)
    length = np.linalg.norm(b - a, axis=1)
    n_prof_max = cfg.edge_max_profiles
    nothing = (
        np.zeros((4, 0, 2)),
        np.zeros((4, 0), dtype=bool),
        np.zeros((4, 0)),
        np.zeros((4, 0)),
    )
    if np.any(length < 4.0):
        return nothing
    tangent = (b - a) / length[:, None]
    normal = np.stack([tangent[:, 1], -tangent[:, 0]], axis=1)
    canon = np.array([[0.0, 0.0], [n, 0.0], [n, n], [0.0, n]])
    ca, cb = canon, np.roll(canon, -1, axis=0)
    m = cfg.edge_blur_margin_px
    if np.isfinite(blur_px):
        m = max(m, 2.6 * blur_px)  # ~ where a Gaussian-blurred step has settled
    # Keep profiles off the corners by a fraction of a cell and by at least 1.5 blur margins.
    mc = np.maximum(cfg.edge_corner_margin_cells, 1.5 * m * n / length)
    if np.any(n - 2 * mc < 0.5):
        return nothing
    n_prof = int(np.clip(np.floor(np.min(length * (n - 2 * mc) / n)), 4, n_prof_max))
    t = (mc[:, None] + np.linspace(0.0, 1.0, n_prof)[None] * (n - 2 * mc)[:, None]) / n
    pe_c = ca[:, None] + t[..., None] * (cb - ca)[:, None]  # (4, P, 2) in the tag square
    pe = _apply_h(h, pe_c)
    p_out = _apply_h(h, pe_c + cfg.edge_quiet_zone_cells * _CANON_OUTWARD[:, None])
    p_in = _apply_h(h, pe_c - _CANON_OUTWARD[:, None])
    if intrinsics is not None and not intrinsics.is_rectified:
        pe, p_out, p_in = (distort_pixels(q, intrinsics) for q in (pe, p_out, p_in))
    flip = np.einsum("ek,ek->e", (p_out - pe).mean(axis=1), normal) < 0
    normal[flip] *= -1.0
    # Room on each side along the image normal: up to the end of the quiet zone / the border.
    room = np.minimum(
        np.einsum("epk,ek->ep", p_out - pe, normal), np.einsum("epk,ek->ep", pe - p_in, normal)
    )
    # Windows start mg from the edge and end m before the next step (the far step's blur would
    # bias one level only). mg shrinks on thin (foreshortened) cells down to 0.75 px: the
    # edge's own blur enters both windows alike and leaves the mid level unbiased.
    mg = np.clip(room - m - 1.0, 0.75, m)
    width = np.minimum(room - m - mg, cfg.edge_level_window_px)  # (4, P)
    ok = width >= 0.5
    width = np.where(ok, width, 0.5)
    step = cfg.edge_profile_step_px
    shift = _RECENTRE_PX
    # The border side of each profile must stay inside both neighbouring edges, clear of their
    # blur: near an acute corner the dark window is shortened, or the profile dropped.
    clear = 1.5 * m
    for nb in (-1, 1):
        k = (np.arange(4) + nb) % 4
        inward = -normal[k]  # (4, 2) inward normals of the neighbouring edges
        g0 = np.einsum("epk,ek->ep", pe - corners[k][:, None, :], inward)
        ok &= g0 - shift * np.abs(np.einsum("ek,ek->e", normal, inward))[:, None] >= clear
        approach = np.einsum("ek,ek->e", normal, inward)[:, None]  # > 0: nearer when inward
        max_depth = np.where(approach > 1e-9, (g0 - clear) / np.maximum(approach, 1e-9), np.inf)
        width = np.minimum(width, max_depth - mg - shift)
    ok &= width >= 0.5
    width = np.where(ok, width, 0.5)
    half = int(np.ceil(((mg + width).max() + shift) / step))
    d = np.arange(-half, half + 1) * step  # (S,)
    xs = pe[:, :, 0:1] + d * normal[:, None, 0:1]  # (4, P, S) sample coordinates
    ys = pe[:, :, 1:2] + d * normal[:, None, 1:2]
    vals, valid = _sample(img, lut, xs, ys, cfg.edge_interpolation)
    span = (mg + width + shift)[..., None]
    in_span = np.abs(d) < span
    usable = ok & np.all(valid | ~in_span, axis=2)
    # Levels from windows symmetric about the centre c, then the mid-level crossing nearest c;
    # repeated with c at that crossing so the windows end up symmetric about the edge itself.
    vals32 = vals.astype(np.float32)
    d32 = d.astype(np.float32)
    mg3 = mg[..., None].astype(np.float32)
    c = np.zeros(usable.shape)
    for _ in range(3):
        rel = d32 - c[..., None].astype(np.float32)
        arel = np.abs(rel)
        w_c = np.minimum(width, span[..., 0] - mg - np.abs(c))
        usable &= w_c >= 0.5
        reach = (mg + np.maximum(w_c, 0.5))[..., None].astype(np.float32)
        win = (arel >= mg3) & (arel <= reach)
        n_light = np.count_nonzero(win & (rel > 0), axis=2)
        n_dark = np.count_nonzero(win & (rel < 0), axis=2)
        wv = np.where(win, vals32, np.float32(0.0))
        s_all = wv.sum(axis=2, dtype=np.float64)
        s_light = np.where(rel > 0, wv, np.float32(0.0)).sum(axis=2, dtype=np.float64)
        light = s_light / np.maximum(n_light, 1)
        dark = (s_all - s_light) / np.maximum(n_dark, 1)
        contrast = light - dark
        # Signed so that every profile rises from the border side to the quiet zone side.
        sgn = np.sign(contrast).astype(np.float32)[..., None]
        f = sgn * (vals32 - (0.5 * (light + dark)).astype(np.float32)[..., None])
        search = (arel < reach) & in_span
        rising = (f[..., :-1] < 0) & (f[..., 1:] >= 0) & search[..., :-1] & search[..., 1:]
        dist = np.where(rising, arel[..., :-1], np.float32(np.inf))
        j = np.argmin(dist, axis=2)  # the crossing nearest to the centre
        jj = j[..., None]
        found = np.isfinite(np.take_along_axis(dist, jj, axis=2)[..., 0])
        f0 = np.take_along_axis(f, jj, axis=2)[..., 0].astype(np.float64)
        f1 = np.take_along_axis(f, jj + 1, axis=2)[..., 0].astype(np.float64)
        rise = np.where(found, f1 - f0, 1.0)
        dc = d[j] + step * (-f0 / rise)
        usable &= found
        moved = np.abs(dc - c)
        c = np.where(usable, dc, 0.0)
        if not np.any(usable & (moved > 0.05)):
            break
    usable &= np.abs(contrast) >= cfg.edge_min_contrast
    points = pe + c[..., None] * normal[:, None, :]
    # Blur: the steepest slope near the crossing against the contrast, as for a Gaussian step.
    slopes = np.diff(f, axis=2) / step
    k = int(np.ceil(1.0 / step))
    near = np.abs(np.arange(slopes.shape[2]) - j[..., None]) <= k
    gmax = np.max(np.where(near, slopes, -np.inf), axis=2)
    sigma = np.abs(contrast) / (np.sqrt(2.0 * np.pi) * np.maximum(gmax, 1e-9))
    return points, usable, contrast, sigma


# Border profiles: at most this many per border-adjacent bit cell, over its central part.
_BORDER_PROFILES_PER_CELL = 3
_BORDER_CELL_SPAN = 0.4  # profiles cover the middle 40 % of the bit cell along the edge
# Fewer usable border profiles than this give no bias estimate.
MIN_BORDER_PROFILES = 6
# Border profiles need the border at least this wide across (px, and blur sigmas).
BORDER_MIN_PX = 4.0
BORDER_MIN_BLURS = 6.0


def _crossing(
    f: np.ndarray, d: np.ndarray, lo: np.ndarray, hi: np.ndarray, rising: bool
) -> np.ndarray:
    """Per row of f (N, S): the first zero crossing of f along d within that row's [lo, hi]
    (N,) (linear interpolation), rising (from < 0 to >= 0 with increasing d) or falling; NaN
    if none."""
    rows = np.arange(len(f))
    inside = (d[None, :-1] >= lo[:, None]) & (d[None, 1:] <= hi[:, None])
    a, b = f[:, :-1], f[:, 1:]
    hit = ((a < 0) & (b >= 0)) if rising else ((a >= 0) & (b < 0))
    hit &= inside
    j = np.argmax(hit, axis=1)
    fa, fb = a[rows, j], b[rows, j]
    x = d[j] + (d[1] - d[0]) * fa / np.where(fb != fa, fa - fb, 1.0)
    return np.where(hit[rows, j], x, np.nan)


@dataclass
class BorderProfiles:
    """Profiles of one tag across its outer edges through the border-adjacent data cells
    (`border_profiles`): samples (N, S) at offsets d (S,) px along each profile (> 0 inwards,
    0 on the given edge), validity, and per profile one cell (cn), the distance to the
    quiet-zone middle (l_out) and to the far side of the data cell (depth2), px."""

    d: np.ndarray
    values: np.ndarray
    valid: np.ndarray
    cn: np.ndarray
    l_out: np.ndarray
    depth2: np.ndarray


def border_profiles(
    img: np.ndarray,
    lut: np.ndarray | None,
    corners: np.ndarray,
    n: int,
    cfg: DetectConfig,
    intrinsics: PinholeIntrinsics | None = None,
) -> BorderProfiles | None:
    """Sample `BorderProfiles` of a tag with (4, 2) corners (None if they are not usable):
    `_BORDER_PROFILES_PER_CELL` per data cell along each edge, over its central part."""
    distorted = intrinsics is not None and not intrinsics.is_rectified
    c_fit = undistort_corners_px(corners, intrinsics) if distorted else corners
    if not np.all(np.isfinite(c_fit)):
        return None
    h = _homography_square_to(c_fit, float(n))
    canon = np.array([[0.0, 0.0], [n, 0.0], [n, n], [0.0, n]])
    k = _BORDER_PROFILES_PER_CELL
    offs = 0.5 + _BORDER_CELL_SPAN * (np.arange(k) / (k - 1) - 0.5)
    t = (np.arange(1, n - 1)[:, None] + offs[None]).reshape(-1) / n  # along each edge
    ca, cb = canon, np.roll(canon, -1, axis=0)
    pe_c = ca[:, None] + t[None, :, None] * (cb - ca)[:, None]  # (4, P, 2) on the outer edge
    out_c = pe_c + 0.5 * _CANON_OUTWARD[:, None]  # quiet-zone middle
    in1_c = pe_c - _CANON_OUTWARD[:, None]  # the border's inner edge
    in2_c = pe_c - 2.0 * _CANON_OUTWARD[:, None]  # the far side of the data cell
    pts = [_apply_h(h, q) for q in (pe_c, out_c, in1_c, in2_c)]
    if distorted:
        pts = [distort_pixels(q, intrinsics) for q in pts]
    pe, p_out, p_in1, p_in2 = pts
    # Along the straight image line from the quiet-zone middle through the edge point inwards.
    u = pe - p_out
    length = np.linalg.norm(u, axis=-1, keepdims=True)
    if not (np.all(np.isfinite(length)) and np.all(length > 1.0)):
        return None
    u = u / length
    cell_n = np.einsum("epk,epk->ep", p_in1 - pe, u)  # one cell along the profile (px)
    depth2 = np.einsum("epk,epk->ep", p_in2 - pe, u)
    step = cfg.edge_profile_step_px
    lo = -float(length.min())
    hi = float(depth2.max())
    d = np.arange(np.floor(lo / step), np.ceil(hi / step) + 1) * step
    xs = pe[..., 0:1] + d * u[..., 0:1]
    ys = pe[..., 1:2] + d * u[..., 1:2]
    vals, valid = _sample(img, lut, xs, ys, cfg.edge_interpolation)
    return BorderProfiles(
        d=d,
        values=vals.reshape(-1, len(d)),
        valid=valid.reshape(-1, len(d)),
        cn=cell_n.reshape(-1),
        l_out=length.reshape(-1),
        depth2=depth2.reshape(-1),
    )


def border_bias_px(
    img: np.ndarray,
    lut: np.ndarray | None,
    corners: np.ndarray,
    n: int,
    cfg: DetectConfig,
    intrinsics: PinholeIntrinsics | None = None,
    blur_px: float = float("nan"),
    own: bool = False,
    profiles: BorderProfiles | None = None,
) -> float:
    """How far the edges of the given corners lie outside the true ones (px, > 0: the black
    square seen too large), from the tag's own geometry: its border is exactly one cell wide.

    A blurred edge whose mid level is off (tone curve, sharpening, ink spread) moves every edge
    between the border colour and the quiet-zone colour by the same b towards the quiet-zone
    colour: the outer edges outward, the border's inner edges (where a data cell has the
    quiet-zone colour) inward. Along one profile the border then measures w = cell + 2 b, while
    the cell implied by the fitted outer square (corners) is cell + 2 b / n, so
    b = (w - cell') n / (2 (n - 1)) (median over the profiles through such cells). The given
    edges lie x_bar + b outside the true ones, x_bar: the median offset of the mid-level
    crossings from them (~0 for the edge fit's corners). own: return b, the mid-level
    crossings' own bias at this `lut` (0 with the right tone curve), instead. Only profiles
    where the border is at least max(BORDER_MIN_PX, BORDER_MIN_BLURS x blur_px) across count:
    a thinner (foreshortened) border never reaches its full level. corners: in the image
    (distorted image with `intrinsics`); profiles: already sampled (`border_profiles` with
    this `lut`). NaN with fewer than MIN_BORDER_PROFILES."""
    bp = border_profiles(img, lut, corners, n, cfg, intrinsics) if profiles is None else profiles
    if bp is None:
        return float("nan")
    good, width, x_out = _border_rows(bp, bp.values, n, cfg, blur_px)
    if good.sum() < MIN_BORDER_PROFILES:
        return float("nan")
    x_bar, b = _border_bias(good, width, x_out, bp.cn, n)
    return b if own else x_bar + b


def _border_rows(
    bp: BorderProfiles, vals: np.ndarray, n: int, cfg: DetectConfig, blur_px: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per profile (rows of vals (..., N, S)): usable, border width and outer crossing (px)."""
    d, valid, cn, l_out, dep2 = bp.d, bp.valid, bp.cn, bp.l_out, bp.depth2

    def level(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        w = (d[None] >= a[:, None]) & (d[None] <= b[:, None])
        return np.einsum("...ns,ns->...n", vals, w.astype(vals.dtype)) / np.maximum(
            w.sum(axis=1), 1
        )

    q = 0.3 * cn
    quiet = level(-l_out - q, -l_out + q)  # quiet-zone middle
    border = level(0.5 * cn - q, 0.5 * cn + q)  # border middle
    cell_lv = level(0.5 * (cn + dep2) - q, 0.5 * (cn + dep2) + q)  # data-cell middle
    contrast = border - quiet
    ok = np.abs(contrast) >= cfg.edge_min_contrast
    ok &= cn >= max(BORDER_MIN_PX, BORDER_MIN_BLURS * blur_px if np.isfinite(blur_px) else 0.0)
    ok &= np.abs(cell_lv - quiet) <= 0.25 * np.abs(contrast)  # the cell has the quiet colour
    ok &= np.all(valid | (d[None] > dep2[:, None]) | (d[None] < -l_out[:, None]), axis=1)
    f = np.sign(contrast)[..., None] * (vals - 0.5 * (border + quiet)[..., None])  # > 0: border
    shape = f.shape
    f2 = f.reshape(-1, shape[-1])
    reps = f2.shape[0] // len(cn)
    x_out = _crossing(f2, d, np.tile(-0.5 * cn, reps), np.tile(0.5 * cn, reps), rising=True)
    x_in = _crossing(
        f2, d, np.tile(0.5 * cn, reps), np.tile(0.5 * (cn + dep2), reps), rising=False
    )  # the first fall inside the border
    width = (x_in - x_out).reshape(shape[:-1])
    return ok & np.isfinite(width), width, x_out.reshape(shape[:-1])


def _border_bias(
    good: np.ndarray, width: np.ndarray, x_out: np.ndarray, cn: np.ndarray, n: int
) -> tuple[float, float]:
    """(x_bar, b) of one set of border profiles (see `border_bias_px`)."""
    # The mid-level square lies x_bar inside the given one (0 for the edge fit's own corners):
    # its cell along a profile is cn - 2 x_bar / n, and its edges lie b outside the true ones.
    x_bar = float(np.median(x_out[good]))
    b = float(np.median((width[good] - cn[good] + 2.0 * x_bar / n) * n / (2.0 * (n - 1))))
    return x_bar, b


def border_bias_by_gamma(
    bp: BorderProfiles, gammas: np.ndarray, n: int, cfg: DetectConfig
) -> np.ndarray:
    """(G,) the mid-level crossings' own border bias b (`border_bias_px` with own=True) of
    profiles sampled without a table, their grey levels raised to each gamma; NaN where too
    few profiles are usable."""
    raw = np.clip(bp.values, 0.0, 255.0) / 255.0
    vals = 255.0 * _powers(raw, np.asarray(gammas, dtype=float))
    good, width, x_out = _border_rows(bp, vals, n, cfg, float("nan"))
    # _border_bias for every gamma at once (the same arithmetic, medians of the usable rows)
    x_bar = _masked_medians(x_out, good)
    b = _masked_medians((width - bp.cn + 2.0 * x_bar[:, None] / n) * n / (2.0 * (n - 1)), good)
    return np.where(good.sum(axis=1) >= MIN_BORDER_PROFILES, b, np.nan)


def _masked_medians(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """(G,) np.median of each row of values (G, N) over its entries where mask (NaN if none)."""
    s = np.sort(np.where(mask, values, np.inf), axis=1)
    k = mask.sum(axis=1)
    rows = np.arange(len(s))
    lo, hi = s[rows, np.maximum(k - 1, 0) // 2], s[rows, k // 2]
    with np.errstate(invalid="ignore"):
        mid = np.where(k % 2 == 1, lo, (lo + hi) / 2.0)
    return np.where(k > 0, mid, np.nan)


def _powers(x: np.ndarray, gammas: np.ndarray) -> np.ndarray:
    """(G, *x.shape) x (>= 0) raised to each gamma; half-integer gammas (the estimate's grid)
    by products of sqrt(x), the same to a few ulps as `**` and several times faster."""
    halves = 2.0 * gammas
    if not (np.all(halves == np.round(halves)) and np.all(halves >= 1)):
        return x[None] ** gammas.reshape((-1,) + (1,) * x.ndim)
    root = np.sqrt(x)
    need = sorted({int(h) for h in halves})
    by_k = {}
    acc = root.copy()
    for k in range(1, need[-1] + 1):
        if k > 1:
            acc = acc * root
        if k in need:
            by_k[k] = x if k == 2 else acc  # x ** 1.0 exactly
    return np.stack([by_k[int(h)] for h in halves])


def gamma_lut(gamma: float) -> np.ndarray | None:
    """256-entry table raising grey levels to `gamma` (None for 1.0: the identity)."""
    if gamma == 1.0:
        return None
    return 255.0 * (np.arange(256, dtype=np.float64) / 255.0) ** float(gamma)


def _shift_px(
    p_fit: np.ndarray, c0_raw: np.ndarray, c0_fit: np.ndarray, intrinsics: PinholeIntrinsics | None
) -> float:
    """How far an edge-fit corner p_fit (in the image the lines were fitted in) lies from the
    detector's start corner, in the raw image's pixels (the unit of `edge_max_shift_px`).

    A fisheye's ideal image is stretched (2x radially at 45 deg off-axis, docs/method.md "Lens
    models"), so the distance there would reject good refinements of far-off starts. The pinhole
    lens keeps the distance in its fit image (distortion near 1: its figures unchanged)."""
    if intrinsics is None or intrinsics.is_rectified or intrinsics.lens == LENS_PINHOLE:
        return float(np.linalg.norm(p_fit - c0_fit))
    return float(np.linalg.norm(distort_pixels(p_fit, intrinsics) - c0_raw))


def refine_corners_edges(
    grey: np.ndarray,
    corners_px: np.ndarray,
    n_cells: int,
    config: DetectConfig,
    lut: np.ndarray | None = None,
    start_px: np.ndarray | None = None,
    intrinsics: PinholeIntrinsics | None = None,
) -> EdgeRefinement | None:
    """Refine one tag's (4, 2) corners by fitting the four edges of its outer black square.

    grey: (H, W) uint8. n_cells: bit cells across the black square (marker size + 2). lut:
    optional 256-entry intensity table (linearisation). start_px: corners to start the rounds
    from (e.g. the previous frame's result) instead of `corners_px`. intrinsics: with lens
    distortion the edge points are undistorted before the line fit and the intersections
    distorted back (edges are straight only in the ideal pinhole image). Returns None when the
    tag is too small; corners that cannot be refined keep their input value (`refined` False).
    """
    c0 = np.asarray(corners_px, dtype=np.float64).reshape(4, 2)
    distorted = intrinsics is not None and not intrinsics.is_rectified
    c0_fit = undistort_corners_px(c0, intrinsics) if distorted else c0
    if not (np.all(np.isfinite(c0)) and np.all(np.isfinite(c0_fit))):
        return None
    cell_px = np.sqrt(quad_area(c0)) / n_cells
    if cell_px < config.edge_min_cell_px:
        return None
    max_shift = max(config.edge_max_shift_px, 0.25 * cell_px)
    current = c0.copy() if start_px is None else np.asarray(start_px, dtype=np.float64).copy()
    result = None
    blur = float("nan")  # blur sigma measured by the previous round
    for _ in range(config.edge_iterations):
        cur_fit = undistort_corners_px(current, intrinsics) if distorted else current
        if not np.all(np.isfinite(cur_fit)):
            break
        h = _homography_square_to(cur_fit, float(n_cells))
        lines: list = [None] * 4
        resid = np.full(4, np.nan)
        contrasts, sigmas, pts_used = [], [], []
        points, usable, con_e, sig_e = _edge_points(
            grey, lut, current, h, n_cells, config, blur, intrinsics
        )
        points_fit = undistort_corners_px(points, intrinsics) if distorted else points
        usable &= np.all(np.isfinite(points_fit), axis=-1)
        for e in range(4):
            pts, con, sig = points_fit[e][usable[e]], con_e[e][usable[e]], sig_e[e][usable[e]]
            fit = _fit_line_tls(pts, config.edge_outlier_sigma)
            if fit is None or fit[2].sum() < max(6, 0.3 * usable.shape[1]):
                pts_used.append(np.zeros((0, 2)))
                continue
            nrm, dd, keep = fit
            lines[e] = (nrm, dd)
            resid[e] = float(np.sqrt(np.mean(((pts[keep] @ nrm) - dd) ** 2)))
            contrasts.append(con[keep])
            sigmas.append(sig[keep])
            pts_used.append(points[e][usable[e]][keep])
        new = c0.copy()
        done = np.zeros(4, dtype=bool)
        for k in range(4):
            la, lb = lines[(k - 1) % 4], lines[k]
            if la is None or lb is None:
                continue
            a = np.array([la[0], lb[0]])
            sin_angle = abs(float(np.linalg.det(a)))
            if sin_angle < 0.05:  # near-parallel neighbours: no stable corner
                continue
            p = np.linalg.solve(a, np.array([la[1], lb[1]]))
            # At a sharp corner a small edge offset moves the corner far (1 / sin(angle)).
            if _shift_px(p, c0[k], c0_fit[k], intrinsics) <= max_shift / max(sin_angle, 0.2):
                new[k] = distort_pixels(p, intrinsics) if distorted else p
                done[k] = bool(np.all(np.isfinite(new[k])))
                if not done[k]:
                    new[k] = c0[k]
        con_all = np.concatenate(contrasts) if contrasts else np.zeros(0)
        sig_all = np.concatenate(sigmas) if sigmas else np.zeros(0)
        result = EdgeRefinement(
            corners_px=new,
            refined=bool(done.all()),
            corner_refined=done.copy(),
            edge_residual_px=resid,
            edge_sigma_px=float(np.median(sig_all)) if len(sig_all) else float("nan"),
            contrast=float(np.median(np.abs(con_all))) if len(con_all) else float("nan"),
            polarity=float(np.sign(np.median(con_all))) if len(con_all) else float("nan"),
            edge_points_px=pts_used,
        )
        blur = result.edge_sigma_px
        moved = float(np.max(np.linalg.norm(new - current, axis=1)))
        current = new
        if not done.any() or moved < config.edge_converged_px:
            break
    if result is not None and config.edge_border_correction and result.corner_refined.any():
        _remove_border_bias(grey, lut, result, lines, n_cells, config, intrinsics, cell_px)
    return result


def shift_edges_inward(
    corners_px: np.ndarray,
    offset_px: float,
    move: np.ndarray,
    intrinsics: PinholeIntrinsics | None = None,
) -> np.ndarray:
    """(4, 2) corners of the quadrilateral whose four edges are moved `offset_px` inwards
    (towards the tag centre; < 0 outwards); only the corners where `move` (4,) is True change.
    With a distorted `intrinsics` the edges are moved in the ideal pinhole image."""
    c = np.asarray(corners_px, dtype=np.float64).reshape(4, 2)
    distorted = intrinsics is not None and not intrinsics.is_rectified
    c_fit = undistort_corners_px(c, intrinsics) if distorted else c
    out = c.copy()
    if offset_px == 0.0 or not np.all(np.isfinite(c_fit)):
        return out
    centre = c_fit.mean(axis=0)
    lines = []
    for k in range(4):
        a, b = c_fit[k], c_fit[(k + 1) % 4]
        t = (b - a) / np.linalg.norm(b - a)
        nrm = np.array([t[1], -t[0]])
        if nrm @ (a - centre) < 0:  # outward normal
            nrm = -nrm
        lines.append((nrm, float(nrm @ a) - offset_px))
    for k in np.flatnonzero(np.asarray(move, dtype=bool)):
        la, lb = lines[(k - 1) % 4], lines[k]
        a = np.array([la[0], lb[0]])
        if abs(float(np.linalg.det(a))) < 0.05:
            continue
        p = np.linalg.solve(a, np.array([la[1], lb[1]]))
        q = distort_pixels(p, intrinsics) if distorted else p
        if np.all(np.isfinite(q)):
            out[k] = q
    return out


# A border bias beyond this fraction of a cell is not believed (a misread tag): not applied.
_MAX_BIAS_CELLS = 0.15


def _remove_border_bias(
    grey: np.ndarray,
    lut: np.ndarray | None,
    result: EdgeRefinement,
    lines: list,
    n_cells: int,
    config: DetectConfig,
    intrinsics: PinholeIntrinsics | None,
    cell_px: float,
) -> None:
    """Measure the tag's border bias (`border_bias_px`) and move its refined corners to the
    intersections of the edges shifted inwards by it (in place)."""
    b = border_bias_px(
        grey, lut, result.corners_px, n_cells, config, intrinsics, result.edge_sigma_px
    )
    result.edge_bias_px = b
    if not (np.isfinite(b) and abs(b) <= _MAX_BIAS_CELLS * cell_px):
        return
    distorted = intrinsics is not None and not intrinsics.is_rectified
    c_fit = undistort_corners_px(result.corners_px, intrinsics) if distorted else result.corners_px
    centre = np.nanmean(c_fit, axis=0)
    out_lines = []
    for ln in lines:
        if ln is None:
            out_lines.append(None)
            continue
        nrm, dd = ln
        if nrm @ centre - dd > 0:  # make the normal point outwards
            nrm, dd = -nrm, -dd
        out_lines.append((nrm, dd - b))
    for k in np.flatnonzero(result.corner_refined):
        la, lb = out_lines[(k - 1) % 4], out_lines[k]
        if la is None or lb is None:
            continue
        p = np.linalg.solve(np.array([la[0], lb[0]]), np.array([la[1], lb[1]]))
        q = distort_pixels(p, intrinsics) if distorted else p
        if np.all(np.isfinite(q)):
            result.corners_px[k] = q
