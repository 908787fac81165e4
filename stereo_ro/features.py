"""Correspondences between two images: OpenCV features, calibration targets, matches files.

- :func:`detect_and_match`: a detector/descriptor of the installed OpenCV wheel
  (:func:`available_detectors`; SIFT by default), nearest-neighbour matching with the
  descriptor's own norm (L2 for float descriptors, Hamming for binary ones; by default FLANN
  kd-trees for many L2 descriptors and brute force otherwise, see ``MATCHER_AUTO``), Lowe's
  ratio test, a mutual (cross) check, a cap on the number of features and optional masks.
  Deterministic: the same images give the same matches in the same order (keypoints sorted,
  FLANN's index seeded, ties broken by index).
- :func:`chessboard_correspondences` (``cv2.findChessboardCornersSB``) and
  :func:`charuco_correspondences` (``cv2.aruco.CharucoDetector``): target corners matched
  by their identity in both views.
- :func:`load_matches` / :func:`save_matches`: CSV with a header
  ``x_left,y_left,x_right,y_right`` (extra columns allowed; a ``score`` column is kept),
  whitespace-separated four-column text, and ``.npz`` with ``points_left`` and
  ``points_right``.

Images may be grey, BGR(A) colour, 8- or 16-bit or float (:func:`to_grey8`), or paths.
Points are pixels ``(N, 2)`` float64, OpenCV's convention (pixel centres at integers).
"""

from __future__ import annotations

import csv
import io
import os
import tempfile
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from .errors import InputError

__all__ = [
    "Matches",
    "available_detectors",
    "create_detector",
    "detect_and_match",
    "to_grey8",
    "load_image",
    "chessboard_correspondences",
    "charuco_correspondences",
    "load_matches",
    "save_matches",
    "MIN_MATCHES",
]

# Fewer correspondences than this cannot determine a relative orientation.
MIN_MATCHES = 5
# OpenCV's SIFT doubles the image with a resize that is not centred like its later
# subsampling: every keypoint comes out +0.25 px in x and y (opencv/opencv#23123, open
# in 5.1). Measured here with the flip test (tests/test_features.py): +0.250 px in x and y
# in octaves -1 to 2. The same shift in both views acts like a principal-point error.
SIFT_OFFSET_PX = 0.25
# cv2.setRNGSeed before FLANN builds its index (runs differ without it: measured).
FLANN_SEED = 0
# matcher="auto" (the default): FLANN kd-trees for L2 (float) descriptors when both images have
# at least MATCHER_AUTO_MIN_KEYPOINTS keypoints, brute force otherwise. Measured with
# scripts/bench_real.py --sweep and --profile (docs/BENCHMARKS.md, "Real images"), SIFT with the
# mutual check: with 3000 descriptors per image FLANN's kNN both ways takes 166 ms against brute
# force's 377 ms, at the same accuracy (51 kitti pairs: median rotation/baseline error 0.024/0.277
# deg against 0.025/0.281); the two cross at ~1200 descriptors (1000: 40 against 31 ms; 1500: 59
# against 73 ms), and below that brute force is faster and exact (chessboard_rig, ~550 keypoints).
# For binary descriptors FLANN's LSH is no more accurate and not reliably faster (AKAZE 124 against
# 55 ms, ORB 809 against 889 ms per kitti pair), so they keep brute force.
MATCHER_AUTO = {"L2": "flann"}
MATCHER_AUTO_MIN_KEYPOINTS = 1500
# Images larger than this (pixels) are detected on a reduced level of about this size (cv2.resize,
# INTER_AREA), their keypoints mapped back to full-resolution pixels. SIFT builds its scale space
# on the image doubled: ~180 bytes per pixel, 9 GB for a 50 Mpx image; 4 Mpx keeps one detection
# near 0.7 GB and a few seconds, and a camera's 24-61 Mpx hold no more matchable structure per
# feature than the reduced level at 8000 features.
MAX_DETECT_PIXELS = 4_000_000


@dataclass
class Matches:
    """Point correspondences between a left and a right image.

    Attributes
    ----------
    points_left, points_right : (N, 2) ndarray of float64
        Pixels; row ``i`` of each is one correspondence.
    scores : (N,) ndarray of float64
        Smaller is better: the ratio of best to second-best descriptor distance for
        feature matches, 0 for target corners, the file's ``score`` column (or NaN).
    ids : (N,) ndarray of int, optional
        Corner identities for calibration targets.
    info : dict
        Provenance and counts (detector, keypoints, matches after each test, seconds).
    """

    points_left: np.ndarray
    points_right: np.ndarray
    scores: np.ndarray
    ids: np.ndarray | None = None
    info: dict = field(default_factory=dict)

    def __len__(self):
        return len(self.points_left)

    def subset(self, index):
        """The matches selected by a boolean mask or an index array."""
        return Matches(self.points_left[index], self.points_right[index], self.scores[index],
                       None if self.ids is None else self.ids[index], dict(self.info))


# ---------------------------------------------------------------------------
# Detectors


