"""One self-contained ``report.html`` of relative-orientation results, drawn with OpenCV.

:func:`pair_figures` draws the figures of one image pair (BGR uint8 arrays), and
:func:`write_report` writes a single HTML file with them embedded as base64 ``data:`` URIs
(JPEG for photographs, PNG for plots; no external assets, no JavaScript, inline CSS). How to
read it: ``docs/REPORT.md``.

Residuals are those of the robust search (:func:`stereo_ro.robust.sampson_px`): Sampson
distances of the ray pairs for ``E = [t]x R`` (:func:`stereo_ro.geometry.essential_matrix`),
in pixels through each camera's isotropic pixel scale
(:func:`stereo_ro.camera.pixel_scale_from_jacobian` of :meth:`Camera.pixels_to_rays`'s
Jacobians), computed here from the record's ``R``, ``t``, the cameras and the matches.

Epipolar lines are drawn through each camera's full model: the epipolar plane of a ray of
one camera is cut with the unit sphere of the other camera, and the directions in front of
it are projected with :meth:`Camera.rays_to_pixels`, so a line is a curve wherever the lens
distorts.

Convention: ``X_right = R @ X_left + t``; pixels are OpenCV's ``(u, v)``.
"""

from __future__ import annotations

import base64
import html
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from . import geometry
from .camera import Camera, pixel_scale_from_jacobian
from .errors import InputError
from .io._common import write_text_atomic
from .rectify import can_rectify, to_bgr8
from .robust import sampson_px
from .statuses import USABLE_STATUSES

__all__ = ["CONVENTION", "FIGURES", "PairView", "epipolar_curves", "pair_figures", "sampson_residuals_px",
           "write_report"]

CONVENTION = "X_right = R @ X_left + t, |t| = 1; q = (w, x, y, z); baseline b = -t"
# Figure names in page order, and whether each is a photograph (JPEG) or a plot (PNG).
FIGURES = ("matches", "epipolar", "residuals", "inlier_map", "rectified")
_PHOTO = {"matches": True, "epipolar": True, "residuals": False, "inlier_map": True, "rectified": True}
USABLE = USABLE_STATUSES
MAX_MATCH_LINES = 300
EPIPOLAR_LINES = 12
# Default figures_for rule: all pairs up to this many, then flagged/failed + the first few.
FIGURES_ALL_UP_TO = 30
FIGURES_FIRST = 5
# The report's size target (bytes of HTML); figures are re-encoded smaller to stay below it.
MAX_REPORT_BYTES = 10_000_000

_FONT = cv2.FONT_HERSHEY_SIMPLEX
_GREEN, _RED, _WHITE, _GREY = (60, 200, 60), (40, 40, 230), (255, 255, 255), (160, 160, 160)
_YELLOW = (0, 220, 255)


@dataclass
class PairView:
    """What the report knows of one image pair.

    Attributes
    ----------
    name : str
        Shown as the pair's title (e.g. ``"pair_003"`` or ``"left01.jpg | right01.jpg"``).
    record : dict
        The ``result.json`` record of the pair (:mod:`stereo_ro.pipeline`); ``R`` (3, 3) and
        ``t`` (3,) may be None or lists holding None (no pose).
    image_left, image_right : (h, w) or (h, w, 3) ndarray, optional
        The original (distorted) images, uint8 or uint16.
    points_left, points_right : (N, 2) ndarray, optional
        Pixels of all matches.
    inliers : (N,) ndarray of bool, optional
        Default: residual below the record's ``threshold_px``.
    camera_left, camera_right : Camera, optional
    """

    name: str
    record: dict
    image_left: np.ndarray | None = None
    image_right: np.ndarray | None = None
    points_left: np.ndarray | None = None
    points_right: np.ndarray | None = None
    inliers: np.ndarray | None = None
    camera_left: Camera | None = None
    camera_right: Camera | None = None


# ---------------------------------------------------------------------------
# Record helpers


def _pose(record):
    """``(R, t)`` float arrays of a record, or None when it has no full pose."""
    try:
        R = np.asarray(record.get("R"), dtype=np.float64)
        t = np.asarray(record.get("t"), dtype=np.float64)
    except (TypeError, ValueError):
        return None
    if R.size != 9 or t.size != 3:
        return None
    R, t = R.reshape(3, 3), t.reshape(3)
    if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))) or np.linalg.norm(t) < 1e-12:
        return None
    return R, t


def _rotation(record):
    """``R`` (3, 3) of a record when finite (a pure rotation has R but no t), else None."""
    try:
        R = np.asarray(record.get("R"), dtype=np.float64)
    except (TypeError, ValueError):
        return None
    if R.size != 9 or not np.all(np.isfinite(R)):
        return None
    return R.reshape(3, 3)


def _num(v):
    """A finite float or None."""
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def _fmt(v, digits=3, unit=""):
    f = _num(v)
    if f is None:
        return "–"
    return f"{f:.{digits}g}{unit}" if abs(f) >= 1e-3 or f == 0 else f"{f:.2e}{unit}"


def _e(text):
    return html.escape(str(text), quote=True)


def _level(record):
    """``"ok"`` (green), ``"warn"`` (amber) or ``"bad"`` (red) of a record."""
    status = str(record.get("status", ""))
    if status not in USABLE:
        return "bad"
    if status != "ok" or record.get("warnings"):
        return "warn"
    return "ok"


# ---------------------------------------------------------------------------
# Geometry for the figures


def _check_view(view):
    """Points (N, 2), (N, 2) and the inlier mask (N,) or None of a view (None if no points)."""
    if view.points_left is None or view.points_right is None:
        return None, None, None
    pl = np.asarray(view.points_left, dtype=np.float64).reshape(-1, 2)
    pr = np.asarray(view.points_right, dtype=np.float64).reshape(-1, 2)
    if len(pl) != len(pr):
        raise InputError(f"{view.name}: points_left and points_right differ in length ({len(pl)} != {len(pr)})")
    inl = None
    if view.inliers is not None:
        inl = np.asarray(view.inliers)
        if inl.shape != (len(pl),):
            raise InputError(f"{view.name}: inliers has shape {inl.shape}, expected ({len(pl)},)")
        inl = inl.astype(bool)
    return pl, pr, inl


def sampson_residuals_px(points_left, points_right, camera_left, camera_right, R, t):
    """Signed Sampson residuals in pixels of matches under a pose (those of the robust search).

    Parameters
    ----------
    points_left, points_right : (N, 2) array_like
        Matched pixels.
    camera_left, camera_right : Camera
    R : (3, 3) array_like
    t : (3,) array_like
        ``X_right = R @ X_left + t``.

    Returns
    -------
    (N,) ndarray
        :func:`stereo_ro.robust.sampson_px` of ``E = [t]x R`` with each camera's pixel scale
        (pixels per radian of its ray Jacobian); NaN where a pixel has no ray (camera notes).
    """
    rays_l, jac_l, valid_l = camera_left.pixels_to_rays(points_left, return_valid=True)
    rays_r, jac_r, valid_r = camera_right.pixels_to_rays(points_right, return_valid=True)
    valid = valid_l & valid_r
    out = np.full(len(valid), np.nan)
    if not valid.any():
        return out
    s_l = pixel_scale_from_jacobian(jac_l[valid])
    s_r = pixel_scale_from_jacobian(jac_r[valid])
    t = np.asarray(t, dtype=np.float64)
    E = geometry.essential_matrix(np.asarray(R, dtype=np.float64), t / np.linalg.norm(t))
    out[valid] = sampson_px(E[None], np.ascontiguousarray(rays_l[valid].T), np.ascontiguousarray(rays_r[valid].T),
                            1.0 / s_l ** 2, 1.0 / s_r ** 2)[0]
    return out