def _factories():
    """name -> (detector factory, descriptor factory or None, describes by default)."""
    x = getattr(cv2, "xfeatures2d", None)

    def get(name):
        f = getattr(cv2, name, None)
        if f is None and x is not None:
            f = getattr(x, name, None)
        return f

    table = {
        "sift": ("SIFT_create", None),
        "orb": ("ORB_create", None),
        "akaze": ("AKAZE_create", None),
        "brisk": ("BRISK_create", None),
        "kaze": ("KAZE_create", None),
        # Detector + descriptor pairs from opencv-contrib (no model files needed).
        # BEBLID / TEBLID need the keypoint scale factor of their detector: 1.0 for ORB.
        "orb+beblid": ("ORB_create", ("BEBLID_create", 1.0)),
        "orb+teblid": ("ORB_create", ("TEBLID_create", 1.0)),
        "sift+vgg": ("SIFT_create", "VGG_create"),
        "sift+boostdesc": ("SIFT_create", "BoostDesc_create"),
        "fast+freak": ("FastFeatureDetector_create", "FREAK_create"),
        "star+brief": ("StarDetector_create", "BriefDescriptorExtractor_create"),
        "gftt+daisy": ("GFTTDetector_create", "DAISY_create"),
        "agast+latch": ("AgastFeatureDetector_create", "LATCH_create"),
        "surf": ("SURF_create", None),  # non-free: only in wheels built with it
    }
    out = {}
    for name, (det, desc) in table.items():
        fd = get(det)
        fe = None
        if isinstance(desc, tuple):
            f = get(desc[0])
            fe = None if f is None else (lambda f=f, a=desc[1:]: f(*a))
        elif desc:
            fe = get(desc)
        if fd is None or (desc and fe is None):
            continue
        out[name] = (fd, fe)
    return out


def _probe():
    """The detectors that construct in this wheel (SURF, for one, raises when non-free is off)."""
    ok = {}
    for name, (fd, fe) in _factories().items():
        try:
            fd()
            if fe is not None:
                fe()
        except (cv2.error, TypeError):
            continue
        ok[name] = (fd, fe)
    return ok


_AVAILABLE = _probe()
# Learned detectors (ALIKED, DISK, XFeat, LightGlue) need model files and are not offered.


def available_detectors():
    """Names accepted by :func:`detect_and_match` in the installed OpenCV wheel.

    Returns
    -------
    tuple of str
        Always ``sift, orb, akaze, brisk`` with any opencv >= 4.4 (contrib or not); with
        opencv-contrib also ``kaze`` and detector+descriptor pairs such as ``orb+beblid``.
    """
    return tuple(_AVAILABLE)


def create_detector(name="sift", max_features=8000):
    """The OpenCV detector and descriptor extractor (the same object for single-name detectors).

    Parameters
    ----------
    name : str
        One of :func:`available_detectors`.
    max_features : int
        ORB keeps this many keypoints itself; the others are capped after detection.

    Returns
    -------
    detector, extractor : cv2.Feature2D
    """
    key = str(name).lower()
    if key not in _AVAILABLE:
        raise InputError(f"detector: {name!r} is not available; this OpenCV {cv2.__version__} offers "
                         f"{', '.join(available_detectors())}")
    fd, fe = _AVAILABLE[key]
    if key.startswith("orb"):
        det = fd(nfeatures=int(max_features))
    else:
        det = fd()
    ext = fe() if fe is not None else det
    return det, ext


# ---------------------------------------------------------------------------
# Images


@contextmanager
def _captured_stderr():
    """Collect what C libraries print on file descriptor 2 (libpng, libjpeg) meanwhile.

    Yields a list that holds the captured text afterwards: the decoders' messages belong in
    the one line of an error, not as loose lines before it.
    """
    found = []
    try:
        saved = os.dup(2)
    except OSError:  # no stderr at all: nothing to capture
        yield found
        return
    try:
        with tempfile.TemporaryFile() as f:
            os.dup2(f.fileno(), 2)
            try:
                yield found
            finally:
                os.dup2(saved, 2)
                f.seek(0)
                found.append(f.read(2000).decode("utf-8", "replace"))
    finally:
        os.close(saved)


def _truncation(data):
    """Why ``data`` is a cut-off PNG or JPEG file, or None.

    OpenCV decodes a JPEG file that ends early into an image whose missing part is flat
    grey (libjpeg's "Premature end of JPEG file" is only a warning): matching it would give
    a result from half an image. A PNG needs its IEND chunk; a JPEG an end-of-image marker
    after its last start-of-scan (bytes after it, as some cameras append, are allowed).
    """
    if data.startswith(b"\x89PNG\r\n\x1a\n"):
        return None if data.rfind(b"IEND") > 8 else "truncated PNG file (no IEND chunk)"
    if data.startswith(b"\xff\xd8"):
        sos = data.rfind(b"\xff\xda")
        if sos < 0 or data.rfind(b"\xff\xd9") < sos:
            return "truncated JPEG file (no end-of-image marker after the image data)"
    return None


def load_image(path, name="image"):
    """Read an image file unchanged (8/16-bit, grey/colour); InputError naming the file if it cannot.

    ``name`` prefixes the message (the argument it came from); None leaves just the file.
    Empty, truncated (PNG, JPEG) and undecodable files are refused; what the decoder says
    goes into the one line of the error, not onto stderr. The file is read by Python and
    decoded by ``cv2.imdecode``, so any name the file system takes works (spaces, non-ASCII), and
    an fsspec URL (:mod:`stereo_ro.urls`) is read the same way.
    """
    from .urls import as_path

    p = as_path(path)
    where = f"{p}" if name is None else f"{name}: {p}"
    if p.is_dir():
        raise InputError(f"{where}: a folder, not an image file")
    if not p.is_file():
        raise InputError(f"{where}: " + ("not a regular file (a FIFO, socket or device), not an image file"
                                         if p.exists() else "no such file"))
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise InputError(f"{where}: cannot read the file ({exc.strerror or exc})") from None
    if not data:
        raise InputError(f"{where}: file is empty (0 bytes), not an image")
    problem = _truncation(data)
    if problem:
        raise InputError(f"{where}: {problem}")
    with _captured_stderr() as said:
        try:
            img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
        except cv2.error:
            img = None
    if img is None:
        text = " ".join(" ".join(said).split())
        raise InputError(f"{where}: not an image OpenCV can read" + (f" ({text[:160]})" if text else ""))
    return img


def to_grey8(image, name="image"):
    """An 8-bit grey image for the detectors.

    Parameters
    ----------
    image : ndarray or path
        (h, w) grey, (h, w, 1), (h, w, 3) BGR or (h, w, 4) BGRA; uint8, uint16 or float.
    name : str
        For error messages.

    Returns
    -------
    (h, w) uint8 ndarray
        uint8 unchanged; colour by ``cv2.cvtColor``; uint16 and float images scaled
        linearly so that their range ``[min, max]`` maps to ``[0, 255]`` (12- and 16-bit
        sensors alike, no clipping).
    """
    if isinstance(image, (str, Path)):
        image = load_image(image, name)
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[..., 0]
    if img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] not in (3, 4)) or min(img.shape[:2]) < 8:
        raise InputError(f"{name}: expected a (h, w), (h, w, 3) or (h, w, 4) image, got shape {img.shape}")
    if img.dtype == np.bool_ or not (np.issubdtype(img.dtype, np.integer) or np.issubdtype(img.dtype, np.floating)):
        raise InputError(f"{name}: unsupported pixel type {img.dtype}")
    if img.dtype != np.uint8:
        f = img.astype(np.float64)
        if not np.all(np.isfinite(f)):
            raise InputError(f"{name}: contains NaN or inf")
        lo, hi = float(f.min()), float(f.max())
        f = (f - lo) * (255.0 / (hi - lo)) if hi > lo else np.zeros_like(f)
        img = np.clip(np.rint(f), 0, 255).astype(np.uint8)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY if img.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    return np.ascontiguousarray(img)


def _check_mask(mask, shape, name):
    if mask is None:
        return None
    if isinstance(mask, (str, Path)):
        mask = load_image(mask, name)
    m = np.asarray(mask)
    if m.ndim == 3 and m.shape[2] == 1:
        m = m[..., 0]
    if m.shape != shape:
        raise InputError(f"{name}: shape {m.shape} differs from the image's {shape}")
    return (m != 0).astype(np.uint8) * 255


# ---------------------------------------------------------------------------
# Detection and matching


def _detection_level(grey, mask, max_pixels):
    """``(image, mask, scale)`` of the level detected: the image itself, or reduced to ~``max_pixels``."""
    h, w = grey.shape[:2]
    if max_pixels is None or h * w <= int(max_pixels):
        return grey, mask, (1.0, 1.0)
    scale = float(np.sqrt(int(max_pixels) / (h * w)))
    size = (max(8, int(round(w * scale))), max(8, int(round(h * scale))))
    small = cv2.resize(grey, size, interpolation=cv2.INTER_AREA)
    if mask is not None:
        mask = (cv2.resize(mask, size, interpolation=cv2.INTER_NEAREST) > 0).astype(np.uint8) * 255
    return small, mask, (size[0] / w, size[1] / h)  # the exact ratio of each axis


def _keypoint_order(kps):
    """Deterministic order: strongest first, then by position, size and angle."""
    return sorted(range(len(kps)), key=lambda i: (-kps[i].response, kps[i].pt[1], kps[i].pt[0], -kps[i].size,
                                                  kps[i].angle, kps[i].octave))


def _detect(images, masks, det, ext, max_features):
    """Keypoints and descriptors of each image, strongest first, at most ``max_features``.

    Returns a list of ``(keypoints, descriptors or None)``, one per image. With one
    ``detectAndCompute`` per image the scale space is built once (``detect`` + ``compute``
    builds it twice: the same SIFT descriptors, bit for bit, in 0.7-0.8x the time). All the
    images are detected before any result is ordered and copied: SIFT's large pyramid
    buffers then reuse the heap the previous detection freed (measured on kitti pairs:
    about 10 000 fewer page faults, ~20 ms, per pair).
    """
    if det is ext:
        raw = [det.detectAndCompute(img, mask) for img, mask in zip(images, masks)]
    else:
        raw = []
        for img, mask in zip(images, masks):
            kps = det.detect(img, mask)
            kps = [kps[i] for i in _keypoint_order(kps)][: int(max_features)]
            raw.append(ext.compute(img, kps) if kps else ([], None))
    out = []
    for kps, desc in raw:
        if desc is None or len(kps) == 0:
            out.append(([], None))
        elif det is ext:
            keep = _keypoint_order(kps)[: int(max_features)]
            out.append(([kps[i] for i in keep], desc[keep]))
        else:
            out.append((list(kps), desc))
    return out