def _plane_curve(camera, normal, steps=1440):
    """Pixel polylines of the great circle ``normal . X = 0`` in front of a camera.

    Returns a list of (M, 2) arrays: the runs of directions in front of the camera, valid for
    its model and on its image (with a margin of 2 px). A wide camera (ds, eucm, omni) sees
    past 90 degrees: there the whole circle is tried and its model's domain decides.
    """
    n = np.asarray(normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    a = np.cross(n, [0.0, 0.0, 1.0])
    if np.linalg.norm(a) < 1e-9:
        if not camera.wide:  # the plane is z = 0: no direction in front of the camera
            return []
        a = np.cross(n, [1.0, 0.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)  # a (z = 0) and b span the plane
    if b[2] < 0:
        b = -b
    if camera.wide:
        phi = np.linspace(0.0, 2 * np.pi, 2 * steps)
    else:
        phi = np.linspace(0.0, np.pi, steps)  # z = sin(phi) b_z >= 0: the half in front
    d = np.cos(phi)[:, None] * a + np.sin(phi)[:, None] * b
    front = np.ones(len(d), bool) if camera.wide else d[:, 2] > 1e-6
    pix = np.full((len(d), 2), np.nan)
    if front.any():
        p, valid = camera.rays_to_pixels(d[front], return_valid=True)
        pix[front] = p
        keep = np.zeros(len(d), bool)
        keep[np.flatnonzero(front)[valid]] = True
        pix[~keep] = np.nan
    w, h = camera.size
    on = np.all(np.isfinite(pix), axis=1) & np.all((pix >= -2.0) & (pix <= np.array([w + 1.0, h + 1.0])), axis=1)
    runs, start = [], None
    for i, flag in enumerate(np.append(on, False)):
        if flag and start is None:
            start = i
        elif not flag and start is not None:
            if i - start >= 2:
                runs.append(pix[start:i])
            start = None
    return runs


def epipolar_curves(points_left, points_right, camera_left, camera_right, R, t):
    """Epipolar curves of matches in both images, through each camera's lens model.

    Parameters
    ----------
    points_left, points_right : (K, 2) array_like
        Matched pixels.
    camera_left, camera_right : Camera
    R : (3, 3) array_like
    t : (3,) array_like
        ``X_right = R @ X_left + t``; ``E = [t]x R``.

    Returns
    -------
    in_left, in_right : list of K lists of (M, 2) ndarray
        ``in_right[k]``: polylines (pixels of the right image) of the epipolar plane of the
        left ray ``k`` (normal ``E l`` in the right frame), which the true match ``k`` lies
        on; ``in_left[k]`` likewise in the left image (normal ``E^T r``). Pieces of a curve
        that leave the image or the model's valid region are separate polylines.
    """
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    E = geometry.essential_matrix(R, t / np.linalg.norm(t))
    rays_l, _, valid_l = camera_left.pixels_to_rays(points_left, return_valid=True)
    rays_r, _, valid_r = camera_right.pixels_to_rays(points_right, return_valid=True)
    in_left, in_right = [], []
    for k in range(len(rays_l)):
        ok = valid_l[k] and valid_r[k]
        n_r = E @ rays_l[k] if ok else None
        n_l = E.T @ rays_r[k] if ok else None
        good_r = ok and np.linalg.norm(n_r) > 1e-12
        good_l = ok and np.linalg.norm(n_l) > 1e-12
        in_right.append(_plane_curve(camera_right, n_r) if good_r else [])
        in_left.append(_plane_curve(camera_left, n_l) if good_l else [])
    return in_left, in_right


def _spread_subset(points, mask, count, grid=(4, 3), size=None):
    """Indices (<= count) of ``mask``'s points spread over the image: one per grid cell first."""
    idx = np.flatnonzero(mask)
    if len(idx) <= count:
        return idx
    p = points[idx]
    w, h = size if size is not None else (p[:, 0].max() + 1, p[:, 1].max() + 1)
    gx, gy = grid
    chosen = []
    for j in range(gy):
        for i in range(gx):
            c = np.array([(i + 0.5) * w / gx, (j + 0.5) * h / gy])
            d = np.linalg.norm(p - c, axis=1)
            inside = (np.floor(p[:, 0] * gx / w) == i) & (np.floor(p[:, 1] * gy / h) == j)
            if inside.any():
                chosen.append(int(idx[np.flatnonzero(inside)[np.argmin(d[inside])]]))
    rest = np.setdiff1d(idx, chosen)
    if len(chosen) < count and len(rest):
        extra = np.random.default_rng(0).choice(rest, min(count - len(chosen), len(rest)), replace=False)
        chosen.extend(int(x) for x in extra)
    return np.array(sorted(chosen[:count]), dtype=int)


# ---------------------------------------------------------------------------
# Drawing helpers


def _resize(img, scale):
    if abs(scale - 1.0) < 1e-9:
        return img.copy()
    h, w = img.shape[:2]
    size = (max(1, int(round(w * scale))), max(1, int(round(h * scale))))
    return cv2.resize(img, size, interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR)


_SHIFT = 4  # sub-pixel bits of cv2 drawing


def _fixed(p):
    return tuple(int(round(c * (1 << _SHIFT))) for c in p)


def _line(img, p, q, colour, thickness=1):
    cv2.line(img, _fixed(p), _fixed(q), colour, thickness, cv2.LINE_AA, _SHIFT)


def _circle(img, p, r, colour, thickness=1):
    cv2.circle(img, _fixed(p), int(round(r * (1 << _SHIFT))), colour, thickness, cv2.LINE_AA, _SHIFT)


def _text(img, text, org, scale=0.45, colour=_WHITE, thickness=1, outline=True, box=False):
    org = (int(org[0]), int(org[1]))
    if box:  # a dark band behind a label on a photograph
        (tw, th), base = cv2.getTextSize(text, _FONT, scale, thickness)
        x, y = org
        sub = img[max(y - th - 4, 0):y + base + 2, max(x - 4, 0):x + tw + 4]
        sub[:] = (sub * 0.3).astype(np.uint8)
        outline = False
    if outline:
        cv2.putText(img, text, org, _FONT, scale, (0, 0, 0), thickness + 2, cv2.LINE_AA)
    cv2.putText(img, text, org, _FONT, scale, colour, thickness, cv2.LINE_AA)


def _display(image, scale):
    """A BGR uint8 copy of ``image`` resized by ``scale``.

    Shrunk a lot (a camera's 24-61 Mpx shown at 960 px), the image is resized first and
    converted after: converting a 50 Mpx image to BGR costs 150 MB and a second per figure.
    """
    if scale < 0.5:
        for src, sc, out in _DISPLAY_CACHE:  # the figures of one view share their reduced images
            if src is image and sc == scale:
                return out.copy()
        img = np.asarray(image)
        if img.dtype == np.bool_ or img.dtype == np.float16:
            img = img.astype(np.float32)
        out = to_bgr8(_resize(img, scale))
        _DISPLAY_CACHE.append((image, scale, out))
        return out.copy()
    return _resize(to_bgr8(image), scale)


# (image, scale, reduced copy) while one view's figures are drawn (:func:`_build` clears it).
_DISPLAY_CACHE = []


def _side_by_side(left, right, max_width):
    """Both images at one height (the lower one's: never scaled up), side by side, at most ``max_width`` wide.

    Returns the canvas, the scale of each image and the x offset of the right one.
    """
    a, b = np.asarray(left), np.asarray(right)
    h = min(a.shape[0], b.shape[0])
    sa, sb = h / a.shape[0], h / b.shape[0]
    width = a.shape[1] * sa + b.shape[1] * sb
    k = min(1.0, max_width / width)
    sa, sb = sa * k, sb * k
    A, B = _display(a, sa), _display(b, sb)
    H = max(A.shape[0], B.shape[0])
    canvas = np.zeros((H, A.shape[1] + B.shape[1], 3), np.uint8)
    canvas[:A.shape[0], :A.shape[1]] = A
    canvas[:B.shape[0], A.shape[1]:] = B
    return canvas, sa, sb, A.shape[1]


def _palette(n):
    """``n`` distinct saturated BGR colours."""
    hsv = np.zeros((1, max(n, 1), 3), np.uint8)
    hsv[0, :, 0] = (np.arange(max(n, 1)) * 180 // max(n, 1)).astype(np.uint8)
    hsv[0, :, 1] = 230
    hsv[0, :, 2] = 255
    return [tuple(int(c) for c in x) for x in cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)[0][:n]]


def _nice_step(span, ticks=6):
    raw = span / max(ticks, 1)
    mag = 10 ** math.floor(math.log10(raw)) if raw > 0 else 1.0
    for m in (1, 2, 2.5, 5, 10):
        if raw <= m * mag:
            return m * mag
    return 10 * mag


# ---------------------------------------------------------------------------
# Figures


def _fig_matches(view, pl, pr, inl, max_width):
    canvas, sa, sb, ox = _side_by_side(view.image_left, view.image_right, max_width)
    n = len(pl)
    rng = np.random.default_rng(0)
    order = rng.permutation(n)[:MAX_MATCH_LINES] if n > MAX_MATCH_LINES else np.arange(n)
    mask = np.ones(n, bool) if inl is None else inl
    thick = 1
    for i in sorted(order, key=lambda i: bool(mask[i])):  # inliers drawn last (on top)
        colour = _YELLOW if inl is None else (_GREEN if mask[i] else _RED)
        p = pl[i] * sa
        q = pr[i] * sb + [ox, 0]
        _line(canvas, p, q, colour, thick)
        _circle(canvas, p, 2, colour, 1)
        _circle(canvas, q, 2, colour, 1)
    if inl is None:
        _text(canvas, f"{n} matches (showing {len(order)}), no inlier classification", (8, 20), box=True)
        caption = (f"Left and right images side by side; yellow: matches, not classified (no pose and no inlier "
                   f"mask) ({len(order)} of {n} drawn, chosen at random with seed 0).")
        return canvas, caption
    _text(canvas, f"{int(mask.sum())} inliers / {n} matches (showing {len(order)})", (8, 20), box=True)
    caption = (f"Left and right images side by side; green: inliers, red: outliers "
               f"({len(order)} of {n} matches drawn, chosen at random with seed 0).")
    return canvas, caption


def _fig_epipolar(view, pl, pr, inl, pose, max_width):
    R, t = pose
    cl, cr = view.camera_left, view.camera_right
    mask = np.ones(len(pl), bool) if inl is None else inl
    idx = _spread_subset(pl, mask, EPIPOLAR_LINES, size=cl.size)
    if len(idx) == 0:
        return None, None
    in_left, in_right = epipolar_curves(pl[idx], pr[idx], cl, cr, R, t)
    canvas, sa, sb, ox = _side_by_side(view.image_left, view.image_right, max_width)
    colours = _palette(len(idx))
    for k, i in enumerate(idx):
        c = colours[k]
        for curve in in_left[k]:
            cv2.polylines(canvas, [np.round(curve * sa * (1 << _SHIFT)).astype(np.int32)], False, c, 1,
                          cv2.LINE_AA, _SHIFT)
        for curve in in_right[k]:
            pts = (curve * sb + [ox, 0]) * (1 << _SHIFT)
            cv2.polylines(canvas, [np.round(pts).astype(np.int32)], False, c, 1, cv2.LINE_AA, _SHIFT)
        _circle(canvas, pl[i] * sa, 4, c, 2)
        _circle(canvas, pr[i] * sb + [ox, 0], 4, c, 2)
    cv2.line(canvas, (ox, 0), (ox, canvas.shape[0] - 1), _WHITE, 1)
    caption = (f"{len(idx)} inliers spread over the left image, one colour each: circles are the matched "
               f"points, curves the epipolar lines of the match in the other image from E = [t]x R through "
               f"each camera's lens model (curved where the lens distorts). Each circle should sit on the "
               f"curve of its colour.")
    return canvas, caption


def _fig_residuals(res, inl, sigma, threshold, width=640, height=360):
    ok = np.isfinite(res)
    r_in = res[inl & ok]
    r_out = res[~inl & ok]
    if len(r_in) == 0:
        return None, None
    sigma = _num(sigma) or float(np.std(r_in)) or 1.0
    threshold = _num(threshold) or 3.0 * sigma
    lim = 2.0 * threshold
    bins = 41
    edges = np.linspace(-lim, lim, bins + 1)
    h_in, _ = np.histogram(np.clip(r_in, -lim, lim), edges)
    h_out, _ = np.histogram(r_out[np.abs(r_out) <= lim], edges)
    beyond = int(np.sum(np.abs(r_out) > lim))
    img = np.full((height, width, 3), 255, np.uint8)
    x0, x1, y0, y1 = 60, width - 20, height - 50, 40  # plot area (y0 bottom)
    bw = (edges[1] - edges[0])
    gauss_peak = len(r_in) * bw / (sigma * math.sqrt(2 * math.pi))
    top = max(1.0, float((h_in + h_out).max()), gauss_peak) * 1.1

    def X(v):
        return x0 + (v + lim) / (2 * lim) * (x1 - x0)

    def Y(c):
        return y0 - c / top * (y0 - y1)

    for k in range(bins):
        xa, xb = int(round(X(edges[k]))) + 1, int(round(X(edges[k + 1]))) - 1
        if h_in[k]:
            cv2.rectangle(img, (xa, int(round(Y(h_in[k])))), (xb, y0), (90, 180, 90), -1)
        if h_out[k]:
            cv2.rectangle(img, (xa, int(round(Y(h_in[k] + h_out[k])))), (xb, int(round(Y(h_in[k])))),
                          (170, 170, 240), -1)
    # Expected histogram of N(0, sigma), scaled to the inlier count.
    v = np.linspace(-lim, lim, 300)
    g = gauss_peak * np.exp(-0.5 * (v / sigma) ** 2)
    pts = np.stack([X(v), Y(g)], axis=1)
    cv2.polylines(img, [np.round(pts * (1 << _SHIFT)).astype(np.int32)], False, (30, 30, 30), 1, cv2.LINE_AA, _SHIFT)
    for s, colour, label in ((sigma, (200, 120, 0), "sigma"), (threshold, (0, 0, 200), "thr")):
        for sign in (-1, 1):
            x = int(round(X(sign * s)))
            for yy in range(y1, y0, 8):  # dashed
                cv2.line(img, (x, yy), (x, min(yy + 4, y0)), colour, 1)
        _text(img, f"{label} {s:.3g}", (int(X(s)) + 3, y1 + (12 if label == "sigma" else 26)), 0.4, colour,
              outline=False)
    # Axes and ticks.
    cv2.line(img, (x0, y0), (x1, y0), (0, 0, 0), 1)
    cv2.line(img, (x0, y0), (x0, y1), (0, 0, 0), 1)
    step = _nice_step(2 * lim)
    for tv in np.arange(-math.floor(lim / step) * step, lim + 1e-9, step):
        x = int(round(X(tv)))
        cv2.line(img, (x, y0), (x, y0 + 4), (0, 0, 0), 1)
        label = f"{tv:.3g}"
        (tw, _), _ = cv2.getTextSize(label, _FONT, 0.38, 1)
        _text(img, label, (x - tw // 2, y0 + 17), 0.38, (0, 0, 0), outline=False)
    cstep = max(1, int(_nice_step(top, 5)))
    for c in range(0, int(top) + 1, cstep):
        y = int(round(Y(c)))
        cv2.line(img, (x0 - 4, y), (x0, y), (0, 0, 0), 1)
        (tw, _), _ = cv2.getTextSize(str(c), _FONT, 0.38, 1)
        _text(img, str(c), (x0 - 7 - tw, y + 4), 0.38, (0, 0, 0), outline=False)
    _text(img, "Sampson residual [px]", ((x0 + x1) // 2 - 80, height - 12), 0.45, (0, 0, 0), outline=False)
    _text(img, "pairs per bin", (5, y1 - 14), 0.42, (0, 0, 0), outline=False)
    rms = float(np.sqrt(np.mean(r_in ** 2)))
    _text(img, f"{len(r_in)} inliers, RMS {rms:.3g} px; {beyond} outliers beyond +-{lim:.3g} px",
          (x0 + 120, 20), 0.42, (0, 0, 0), outline=False)
    caption = (f"Signed Sampson residuals (pixels) under the reported pose; green: inliers, pink: outliers "
               f"within the plotted range ({beyond} beyond it); black curve: the histogram expected from "
               f"Gaussian noise with sigma = {sigma:.3g} px; blue dashes: ±sigma, red dashes: ±threshold "
               f"{threshold:.3g} px.")
    return img, caption


def _colourbar(height, width=14):
    ramp = np.linspace(255, 0, height).astype(np.uint8)[:, None].repeat(width, axis=1)
    return cv2.applyColorMap(ramp, cv2.COLORMAP_TURBO)


def _fig_inlier_map(view, pl, res, inl, threshold, max_width):
    base = np.asarray(view.image_left)
    h, w = base.shape[:2]
    bar_w = 70
    scale = min(1.0, max(max_width - bar_w, 40) / w)
    img = (_display(base, scale).astype(np.float32) * 0.45).astype(np.uint8)
    img = cv2.cvtColor(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), cv2.COLOR_GRAY2BGR)
    H, W = img.shape[:2]
    thr = _num(threshold)
    if thr is None or thr <= 0:
        finite = np.abs(res[inl & np.isfinite(res)])
        thr = float(finite.max()) if len(finite) and finite.max() > 0 else 1.0
    # Coverage: cells of an 8 x 6 grid without inliers are hatched.
    gx, gy = 8, 6
    cells = np.zeros((gy, gx), int)
    p_in = pl[inl]
    if len(p_in):
        ci = np.clip((p_in[:, 0] / w * gx).astype(int), 0, gx - 1)
        cj = np.clip((p_in[:, 1] / h * gy).astype(int), 0, gy - 1)
        np.add.at(cells, (cj, ci), 1)
    for j in range(gy):
        for i in range(gx):
            xa, xb = int(i * W / gx), int((i + 1) * W / gx) - 1
            ya, yb = int(j * H / gy), int((j + 1) * H / gy) - 1
            cv2.rectangle(img, (xa, ya), (xb, yb), (90, 90, 90), 1)
            if cells[j, i] == 0:
                for d in range(-(yb - ya), xb - xa, 10):
                    cv2.line(img, (xa + max(d, 0), ya + max(-d, 0)),
                             (xa + min(d + yb - ya, xb - xa), ya + min(xb - xa - d, yb - ya)), (120, 60, 60), 1)
    for i in np.flatnonzero(~inl):
        p = pl[i] * scale
        s = 3
        _line(img, p - [s, s], p + [s, s], (200, 0, 200), 1)
        _line(img, p - [s, -s], p + [s, -s], (200, 0, 200), 1)
    ramp = cv2.applyColorMap(np.arange(256, dtype=np.uint8)[:, None], cv2.COLORMAP_TURBO)[:, 0]
    for i in np.flatnonzero(inl):
        v = res[i]
        if not np.isfinite(v):
            continue
        c = tuple(int(x) for x in ramp[int(np.clip(abs(v) / thr, 0, 1) * 255)])
        _circle(img, pl[i] * scale, 3, c, -1)
    canvas = np.full((H, W + bar_w, 3), 255, np.uint8)
    canvas[:, :W] = img
    bh = max(20, H - 40)
    canvas[20:20 + bh, W + 8:W + 22] = _colourbar(bh)
    for frac, label in ((0.0, "0"), (1 / 3, f"{thr / 3:.2g}"), (1.0, f"{thr:.2g}")):
        y = int(20 + (1 - frac) * (bh - 1))
        cv2.line(canvas, (W + 22, y), (W + 26, y), (0, 0, 0), 1)
        _text(canvas, label, (W + 28, y + 4), 0.38, (0, 0, 0), outline=False)
    _text(canvas, "|r| px", (W + 6, 14), 0.38, (0, 0, 0), outline=False)
    covered = int(np.sum(cells > 0))
    caption = (f"Left image (dimmed) with each inlier as a dot coloured by |Sampson residual| from 0 (blue) to "
               f"the threshold {thr:.3g} px (red); magenta crosses: outliers; hatched cells of the 8x6 grid "
               f"hold no inlier ({covered} of {gx * gy} cells covered).")
    return canvas, caption, covered


def _fig_rectified(view, pl, pr, inl, pose, max_width):
    from .rectify import preview, rectify_pair

    cl, cr = view.camera_left, view.camera_right
    R, t = pose
    kwargs = {}
    if pl is not None:
        kwargs = dict(points_left=pl, points_right=pr, inliers=inl)
    # A large image is rectified straight into a preview of twice the figure's width (OpenCV's
    # rectified cameras scaled uniformly, rectify_pair(size=...)): full-size maps of a 50 Mpx
    # pair cost 800 MB and 13 s for a picture shown at 960 px. The rescale is uniform, so the
    # vertical disparities are the full-size ones times the scale, and are divided by it.
    w0, h0 = cl.size
    shrink = 1.0
    if w0 > 4 * max_width:
        out_size = (2 * max_width, max(1, int(round(h0 * 2 * max_width / w0))))
        shrink = min(out_size[0] / w0, out_size[1] / h0)
        kwargs["size"] = out_size
    rect = rectify_pair(view.image_left, view.image_right, cl, cr, R, t, **kwargs)
    img = preview(rect, lines=16)
    scale = min(1.0, max_width / img.shape[1])
    img = _resize(img, scale)
    q = rect.quality
    if q and shrink != 1.0:
        q = {k: (v / shrink if k in ("median_px", "p95_px", "max_px") else v) for k, v in q.items()}
    extra = ""
    filled = min(float(np.mean(np.asarray(im).reshape(im.shape[0], im.shape[1], -1).any(axis=2)))
                 for im in (rect.left, rect.right))
    if filled < 0.2:
        extra = (f" Warning: only {100 * filled:.0f}% of a rectified image holds image content: OpenCV's "
                 f"rectification of this pair (the R1, P1, R2, P2 written to extrinsics.yml) maps most of the "
                 f"view outside the image; check them before using the rectified pair.")
        _text(img, f"rectified images {100 * filled:.0f}% filled", (8, img.shape[0] - 10), box=True,
              colour=(0, 200, 255))
    if q and q.get("n"):
        extra += (f" Vertical disparity of {q['n']} inliers after rectification: median {q['median_px']:.3g} px, "
                 f"95% {q['p95_px']:.3g} px, max {q['max_px']:.3g} px (rectified pixels, axis {q['axis']}).")
        _text(img, f"|dy| median {q['median_px']:.2g} px, 95% {q['p95_px']:.2g} px", (8, 20), box=True)
    how = ("pinhole targets, maps from the camera models" if rect.model == "model" else "cv2.stereoRectify")
    caption = (f"Both images rectified with the reported pose ({how}, as in extrinsics.yml); green: "
               "guide rows. The same scene point must lie on the same row in both halves." + extra)
    return img, caption, q


def _build(view, max_width=960):
    """Figures, captions and notes of a view: ``(figs, captions, notes, stats)``."""
    try:
        return _build_figures(view, max_width)
    finally:
        _DISPLAY_CACHE.clear()  # never keeps a job's images alive


def _build_figures(view, max_width):
    figs, captions, notes, stats = {}, {}, [], {}
    pl, pr, inl = _check_view(view)
    pose = _pose(view.record)
    have_images = view.image_left is not None and view.image_right is not None
    have_cams = view.camera_left is not None and view.camera_right is not None
    fits = {}  # each image that is there and has its camera's size
    for side, img, cam in (("left", view.image_left, view.camera_left), ("right", view.image_right,
                                                                         view.camera_right)):
        fits[side] = img is not None
        if img is not None and cam is not None:
            h, w = np.asarray(img).shape[:2]
            if (w, h) != tuple(cam.size):
                fits[side] = False
                notes.append(f"the {side} image is {w}x{h} but its camera is {cam.size[0]}x{cam.size[1]}: "
                             f"the figures drawn with the camera on this image are left out")
    have_images_for_cams = fits["left"] and fits["right"]
    res = None
    if pl is not None and len(pl) and pose is not None and have_cams:
        res = sampson_residuals_px(pl, pr, view.camera_left, view.camera_right, *pose)
        if inl is None:
            thr = _num(view.record.get("threshold_px"))
            inl = np.abs(np.nan_to_num(res, nan=np.inf)) < (thr if thr is not None else 3.0)
        finite = np.isfinite(res) & inl
        stats["residual_rms_px"] = float(np.sqrt(np.mean(res[finite] ** 2))) if finite.any() else None

    def attempt(name, fn):
        try:
            out = fn()
        except (InputError, cv2.error, ValueError, np.linalg.LinAlgError) as exc:
            notes.append(f"figure '{name}' not drawn: {exc}")
            return None
        if out is None or out[0] is None:
            return out
        figs[name], captions[name] = out[0], out[1]
        return out

    if have_images and pl is not None and len(pl):
        attempt("matches", lambda: _fig_matches(view, pl, pr, inl, max_width))
    if have_images_for_cams and pl is not None and len(pl) and pose is not None and have_cams:
        attempt("epipolar", lambda: _fig_epipolar(view, pl, pr, inl, pose, max_width))
    if res is not None:
        attempt("residuals", lambda: _fig_residuals(res, inl, view.record.get("sigma_px"),
                                                    view.record.get("threshold_px"), width=min(640, max_width)))
        if fits["left"]:
            out = attempt("inlier_map", lambda: _fig_inlier_map(view, pl, res, inl, view.record.get("threshold_px"),
                                                                max_width))
            if out:
                stats["cells_covered"] = out[2]
    if have_images_for_cams and have_cams and pose is not None:
        if can_rectify(view.camera_left, view.camera_right):
            out = attempt("rectified", lambda: _fig_rectified(view, pl, pr, inl, pose, max_width))
            if out and out[2]:
                stats["vertical_disparity"] = out[2]
        else:
            notes.append(f"no rectified preview: OpenCV cannot rectify a {view.camera_left.model} camera with a "
                         f"{view.camera_right.model} camera")
    missing = [what for what, have in (("images", have_images), ("matched points", pl is not None),
                                       ("cameras", have_cams)) if not have]
    if missing and not figs:
        notes.append(f"no figures: the report was given no {' or '.join(missing)} for this pair")
    if pose is None:
        notes.append(f"no pose (status {view.record.get('status')}): figures that need R and t are not drawn")
    return figs, captions, notes, stats


def pair_figures(view: PairView, *, max_width=960) -> dict[str, np.ndarray]:
    """The figures of one pair, BGR uint8 arrays keyed by name.

    Parameters
    ----------
    view : PairView
    max_width : int
        Width limit of every figure in pixels (images are scaled down, never up).

    Returns
    -------
    dict of str to (h, w, 3) uint8 ndarray
        Any of (:data:`FIGURES`):

        - ``"matches"``: both images side by side at one height, inlier lines green,
          outliers red, at most 300 lines (seeded subsample); needs images and points.
        - ``"epipolar"``: about 12 inliers spread over the left image, each with its
          epipolar curve in the other image through the camera's lens model
          (:func:`epipolar_curves`); needs a pose, cameras, images and points.
        - ``"residuals"``: histogram of the signed Sampson residuals in px
          (:func:`sampson_residuals_px`), inliers green, outliers pink, with ±sigma,
          ±threshold and the expected Gaussian; needs a pose, cameras and points.
        - ``"inlier_map"``: the left image dimmed, inliers as dots coloured by
          ``|residual| / threshold``, outliers as crosses, grid cells without inliers
          hatched.
        - ``"rectified"``: :func:`stereo_ro.rectify.rectify_pair` + :func:`~stereo_ro.rectify.preview`
          with guide rows; both cameras of one model and a pose.

        Figures that cannot be made (no pose, no images, mixed camera models) are absent.

    Raises
    ------
    InputError
        Points of different lengths or an inlier mask of the wrong shape.
    """
    return _build(view, max_width=max_width)[0]


# ---------------------------------------------------------------------------
# HTML


_CSS = """
body{font-family:system-ui,-apple-system,'Segoe UI',Roboto,sans-serif;margin:0 auto;max-width:1100px;
padding:16px 24px;color:#222;background:#fafafa;line-height:1.4}
h1{margin:0 0 12px}h2{margin-top:32px;border-bottom:2px solid #ddd;padding-bottom:4px}
h3{margin:20px 0 6px}
.verdict{border-radius:8px;padding:12px 18px;margin:12px 0;border:2px solid}
.verdict .big{font-size:1.5em;font-weight:700}
.ok{background:#e6f4e6;border-color:#3a9a3a}.warn{background:#fff4dc;border-color:#d89a00}
.bad{background:#fbe5e5;border-color:#c83a3a}
.badge{display:inline-block;padding:1px 8px;border-radius:10px;font-size:.85em;font-weight:600;color:#fff}
.badge.ok{background:#3a9a3a}.badge.warn{background:#d89a00}.badge.bad{background:#c83a3a}
table{border-collapse:collapse;margin:8px 0;font-size:.9em;background:#fff}
th,td{border:1px solid #ccc;padding:3px 8px;text-align:right;vertical-align:top}
th{background:#eee}td.l,th.l{text-align:left}
tr.bad td{background:#fdf0f0}tr.warn td{background:#fffaf0}
code,pre{font-family:ui-monospace,Menlo,Consolas,monospace;font-size:.88em}
pre{background:#fff;border:1px solid #ddd;padding:8px;overflow-x:auto}
figure{margin:12px 0;background:#fff;border:1px solid #ddd;padding:6px;display:inline-block;max-width:100%}
figure img{max-width:100%;height:auto;display:block}
figcaption{font-size:.85em;color:#444;margin-top:4px;max-width:960px}
ul.warn li{color:#8a5a00}.note{color:#666;font-size:.9em}
footer{margin-top:40px;border-top:1px solid #ccc;padding-top:8px;font-size:.85em;color:#555}
nav a{margin-right:10px}
"""


def _encode(img, photo, quality):
    ok, buf = cv2.imencode(".jpg" if photo else ".png", img,
                           [cv2.IMWRITE_JPEG_QUALITY, int(quality)] if photo else [cv2.IMWRITE_PNG_COMPRESSION, 9])
    if not ok:
        raise InputError("cv2.imencode failed on a report figure")
    return ("image/jpeg" if photo else "image/png"), base64.b64encode(buf.tobytes()).decode("ascii")


def _encode_figures(figs, budget, quality=85):
    """``{name: (mime, base64, w, h)}``; photos re-encoded smaller until under ``budget`` bytes.

    Each retry scales the photographs by the square root of the byte ratio still to be
    saved (JPEG size goes with the area), with the quality lowered by 5 (at least 60).
    """
    scale, q = 1.0, int(quality)
    out = {}
    for _ in range(6):
        out = {}
        for name in FIGURES:
            if name not in figs:
                continue
            img = figs[name]
            photo = _PHOTO.get(name, True)
            if photo and scale < 1.0:
                img = _resize(img, scale)
            mime, data = _encode(img, photo, q)
            out[name] = (mime, data, img.shape[1], img.shape[0])
        total = sum(len(v[1]) for v in out.values())
        if total <= budget:
            break
        photos = sum(len(v[1]) for k, v in out.items() if _PHOTO.get(k, True))
        if photos == 0 or scale < 0.2:
            break
        scale *= min(0.9, math.sqrt(max(budget - (total - photos), 0.04 * photos) / photos) * 0.95)
        q = max(60, q - 5)
    return out


def _vec(v, digits=5):
    a = np.asarray(v, dtype=np.float64).ravel()
    return "(" + ", ".join("–" if not np.isfinite(x) else f"{x:.{digits}f}" for x in a) + ")"


def _pose_summary(record):
    """Rows ``(label, value)`` of the pose of a record."""
    rows = []
    R = _rotation(record)
    pose = _pose(record)
    if R is not None:
        rows.append(("rotation angle", f"{math.degrees(float(geometry.rotation_angle(R, np.eye(3)))):.4f}°"))
        q = record.get("q")
        if q is not None:
            rows.append(("q (w, x, y, z)", _vec(q, 6)))
    if pose is not None:
        R, t = pose
        t = t / np.linalg.norm(t)
        rows.append(("t (right frame, unit)", _vec(t, 5)))
        c = -R.T @ t
        rows.append(("right camera centre in the left frame (unit)", _vec(c, 5)))
    elif R is not None:
        rows.append(("t", "none: the baseline is not determined"))
    for key, label in (("rotation_sigma_deg", "rotation sigma"), ("baseline_sigma_deg", "baseline direction sigma")):
        if _num(record.get(key)) is not None:
            rows.append((label, f"{_fmt(record.get(key), 3)}°"))
    if record.get("matches") is not None:
        rows.append(("inliers / matches", f"{record.get('inliers', '–')} / {record.get('matches')}"))
    for key, label in (("rms_px", "RMS"), ("sigma_px", "sigma"), ("threshold_px", "inlier threshold")):
        if _num(record.get(key)) is not None:
            rows.append((label, f"{_fmt(record.get(key), 3)} px"))
    model = (record.get("diagnostics") or {}).get("noise_model") or {}
    if model.get("components") == 2:
        # The inliers' two noise scales (stereo_ro.noise): each pair weighted by its own.
        scales = ", ".join(f"{_fmt(s, 3)} px ({_fmt(100 * f, 2)} %)"
                           for s, f in zip(model.get("sigmas_px", []), model.get("fractions", [])))
        rows.append(("inlier noise, two scales", scales))
    return rows


def _kv_table(rows):
    return "<table>" + "".join(f"<tr><th class=l>{_e(k)}</th><td class=l>{_e(v)}</td></tr>" for k, v in rows) + \
        "</table>"


def _matrix_html(R):
    if R is None:
        return ""
    lines = "\n".join("  ".join(f"{x:+.6f}" for x in row) for row in R)
    return f"<pre>R =\n{_e(lines)}</pre>"


def _opencv_diff(record):
    """``(rotation_diff_deg, baseline_diff_deg)`` of the OpenCV comparison, or Nones."""
    cv = record.get("opencv") or {}
    if not isinstance(cv, dict) or not cv.get("ok"):
        return None, None
    return _num(cv.get("rotation_angle_deg")), _num(cv.get("baseline_angle_deg"))


def _flag_map(pooled):
    out = {}
    if pooled:
        for f in pooled.get("pairs_flagged") or []:
            if isinstance(f, dict) and "name" in f:
                out[str(f["name"])] = f
    return out


def _used_count(pooled):
    """Number of pairs in the pooled solve: ``pairs_used`` is a list of names or a count."""
    used = pooled.get("pairs_used")
    if isinstance(used, (list, tuple)):
        return len(used)
    f = _num(used)
    return None if f is None else int(f)


def _used_names(pooled):
    used = (pooled or {}).get("pairs_used")
    return {str(u) for u in used} if isinstance(used, (list, tuple)) else None


def default_figures_for(pairs, flagged):
    """Indices of the pairs that get full figures by default.

    Every pair up to ``FIGURES_ALL_UP_TO`` pairs; beyond that the first ``FIGURES_FIRST``,
    the flagged (names in ``flagged``) and the failed ones, so a long job's report stays small.
    """
    names = set()
    if len(pairs) <= FIGURES_ALL_UP_TO:
        return set(range(len(pairs)))
    for i, p in enumerate(pairs):
        if i < FIGURES_FIRST or p.name in flagged or _level(p.record) == "bad":
            names.add(i)
    return names


def _resolve_figures_for(pairs, figures_for, flagged):
    if figures_for is None:
        return default_figures_for(pairs, flagged)
    wanted = set()
    by_name = {p.name: i for i, p in enumerate(pairs)}
    for item in figures_for:
        if isinstance(item, (int, np.integer)) and not isinstance(item, bool):
            if -len(pairs) <= item < len(pairs):
                wanted.add(int(item) % len(pairs))
        elif str(item) in by_name:
            wanted.add(by_name[str(item)])
    return wanted


def _headline(pairs, pooled, warnings, flagged):
    """``(level, big text, detail html)`` of the verdict box."""
    levels = [_level(p.record) for p in pairs]
    usable = sum(1 for p in pairs if str(p.record.get("status")) in USABLE)
    if pooled is not None:
        level = _level(pooled)
        if level == "ok" and (flagged or warnings or "bad" in levels or "warn" in levels):
            level = "warn"
        big = f"Pooled result: {pooled.get('status', '?')}"
        detail = _e(pooled.get("message", ""))
        used = _used_count(pooled)
        if used is not None:
            detail += f"<br>{used} pair(s) pooled, {len(flagged)} flagged, {usable} of {len(pairs)} usable alone."
    elif len(pairs) == 1:
        rec = pairs[0].record
        level = _level(rec)
        if level == "ok" and warnings:
            level = "warn"
        big = f"{pairs[0].name}: {rec.get('status', '?')}"
        detail = _e(rec.get("message", ""))
    else:
        if not pairs or usable == 0:
            level = "bad"
        elif "bad" in levels or "warn" in levels or warnings:
            level = "warn"
        else:
            level = "ok"
        big = f"{usable} of {len(pairs)} pairs usable"
        detail = "statuses: " + _e(", ".join(sorted({str(p.record.get('status')) for p in pairs})))
    word = {"ok": "OK", "warn": "CHECK", "bad": "FAILED"}[level]
    return level, f"{word} — {big}", detail


def _to_pooled(record, pooled):
    """``(rotation_deg, baseline_deg)`` of a pair's pose from the pooled pose (Nones where unknown)."""
    if pooled is None:
        return None, None
    R, Rp = _rotation(record), _rotation(pooled)
    P, Pp = _pose(record), _pose(pooled)
    drot = math.degrees(float(geometry.rotation_angle(R, Rp))) if R is not None and Rp is not None else None
    dbase = math.degrees(float(geometry.direction_angle(P[1], Pp[1]))) if P is not None and Pp is not None else None
    return drot, dbase


def _pair_tests(pairs, pooled):
    """Each pair's ``delta_chi2`` of the pooled solve (None where the pair was not tested)."""
    tests = {str(t.get("name")): _num(t.get("delta_chi2")) for t in (pooled or {}).get("pair_tests") or []
             if isinstance(t, dict)}
    return [tests.get(p.name) for p in pairs]


def _fig_consistency(pairs, pooled, flagged, width=900, panel_h=150):
    """Each pair against the pooled pose: rotation and baseline deviation with 3-sigma bars, and the
    test that decides (delta chi-square, 5 dof, on a log scale, with its threshold)."""
    n = len(pairs)
    devs = [_to_pooled(p.record, pooled) for p in pairs]
    if n < 2 or sum(d[0] is not None for d in devs) < 2:
        return None
    chi = _pair_tests(pairs, pooled)
    threshold = _num((pooled or {}).get("flag_threshold_chi2"))
    panels = [("rotation_sigma_deg", 0, "rotation from pooled [deg]"),
              ("baseline_sigma_deg", 1, "baseline from pooled [deg]")]
    if threshold and any(c is not None for c in chi):
        panels.append((None, 2, "delta chi-square against the pooled pose (5 dof, log scale)"))
    img = np.full((len(panels) * (panel_h + 10) + 30, width, 3), 255, np.uint8)
    x0, x1 = 70, width - 20
    short_names = all(len(p.name) <= 4 for p in pairs)

    def X(i):
        return x0 + (i + 0.5) / n * (x1 - x0)

    for panel, (sig_key, k, label) in enumerate(panels):
        top_y, bot_y = 20 + panel * (panel_h + 10), 20 + panel * (panel_h + 10) + panel_h - 25
        if k == 2:
            vals = [None if c is None else math.log10(max(c, 0.1)) + 1.0 for c in chi]  # 0.1 -> 0 on the axis
            bars = [0.0] * n
            hi = max([v for v in vals if v is not None] + [math.log10(threshold) + 1.0]) * 1.1
        else:
            vals = [d[k] for d in devs]
            bars = [3 * (_num(p.record.get(sig_key)) or 0.0) for p in pairs]
            hi = max([v + b for v, b in zip(vals, bars) if v is not None] + [1e-6]) * 1.1

        def Y(v, hi=hi, top_y=top_y, bot_y=bot_y):
            return bot_y - min(v, hi) / hi * (bot_y - top_y)

        cv2.line(img, (x0, bot_y), (x1, bot_y), (0, 0, 0), 1)
        cv2.line(img, (x0, top_y), (x0, bot_y), (0, 0, 0), 1)
        ticks = ([(math.log10(t) + 1.0, f"{t:g}") for t in (0.1, 1, 10, 100, 1000, 10000)
                  if math.log10(t) + 1.0 <= hi] if k == 2 else
                 [(tv, f"{tv:.2g}") for tv in np.arange(0.0, hi + 1e-12, _nice_step(hi, 4))])
        for tv, lab in ticks:
            y = int(round(Y(tv)))
            cv2.line(img, (x0 - 4, y), (x0, y), (0, 0, 0), 1)
            (tw, _), _ = cv2.getTextSize(lab, _FONT, 0.35, 1)
            _text(img, lab, (x0 - 7 - tw, y + 4), 0.35, (0, 0, 0), outline=False)
        if k == 2:
            y = int(round(Y(math.log10(threshold) + 1.0)))
            for xs in range(x0, x1, 12):  # dashed: the flagging threshold
                cv2.line(img, (xs, y), (min(xs + 6, x1), y), _RED, 1)
        _text(img, label, (x0 + 6, top_y + 2), 0.42, (0, 0, 0), outline=False)
        every = max(1, int(math.ceil(n / 25)))
        for i, (p, v, b) in enumerate(zip(pairs, vals, bars)):
            x = int(round(X(i)))
            if i % every == 0:
                tick = p.name if short_names else str(i)
                (tw, _), _ = cv2.getTextSize(tick, _FONT, 0.33, 1)
                _text(img, tick, (x - tw // 2, bot_y + 14), 0.33, (0, 0, 0), outline=False)
            if v is None:
                cv2.drawMarker(img, (x, bot_y - 4), _GREY, cv2.MARKER_TILTED_CROSS, 7, 1)
                continue
            colour = _RED if p.name in flagged else ((40, 150, 40) if _level(p.record) != "bad" else (0, 140, 255))
            if b > 0:
                cv2.line(img, (x, int(round(Y(max(v - b, 0))))), (x, int(round(Y(v + b)))), colour, 1)
            cv2.circle(img, (x, int(round(Y(v)))), 3, colour, -1, cv2.LINE_AA)
    _text(img, "pair" if short_names else "pair index", (width // 2 - 30, img.shape[0] - 6), 0.42, (0, 0, 0),
          outline=False)
    return img


def _pair_row(i, view, flagged, anchor, pooled=None):
    rec = view.record
    lvl = _level(rec)
    R = _rotation(rec)
    rot = math.degrees(float(geometry.rotation_angle(R, np.eye(3)))) if R is not None else None
    drot, dbase = _opencv_diff(rec)
    flag = flagged.get(view.name)
    flag_txt = "" if flag is None else str(flag.get("reason", "flagged"))
    used = _used_names(pooled)
    if flag is None and used is not None and view.name not in used:
        flag_txt = "not in the pooled solve"
    cells = [
        f"<td class=l><a href='#{anchor}'>{_e(view.name)}</a></td>",
        f"<td class=l title='{_e(rec.get('message', ''))}'><span class='badge {lvl}'>{_e(rec.get('status', '?'))}"
        f"</span>{'<br><span class=note>' + _e(rec.get('message', '')) + '</span>' if lvl == 'bad' else ''}</td>",
        f"<td>{_e(rec.get('inliers', '–'))} / {_e(rec.get('matches', '–'))}</td>",
        f"<td>{_e(_fmt(rec.get('rms_px')))}</td>",
        f"<td>{_e(_fmt(rec.get('sigma_px')))}</td>",
        f"<td>{_e(_fmt(rot, 5))}</td>",
        f"<td>{_e(_fmt(rec.get('rotation_sigma_deg')))}</td>",
        f"<td>{_e(_fmt(rec.get('baseline_sigma_deg')))}</td>",
        f"<td>{_e(_fmt(drot))}</td>",
        f"<td>{_e(_fmt(dbase))}</td>",
        f"<td class=l>{_e(flag_txt)}</td>",
    ]
    if _pose(pooled or {}) is not None:
        dr, db = _to_pooled(rec, pooled)
        cells[-1:-1] = [f"<td>{_e(_fmt(dr))}</td>", f"<td>{_e(_fmt(db))}</td>"]
    cls = "bad" if lvl == "bad" else ("warn" if (lvl == "warn" or flag) else "")
    return f"<tr class='{cls}'>" + "".join(cells) + "</tr>"


def _opencv_section(pairs, anchors):
    rows = []
    for view, anchor in zip(pairs, anchors):
        rec = view.record
        cv = rec.get("opencv")
        if not isinstance(cv, dict):
            rows.append(f"<tr><td class=l><a href='#{anchor}'>{_e(view.name)}</a></td>"
                        f"<td class=l colspan=8>no OpenCV comparison in the record</td></tr>")
            continue
        drot, dbase = _opencv_diff(rec)
        rs, bs = _num(rec.get("rotation_sigma_deg")), _num(rec.get("baseline_sigma_deg"))
        zr = f"{drot / rs:.2g}" if drot is not None and rs else "–"
        zb = f"{dbase / bs:.2g}" if dbase is not None and bs else "–"
        rms = cv.get("sampson_rms_px") or {}
        inl = cv.get("inliers") if isinstance(cv.get("inliers"), dict) else {}
        tm = cv.get("time_s") or {}
        note = " ".join(str(x) for x in (cv.get("error"), cv.get("note")) if x)
        rows.append(
            f"<tr><td class=l><a href='#{anchor}'>{_e(view.name)}</a></td>"
            f"<td class=l>{_e(cv.get('method', '–'))}{'' if cv.get('ok') else ' (failed)'}</td>"
            f"<td>{_e(_fmt(drot))} <span class=note>({_e(zr)} σ)</span></td>"
            f"<td>{_e(_fmt(dbase))} <span class=note>({_e(zb)} σ)</span></td>"
            f"<td>{_e(_fmt(rms.get('stereo_ro') if isinstance(rms, dict) else None))} / "
            f"{_e(_fmt(rms.get('opencv') if isinstance(rms, dict) else None))}</td>"
            f"<td>{_e(inl.get('stereo_ro', '–'))} / {_e(inl.get('opencv', '–'))} / "
            f"{_e(inl.get('common', '–'))}</td>"
            f"<td>{_e(_fmt(tm.get('stereo_ro') if isinstance(tm, dict) else None))} / "
            f"{_e(_fmt(tm.get('opencv') if isinstance(tm, dict) else None))}</td>"
            f"<td class=l>{_e(note)}</td></tr>")
    head = ("<tr><th class=l>pair</th><th class=l>OpenCV method</th><th>rotation diff °</th>"
            "<th>baseline diff °</th><th>Sampson RMS px<br>stereo_ro / OpenCV</th>"
            "<th>inliers<br>stereo_ro / OpenCV / common</th><th>time s<br>stereo_ro / OpenCV</th>"
            "<th class=l>note</th></tr>")
    return ("<h2 id=opencv>stereo_ro vs OpenCV</h2><p class=note>OpenCV's findEssentialMat + recoverPose on the "
            "same matches and cameras. Differences are angles between the two rotations and between the two "
            "baseline directions; in brackets the difference in units of stereo_ro's own sigma (a few sigma is "
            "agreement; far more means one of the two is wrong, look at the Sampson RMS: the lower is the better "
            "fit of the same points).</p><table>" + head + "".join(rows) + "</table>")


def _anchor(i):
    return f"pair-{i}"


def _pair_section(i, view, flagged, figures, quality, max_width, budget):
    rec = view.record
    lvl = _level(rec)
    out = [f"<h2 id='{_anchor(i)}'>{_e(view.name)} <span class='badge {lvl}'>{_e(rec.get('status', '?'))}</span></h2>",
           f"<p>{_e(rec.get('message', ''))}</p>"]
    flag = flagged.get(view.name)
    if flag:
        out.append(f"<p class='verdict warn'>Flagged in the pooled solution: {_e(flag.get('reason', ''))} "
                   f"(rotation {_e(_fmt(flag.get('rotation_deg')))}°, baseline {_e(_fmt(flag.get('baseline_deg')))}° "
                   f"from the pooled pose)</p>")
    notes, stats = [], {}
    figs, captions = {}, {}
    if figures:
        figs, captions, notes, stats = _build(view, max_width=max_width)
    rows = _pose_summary(rec)
    if stats.get("residual_rms_px") is not None:
        rows.append(("inlier Sampson RMS (isotropic pixel scale)", f"{stats['residual_rms_px']:.3g} px"))
    vd = stats.get("vertical_disparity")
    if vd and vd.get("n"):
        rows.append(("vertical disparity after rectification", f"median {vd['median_px']:.3g} px, "
                     f"95% {vd['p95_px']:.3g} px"))
    if "cells_covered" in stats:
        rows.append(("left-image grid cells with inliers", f"{stats['cells_covered']} of 48"))
    out.append(_kv_table(rows))
    out.append(_matrix_html(_rotation(rec)))
    warns = list(rec.get("warnings") or [])
    if warns:
        out.append("<ul class=warn>" + "".join(f"<li>{_e(w)}</li>" for w in warns) + "</ul>")
    diag = rec.get("diagnostics")
    if isinstance(diag, dict) and diag:
        simple = [(k, v) for k, v in diag.items() if isinstance(v, (int, float, str, bool)) or v is None]
        if simple:
            out.append("<details><summary>diagnostics</summary>" +
                       _kv_table([(k, _fmt(v, 4) if isinstance(v, float) else v) for k, v in simple]) + "</details>")
    competing = rec.get("competing_minima") or []
    if competing:
        head = ("<tr><th>rotation from the answer</th><th>baseline from the answer</th><th>chi-square above the "
                "answer</th><th>inliers (behind a camera)</th><th>physical</th></tr>")
        body = "".join(f"<tr><td>{_e(_fmt(c.get('rotation_diff_deg')))}°</td><td>{_e(_fmt(c.get('baseline_diff_deg')))}°"
                       f"</td><td>{_e(_fmt(c.get('delta_chi2')))}</td><td>{_e(c.get('inliers'))} ({_e(c.get('behind'))})"
                       f"</td><td>{'yes' if c.get('physical') else 'no'}</td></tr>" for c in competing)
        out.append(f"<details><summary>competing minima ({len(competing)}; below 11.07 above the answer a physical "
                   f"one makes the status ambiguous)</summary><table>{head}{body}</table></details>")
    if not figures:
        out.append("<p class=note>Figures omitted for this pair (only some pairs get figures in a long report: "
                   "see figures_for).</p>")
    encoded = _encode_figures(figs, budget, quality) if figs else {}
    for name in FIGURES:
        if name in encoded:
            mime, data, w, h = encoded[name]
            out.append(f"<figure><img src='data:{mime};base64,{data}' width={w} height={h} "
                       f"alt='{_e(name)} of {_e(view.name)}'><figcaption><b>{_e(name)}</b>: "
                       f"{_e(captions[name])}</figcaption></figure>")
    for n in notes:
        out.append(f"<p class=note>{_e(n)}</p>")
    return "\n".join(out)


def _pooled_section(pooled, flagged):
    out = ["<h2 id=pooled>Pooled result</h2>",
           f"<p><span class='badge {_level(pooled)}'>{_e(pooled.get('status', '?'))}</span> "
           f"{_e(pooled.get('message', ''))}</p>"]
    rows = _pose_summary(pooled)
    if _used_count(pooled) is not None:
        names = _used_names(pooled)
        rows.append(("pairs pooled", f"{_used_count(pooled)}" + (f": {', '.join(sorted(names))}" if names else "")))
    out.append(_kv_table(rows))
    out.append(_matrix_html(_rotation(pooled)))
    warns = list(pooled.get("warnings") or [])
    if warns:
        out.append("<ul class=warn>" + "".join(f"<li>{_e(w)}</li>" for w in warns) + "</ul>")
    if flagged:
        out.append("<h3>Flagged pairs</h3><table><tr><th class=l>pair</th><th class=l>reason</th>"
                   "<th>rotation from pooled °</th><th>baseline from pooled °</th></tr>" +
                   "".join(f"<tr><td class=l>{_e(f.get('name'))}</td><td class=l>{_e(f.get('reason', ''))}</td>"
                           f"<td>{_e(_fmt(f.get('rotation_deg')))}</td><td>{_e(_fmt(f.get('baseline_deg')))}</td></tr>"
                           for f in flagged.values()) + "</table>")
    return "\n".join(out)


def write_report(path, pairs: list[PairView], *, pooled: dict | None = None, title="stereo_ro report", warnings=(),
                 config: str | None = None, figures_for=None, max_width=960, jpeg_quality=85,
                 max_bytes=MAX_REPORT_BYTES) -> Path:
    """Write one self-contained ``report.html`` (atomically) and return its path.

    Parameters
    ----------
    path : str or Path
        The HTML file to write (through a temporary file and ``os.replace``).
    pairs : list of PairView
    pooled : dict, optional
        A pooled record (fields of a pair record plus ``pairs_used``, the names of the pairs
        pooled (or their count), and ``pairs_flagged``, a list of ``{name, reason,
        rotation_deg, baseline_deg}``): the pooled ``result.json`` record.
    title : str
    warnings : sequence of str
        Run-level warnings, shown in the verdict box.
    config : str, optional
        The configuration used, shown verbatim (collapsed) at the end.
    figures_for : iterable of str or int, optional
        Names or indices of the pairs that get figures. Default: all pairs up to 30; beyond,
        the flagged and failed pairs and the first 5.
    max_width : int
        Width limit of the figures in pixels.
    jpeg_quality : int
        JPEG quality of the photographic figures (plots are PNG).
    max_bytes : int
        Size target of the file: each pair's photographic figures are re-encoded smaller
        (scaled down, JPEG quality down to 60) until they fit their share.

    Returns
    -------
    Path

    Raises
    ------
    InputError
        The folder does not exist or cannot be written (naming ``path``); points and inlier
        masks of inconsistent shapes in a PairView.
    """
    target = Path(path)
    pairs = list(pairs)
    warnings = [str(w) for w in (warnings or ())]
    flagged = _flag_map(pooled)
    with_figs = _resolve_figures_for(pairs, figures_for, flagged)
    budget = int(0.92 * max_bytes / max(1, len(with_figs))) - 20_000
    anchors = [_anchor(i) for i in range(len(pairs))]
    level, big, detail = _headline(pairs, pooled, warnings, flagged)

    body = [f"<h1>{_e(title)}</h1>"]
    nav = ["<nav>"]
    if pooled is not None:
        nav.append("<a href='#pooled'>pooled</a>")
    nav.append("<a href='#pairs'>pairs</a><a href='#opencv'>vs OpenCV</a>")
    nav.extend(f"<a href='#{a}'>{_e(p.name)}</a>" for a, p in zip(anchors, pairs))
    nav.append("</nav>")
    body.append("".join(nav))
    box = [f"<div class='verdict {level}'><div class=big>{_e(big)}</div><div>{detail}</div>"]
    headline_record = pooled if pooled is not None else (pairs[0].record if len(pairs) == 1 else None)
    if headline_record is not None:
        keys = ("rotation angle", "right camera centre in the left frame (unit)", "t", "rotation sigma",
                "baseline direction sigma", "inliers / matches", "sigma")
        pose_rows = [(k, v) for k, v in _pose_summary(headline_record) if k in keys]
        if pose_rows:
            box.append("<div class=note>" + " · ".join(f"{_e(k)}: {_e(v)}" for k, v in pose_rows) + "</div>")
    all_warn = warnings + ([] if headline_record is None else [str(w) for w in headline_record.get("warnings") or []])
    if all_warn:
        box.append("<ul class=warn>" + "".join(f"<li>{_e(w)}</li>" for w in all_warn) + "</ul>")
    box.append("</div>")
    body.append("".join(box))
    if pooled is not None:
        body.append(_pooled_section(pooled, flagged))

    head = ("<tr><th class=l>pair</th><th class=l>status</th><th>inliers / matches</th><th>RMS px</th>"
            "<th>sigma px</th><th>rotation °</th><th>rotation σ °</th><th>baseline σ °</th>"
            "<th>vs OpenCV rotation °</th><th>vs OpenCV baseline °</th>" +
            ("<th>rotation from pooled °</th><th>baseline from pooled °</th>" if _pose(pooled or {}) is not None
             else "") + "<th class=l>flagged</th></tr>")
    body.append("<h2 id=pairs>Pairs</h2><table>" + head +
                "".join(_pair_row(i, p, flagged, anchors[i], pooled) for i, p in enumerate(pairs)) + "</table>")
    if pooled is not None and _rotation(pooled) is not None:
        fig = _fig_consistency(pairs, pooled, flagged)
        if fig is not None:
            mime, data = _encode(fig, False, jpeg_quality)
            body.append(f"<figure><img src='data:{mime};base64,{data}' width={fig.shape[1]} height={fig.shape[0]} "
                        "alt='consistency with the pooled pose'><figcaption><b>consistency</b>: each pair's "
                        "rotation (top) and baseline direction (middle) from the pooled pose, with its own "
                        "±3-sigma bar (the RMS angle of its covariance); bottom: the test that flags a pair, "
                        "the increase of its weighted error when held to the pooled pose (chi-square with 5 "
                        "degrees of freedom for a consistent pair; dashed: the threshold). The test uses the "
                        "full covariance, so a pair whose angles look within their bars can still disagree "
                        "along its best-determined direction. Green: usable pairs, orange: failed status, "
                        "red: flagged and left out, grey cross: no pose or not tested.</figcaption></figure>")
    body.append(_opencv_section(pairs, anchors))
    for i, view in enumerate(pairs):
        body.append(_pair_section(i, view, flagged, i in with_figs, jpeg_quality, max_width, budget))

    versions = {}
    for rec in ([pooled] if pooled else []) + [p.record for p in pairs]:
        if isinstance(rec, dict) and isinstance(rec.get("versions"), dict):
            versions = rec["versions"]
            break
    foot = [f"<footer><p>Convention: <code>{_e(CONVENTION)}</code>. Rotation angles are those of R; "
            "the right camera centre in the left frame is -Rᵀt.</p>"]
    if versions:
        foot.append("<p>Versions: " + ", ".join(f"{_e(k)} {_e(v)}" for k, v in versions.items()) + "</p>")
    if config:
        foot.append(f"<details><summary>configuration</summary><pre>{_e(config)}</pre></details>")
    foot.append("</footer>")
    body.append("".join(foot))
    page = ("<!DOCTYPE html>\n<html lang=en><head><meta charset='utf-8'>"
            f"<meta name=viewport content='width=device-width, initial-scale=1'><title>{_e(title)}</title>"
            f"<style>{_CSS}</style></head><body>\n" + "\n".join(body) + "\n</body></html>\n")
    try:
        write_text_atomic(target, page)
    except InputError:
        raise
    except OSError as exc:
        raise InputError(f"{target}: cannot write the report ({exc.strerror or exc})") from None
    return target