def _nearest(desc_a, desc_b, norm, matcher):
    """Index in ``desc_b`` of the nearest neighbour of each row of ``desc_a``, (N,).

    For L2 descriptors (SIFT) an exact search by one matrix product: the nearest ``b``
    maximises ``a.b - |b|^2 / 2``, which the product of ``[a, 1]`` with ``[b, -|b|^2 / 2]``
    gives in one pass (no (N, M) distance matrix to form: 0.45x the time at kitti size).
    SIFT's descriptors hold integers with norm 512, so every partial sum is a multiple of
    1/2 far below 2^23 and float32 is exact: ties go to the first index, as a brute-force
    search would. A few hundred queries cost a few milliseconds this way, against tens for
    building and searching a FLANN index or OpenCV's brute force. Other norms go through
    :func:`_knn`.
    """
    if norm != cv2.NORM_L2 or len(desc_a) == 0:
        return _knn(desc_a, desc_b, norm, matcher, k=1)[0][:, 0]
    b = np.asarray(desc_b, dtype=np.float32)
    a1 = np.empty((len(desc_a), b.shape[1] + 1), np.float32)
    a1[:, :-1] = desc_a
    a1[:, -1] = 1.0
    b1 = np.empty((b.shape[1] + 1, len(b)), np.float32)
    b1[:-1] = b.T
    b1[-1] = -0.5 * np.einsum("ij,ij->i", b, b)
    return np.argmax(a1 @ b1, axis=1)


def _knn(desc_a, desc_b, norm, matcher, k=2):
    """The ``k`` nearest neighbours in ``desc_b`` of each row of ``desc_a``: (index (N, k), distance (N, k)).

    Missing neighbours (fewer than ``k`` rows in ``desc_b``) have index -1 and distance inf.
    """
    n = len(desc_a)
    if matcher == "flann" and norm == cv2.NORM_L2 and len(desc_b) >= k:
        # FLANN's index searched directly: the same trees, neighbours and distances as
        # FlannBasedMatcher.knnMatch, as arrays instead of one DMatch object per neighbour.
        # Its randomised trees draw from OpenCV's RNG: seeding it makes the index, and so
        # the matches, the same on every run (a global side effect).
        cv2.setRNGSeed(FLANN_SEED)
        index = cv2.flann_Index(np.asarray(desc_b, np.float32), dict(algorithm=1, trees=4))  # randomised kd-trees
        idx, d2 = index.knnSearch(np.asarray(desc_a, np.float32), k, params=dict(checks=64))
        # FLANN's L2 is squared; the root in float32, as DMatch.distance holds it (bit for bit).
        return idx.astype(np.int64), np.sqrt(d2).astype(np.float64)
    if matcher == "flann":
        # Binary descriptors: LSH tables (seeded as above).
        cv2.setRNGSeed(FLANN_SEED)
        m = cv2.FlannBasedMatcher(dict(algorithm=6, table_number=12, key_size=20, multi_probe_level=2),
                                  dict(checks=64))
        knn = m.knnMatch(desc_a, desc_b, k=k)
    else:
        knn = cv2.BFMatcher(norm, crossCheck=False).knnMatch(desc_a, desc_b, k=k)
    idx = np.full((n, k), -1)
    dist = np.full((n, k), np.inf)
    full = [i for i, row in enumerate(knn) if len(row) == k]
    if len(full):  # one pass over OpenCV's match objects, not one per element
        flat = [(m.trainIdx, m.distance) for i in full for m in knn[i]]
        arr = np.array(flat, dtype=np.float64).reshape(len(full), k, 2)
        idx[full] = arr[:, :, 0].astype(int)
        dist[full] = arr[:, :, 1]
    for i, row in enumerate(knn):
        if 0 < len(row) < k:
            for j, m in enumerate(row):
                idx[i, j], dist[i, j] = m.trainIdx, m.distance
    return idx, dist


def detect_and_match(img_left, img_right, detector="sift", *, max_features=8000, ratio=0.8, mutual=True,
                     mask_left=None, mask_right=None, matcher="auto", unique_points=True,
                     correct_sift_offset=True, max_detect_pixels=MAX_DETECT_PIXELS):
    """Detect features in both images and match them.

    Parameters
    ----------
    img_left, img_right : ndarray or path
        Any image :func:`to_grey8` accepts; the two may differ in size and type.
    detector : str
        One of :func:`available_detectors` (default ``"sift"``).
    max_features : int
        Keep at most this many keypoints per image, strongest response first.
    ratio : float
        Lowe's ratio test: keep a match whose nearest descriptor distance is below
        ``ratio`` times the second nearest; 1 disables it.
    mutual : bool
        Keep only matches that are also the nearest neighbour from right to left.
    mask_left, mask_right : ndarray or path, optional
        Where to detect (non-zero), the size of each image.
    matcher : {"auto", "bf", "flann"}
        Brute force (exact) or FLANN (kd-trees for float descriptors, LSH for binary ones;
        approximate, for many features). ``"auto"`` (default): FLANN for L2 descriptors
        (SIFT) when both images have at least ``MATCHER_AUTO_MIN_KEYPOINTS`` keypoints, brute
        force otherwise (``MATCHER_AUTO``, measured). FLANN draws from
        OpenCV's global RNG, which is seeded here (``cv2.setRNGSeed(FLANN_SEED)``) so that
        runs agree. ``info["matcher"]`` is the matcher used.
    unique_points : bool
        Drop a match whose left or right pixel equals that of a better match. SIFT gives
        one keypoint per dominant orientation at the same place, and without the mutual
        check several left features can match one right feature; repeated points make
        ``cv2.findEssentialMat``'s five-point solver raise (``solvePoly``, measured on the
        chessboard pairs of ``../shared/data``) and count twice in a least-squares fit.
    correct_sift_offset : bool
        Subtract OpenCV SIFT's 0.25 px keypoint offset (``SIFT_OFFSET_PX``) from points
        of SIFT-detected keypoints (``sift``, ``sift+*``).
    max_detect_pixels : int or None
        An image with more pixels is detected on a reduced level of about this many pixels
        (``cv2.resize`` with ``INTER_AREA``), and the points are mapped back to its full
        resolution (``x_full = (x + 0.5) / scale - 0.5``, OpenCV's pixel centres). Bounds
        the detector's memory and time (``MAX_DETECT_PIXELS``); None detects at full
        resolution. ``info["detection_scale"]`` is the scale of each image (1 when unreduced).

    Returns
    -------
    Matches
        Sorted by ``scores`` (the distance ratio, smaller is better), ties by left index.
        ``info``: ``detector``, ``norm`` (``"L2"``/``"HAMMING"``/...), ``keypoints``
        (left, right), ``candidates`` (nearest neighbours), ``after_ratio``,
        ``after_mutual``, ``after_unique``, ``offset_corrected_px``, ``time_s``.

    Raises
    ------
    InputError
        Unknown detector or matcher, unreadable images or masks, bad options.
    """
    t0 = time.perf_counter()
    if not 0 < float(ratio) <= 1:
        raise InputError(f"ratio: expected 0 < ratio <= 1, got {ratio}")
    if int(max_features) < MIN_MATCHES:
        raise InputError(f"max_features: expected at least {MIN_MATCHES}, got {max_features}")
    if matcher not in ("auto", "bf", "flann"):
        raise InputError(f"matcher: expected 'auto', 'bf' or 'flann', got {matcher!r}")
    gl = to_grey8(img_left, "img_left")
    gr = to_grey8(img_right, "img_right")
    ml = _check_mask(mask_left, gl.shape, "mask_left")
    mr = _check_mask(mask_right, gr.shape, "mask_right")
    (gl, ml, scale_l), (gr, mr, scale_r) = (_detection_level(g, m, max_detect_pixels) for g, m in ((gl, ml), (gr, mr)))
    det, ext = create_detector(detector, max_features)
    (kl, dl), (kr, dr) = _detect((gl, gr), (ml, mr), det, ext, max_features)
    norm = ext.defaultNorm()
    norm_name = {cv2.NORM_L2: "L2", cv2.NORM_L1: "L1", cv2.NORM_HAMMING: "HAMMING",
                 cv2.NORM_HAMMING2: "HAMMING2"}.get(norm, str(norm))
    if matcher == "auto":
        many = min(len(kl), len(kr)) >= MATCHER_AUTO_MIN_KEYPOINTS
        matcher = MATCHER_AUTO.get(norm_name, "bf") if many else "bf"
    info = {"detector": str(detector).lower(), "norm": norm_name, "matcher": matcher,
            "keypoints": (len(kl), len(kr)), "candidates": 0, "after_ratio": 0, "after_mutual": 0,
            "detection_scale": (scale_l[0], scale_r[0]), "detection_size": ((gl.shape[1], gl.shape[0]),
                                                                       (gr.shape[1], gr.shape[0]))}
    empty = Matches(np.empty((0, 2)), np.empty((0, 2)), np.empty(0), None, info)
    if len(kl) < 2 or len(kr) < 2:
        info["time_s"] = time.perf_counter() - t0
        return empty
    idx, dist = _knn(dl, dr, norm, matcher)
    has = idx[:, 0] >= 0
    info["candidates"] = int(has.sum())
    with np.errstate(divide="ignore", invalid="ignore"):
        score = np.where(dist[:, 1] > 0, dist[:, 0] / dist[:, 1], np.where(dist[:, 0] > 0, np.inf, 0.0))
    keep = has & (score < ratio) if ratio < 1 else has.copy()
    info["after_ratio"] = int(keep.sum())
    if mutual and keep.any():
        # Only the right features that some kept match points at need their way back.
        wanted = np.unique(idx[keep, 0])
        back_of = np.full(len(dr), -1)
        back_of[wanted] = _nearest(dr[wanted], dl, norm, matcher)
        keep &= back_of[np.clip(idx[:, 0], 0, None)] == np.arange(len(idx))
    info["after_mutual"] = int(keep.sum())
    i = np.flatnonzero(keep)
    order = np.lexsort((i, score[i]))
    i = i[order]
    pl = np.array([kl[k].pt for k in i], dtype=np.float64).reshape(-1, 2)
    pr = np.array([kr[idx[k, 0]].pt for k in i], dtype=np.float64).reshape(-1, 2)
    if unique_points and len(i):
        first = np.ones(len(i), bool)
        for pts in (pl, pr):
            _, at = np.unique(pts, axis=0, return_index=True)  # the first (best-scored) occurrence
            f = np.zeros(len(i), bool)
            f[at] = True
            first &= f
        i, pl, pr = i[first], pl[first], pr[first]
    info["after_unique"] = len(i)
    offset = SIFT_OFFSET_PX if (correct_sift_offset and info["detector"].startswith("sift")) else 0.0
    pl -= offset
    pr -= offset
    for pts, scale in ((pl, scale_l), (pr, scale_r)):
        if scale != (1.0, 1.0):  # back to full-resolution pixels (centres at integers at both levels)
            pts += 0.5
            pts /= np.asarray(scale)
            pts -= 0.5
    info["offset_corrected_px"] = offset
    info["time_s"] = time.perf_counter() - t0
    return Matches(pl, pr, score[i].astype(np.float64), None, info)


# ---------------------------------------------------------------------------
# Calibration targets


def chessboard_correspondences(img_left, img_right, pattern_size=(9, 6), *,
                               flags=cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY, refine=True):
    """Inner chessboard corners found in both images (``cv2.findChessboardCornersSB``), matched by index.

    Parameters
    ----------
    img_left, img_right : ndarray or path
    pattern_size : (2,) tuple of int
        Inner corners per row and per column, ``(columns, rows)``.
    flags : int
        ``cv2.CALIB_CB_*`` flags of ``findChessboardCornersSB``.
    refine : bool
        Refine the corners with ``cv2.cornerSubPix`` (window of a third of the smallest
        corner spacing, 3-11 px). Measured on rendered boards: SB alone is within 0.04-0.5 px
        of the truth (median 0.02-0.1), refined within 0.055 px (median 0.025).

    Returns
    -------
    Matches
        ``ids`` are the corner indices (row-major, OpenCV's order). When the two views
        number the board from opposite corners (a 180-degree ambiguity of boards with an
        even-by-odd pattern) the right view's order is reversed so that the ids agree:
        ``info["reversed_right"]`` says so.

    Raises
    ------
    InputError
        The board is not found in one of the images (naming which).
    """
    cols, rows = (int(v) for v in pattern_size)
    if cols < 2 or rows < 2:
        raise InputError(f"pattern_size: expected at least (2, 2) inner corners, got {pattern_size}")
    t0 = time.perf_counter()
    found = []
    for name, img in (("img_left", img_left), ("img_right", img_right)):
        g = to_grey8(img, name)
        ok, corners = cv2.findChessboardCornersSB(g, (cols, rows), flags=flags)
        if not ok or corners is None:
            raise InputError(f"{name}: no {cols}x{rows} chessboard found")
        pts = corners.reshape(-1, 2).astype(np.float64)
        if refine:
            grid = pts.reshape(rows, cols, 2)
            spacing = min(np.linalg.norm(np.diff(grid, axis=0), axis=2).min(),
                          np.linalg.norm(np.diff(grid, axis=1), axis=2).min())
            half = int(np.clip(spacing / 3.0, 3, 11))
            crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 100, 1e-4)
            pts = cv2.cornerSubPix(g, pts.astype(np.float32).reshape(-1, 1, 2), (half, half), (-1, -1),
                                   crit).reshape(-1, 2).astype(np.float64)
        found.append(pts)
    pl, pr = found
    # Same board orientation in both views: the first-to-last corner vectors agree in
    # direction (the views differ by far less than 90 degrees of roll for a stereo pair).
    reversed_right = bool(np.dot(pl[-1] - pl[0], pr[-1] - pr[0]) < 0)
    if reversed_right:
        pr = pr[::-1].copy()
    n = len(pl)
    info = {"target": "chessboard", "pattern_size": (cols, rows), "reversed_right": reversed_right,
            "refined": bool(refine), "time_s": time.perf_counter() - t0}
    return Matches(pl, pr, np.zeros(n), np.arange(n), info)


def charuco_correspondences(img_left, img_right, board, *, min_corners=MIN_MATCHES):
    """ChArUco corners found in both images, matched by their ids.

    Parameters
    ----------
    img_left, img_right : ndarray or path
    board : cv2.aruco.CharucoBoard
        For example ``cv2.aruco.CharucoBoard((7, 5), 0.04, 0.03,
        cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_5X5_100))``.
    min_corners : int
        Fewer common corners raise InputError.

    Returns
    -------
    Matches
        Corners seen in both views, sorted by id (``ids``).
    """
    if not isinstance(board, cv2.aruco.CharucoBoard):
        raise InputError(f"board: expected cv2.aruco.CharucoBoard, got {type(board).__name__}")
    t0 = time.perf_counter()
    detector = cv2.aruco.CharucoDetector(board)
    seen = []
    for name, img in (("img_left", img_left), ("img_right", img_right)):
        g = to_grey8(img, name)
        corners, ids, _, _ = detector.detectBoard(g)
        if ids is None or len(ids) == 0:
            raise InputError(f"{name}: no ChArUco corners found")
        seen.append((ids.ravel().astype(int), corners.reshape(-1, 2).astype(np.float64)))
    (il, cl), (ir, cr) = seen
    common, a, b = np.intersect1d(il, ir, return_indices=True)
    if len(common) < min_corners:
        raise InputError(f"img_left, img_right: only {len(common)} ChArUco corners seen in both views "
                         f"(need {min_corners})")
    info = {"target": "charuco", "corners": (len(il), len(ir)), "time_s": time.perf_counter() - t0}
    return Matches(cl[a], cr[b], np.zeros(len(common)), common, info)


# ---------------------------------------------------------------------------
# Matches files

_COLUMNS = ("x_left", "y_left", "x_right", "y_right")


def _finish(path, data, scores, min_rows):
    if not np.all(np.isfinite(data)):
        bad = np.flatnonzero(~np.all(np.isfinite(data), axis=1))
        raise InputError(f"{path}: {len(bad)} row(s) contain NaN or inf (first: data row {bad[0] + 1})")
    if len(data) < min_rows:
        raise InputError(f"{path}: {len(data)} correspondence(s), need at least {min_rows}")
    scores = np.full(len(data), np.nan) if scores is None else scores
    return Matches(np.ascontiguousarray(data[:, :2]), np.ascontiguousarray(data[:, 2:4]), scores, None,
                   {"source": str(path)})


def _float(path, text, where):
    try:
        return float(text)
    except ValueError:
        shown = repr(text) if len(text) <= 40 else repr(text[:37]) + "..."
        raise InputError(f"{path}: {where}: {shown} is not a number") from None


def load_matches(path, *, min_rows=MIN_MATCHES):
    """Read correspondences from a matches file.

    Formats (by extension, and by content for text files):

    - ``.npz``: arrays ``points_left`` and ``points_right`` (N, 2), optional ``scores`` (N,).
    - CSV (``.csv``, or a text file whose first line has commas): a header naming
      ``x_left, y_left, x_right, y_right`` in any order (it may be a ``#`` comment just
      above the data); other columns are ignored except ``score``, which is kept. Other
      lines starting with ``#`` are comments.
    - Other text: four whitespace-separated numbers per line, ``x_left y_left x_right
      y_right``; ``#`` comments, blank lines and a first line of the four names are skipped.

    Parameters
    ----------
    path : str or Path
    min_rows : int
        Fewer correspondences raise InputError.

    Returns
    -------
    Matches

    Raises
    ------
    InputError
        One line naming the file and the problem: missing file, unreadable or wrong
        format, bad header, wrong column count, non-numeric, NaN or inf, too few rows.
    """
    p = Path(path)
    if p.is_dir():
        raise InputError(f"{p}: a folder, not a matches file")
    if not p.is_file():
        raise InputError(f"{p}: " + ("not a regular file (a FIFO, socket or device), not a matches file"
                                     if p.exists() else "no such file"))
    if p.suffix.lower() == ".npz":
        try:
            with open(p, "rb") as f:
                magic = f.read(4)
        except OSError as exc:
            raise InputError(f"{p}: cannot read the file ({exc.strerror or exc})") from None
        if magic != b"PK\x03\x04":  # np.load would try it as a pickle and say so
            raise InputError(f"{p}: not an .npz file (no zip header"
                             + (", the file is empty)" if not magic else "); a text matches file needs a .csv or "
                                ".txt name"))
        try:
            with np.load(p, allow_pickle=False) as z:
                keys = set(z.files)
                missing = [k for k in ("points_left", "points_right") if k not in keys]
                if missing:
                    raise InputError(f"{p}: missing array(s) {', '.join(missing)} (has: {', '.join(sorted(keys))})")
                pl = np.asarray(z["points_left"], dtype=np.float64)
                pr = np.asarray(z["points_right"], dtype=np.float64)
                sc = np.asarray(z["scores"], dtype=np.float64).ravel() if "scores" in keys else None
        except InputError:
            raise
        except Exception as exc:  # zipfile / numpy errors: one line naming the file
            raise InputError(f"{p}: not a readable .npz file ({type(exc).__name__}: {exc})") from None
        pl = pl.reshape(-1, 2) if pl.ndim == 3 and pl.shape[1] == 1 else pl
        pr = pr.reshape(-1, 2) if pr.ndim == 3 and pr.shape[1] == 1 else pr
        if pl.ndim != 2 or pl.shape[1] != 2 or pr.shape != pl.shape:
            raise InputError(f"{p}: points_left {pl.shape} and points_right {pr.shape} must both be (N, 2)")
        if sc is not None and sc.shape != (len(pl),):
            raise InputError(f"{p}: scores has shape {sc.shape}, expected ({len(pl)},)")
        return _finish(p, np.c_[pl, pr], sc, min_rows)
    # Streamed line by line: a matches file may be large (millions of rows); only the numbers
    # are kept, in float64 blocks (_Rows), never the text or one Python list per row.
    lines = _text_lines(p)
    before = None
    for number, ln in lines:
        if ln.lstrip().startswith("#"):
            before = (number, ln.lstrip()[1:])  # the last comment above the data (a savetxt header?)
            continue
        first = (number, ln)
        break
    else:
        raise InputError(f"{p}: no data")
    if p.suffix.lower() == ".csv" or "," in first[1]:
        head = [first]
        if not any(c in first[1].lower() for c in _COLUMNS):
            # A commented header ("# x_left,y_left,...", as numpy.savetxt writes) just above the data.
            if before is not None and all(c in before[1].lower() for c in _COLUMNS):
                head = [before, first]
        return _load_csv(p, _chain(head, lines), min_rows)
    rows = _Rows(4)
    data = lines if [v.lower() for v in first[1].split()] == list(_COLUMNS) else _chain([first], lines)
    for number, ln in data:  # an uncommented header of the four names is skipped above
        if ln.lstrip().startswith("#"):
            continue
        parts = ln.split()
        if len(parts) != 4:
            raise InputError(f"{p}: line {number}: expected 4 columns (x_left y_left x_right y_right), "
                             f"got {len(parts)}")
        rows.append([_float(p, v, f"line {number}") for v in parts])
    return _finish(p, rows.array(), None, min_rows)


def _chain(first, rest):
    yield from first
    yield from rest


class _Rows:
    """Rows of floats gathered in float64 blocks (a growing (N, k) array without a list per row)."""

    BLOCK = 65536

    def __init__(self, k):
        self.k, self.blocks, self.n = k, [np.empty((self.BLOCK, k))], 0

    def append(self, row):
        i = self.n - (len(self.blocks) - 1) * self.BLOCK
        if i == self.BLOCK:
            self.blocks.append(np.empty((self.BLOCK, self.k)))
            i = 0
        self.blocks[-1][i] = row
        self.n += 1

    def array(self):
        return np.concatenate(self.blocks)[: self.n] if self.n else np.empty((0, self.k))


def _text_lines(p):
    """``(line number, text)`` of the non-blank lines of a UTF-8 text file, read as a stream."""
    try:
        with open(p, encoding="utf-8-sig", newline="") as f:
            for k, ln in enumerate(f, 1):
                ln = ln.rstrip("\r\n")
                if ln.strip():
                    yield k, ln
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{p}: cannot read as text ({' '.join(str(exc).split())[:160]})") from None


def _load_csv(p, lines, min_rows):
    number0, header_line = next(lines)
    header = [h.strip().lower() for h in next(csv.reader([header_line]))]
    missing = [c for c in _COLUMNS if c not in header]
    if missing:
        shown = ",".join(header)
        raise InputError(f"{p}: line {number0}: header must name x_left,y_left,x_right,y_right "
                         f"(missing {', '.join(missing)}; got {shown[:120]})")
    cols = [header.index(c) for c in _COLUMNS]
    score_col = header.index("score") if "score" in header else None
    rows = _Rows(5 if score_col is not None else 4)
    for number, ln in lines:
        if ln.lstrip().startswith("#"):
            continue
        parts = next(csv.reader([ln]), [])
        if len(parts) != len(header):
            raise InputError(f"{p}: line {number}: expected {len(header)} columns like the header, got {len(parts)}")
        row = [_float(p, parts[c].strip(), f"line {number}") for c in cols]
        if score_col is not None:
            row.append(_float(p, parts[score_col].strip(), f"line {number}"))
        rows.append(row)
    data = rows.array()
    return _finish(p, data[:, :4], data[:, 4].copy() if score_col is not None else None, min_rows)


def save_matches(path, matches):
    """Write matches as CSV (header ``x_left,y_left,x_right,y_right,score``), ``.npz`` or text.

    The format follows the extension as in :func:`load_matches` (``.csv``, ``.npz``,
    anything else: four whitespace-separated columns). Values are written with 17
    significant digits, so :func:`load_matches` reads back the same numbers.
    """
    p = Path(path)
    pl, pr = np.asarray(matches.points_left, float), np.asarray(matches.points_right, float)
    if p.suffix.lower() == ".npz":
        np.savez(p, points_left=pl, points_right=pr, scores=np.asarray(matches.scores, float))
        return p
    if p.suffix.lower() == ".csv":
        with open(p, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(list(_COLUMNS) + ["score"])
            for a, b, s in zip(pl, pr, matches.scores):
                w.writerow([repr(float(v)) for v in (*a, *b, s)])
        return p
    np.savetxt(p, np.c_[pl, pr], fmt="%.17g", header="x_left y_left x_right y_right")
    return p
