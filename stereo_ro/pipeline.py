"""The glue of the command line: matches or an image pair -> an output folder of results.

:func:`solve_matches` (pixels already matched) and :func:`solve_pair` (two images, matched
here with :func:`stereo_ro.features.detect_and_match`) run

1. :func:`stereo_ro.camera.estimate_from_pixels` (LO-RANSAC around Horn's solver),
2. the OpenCV baseline on the same points (:func:`stereo_ro.opencv_ref.opencv_relative_pose`
   + :func:`~stereo_ro.opencv_ref.compare`); an OpenCV failure is recorded, never raised,
3. and write into ``out_dir``:

   - ``extrinsics.yml`` (:func:`stereo_ro.io.write_extrinsics`), only when the result has a
     rotation and a baseline direction (not for ``pure_rotation`` or a failed search: then
     ``result.json`` says why under ``warnings``);
   - ``result.json``: status, message, ``R``, ``t`` (``X_right = R @ X_left + t``, ``|t| = 1``),
     ``q`` (w, x, y, z), inlier count, RMS, sigmas, the OpenCV comparison, timings, versions.

No partial outputs: every file is first written into a temporary folder beside ``out_dir``
and moved into place only after all of them were written; ``result.json`` is moved last.
A folder that already holds results is refused unless ``overwrite=True``. Input errors
(:class:`~stereo_ro.errors.InputError`, one line naming the file) are raised before anything
is created. A degenerate or failed estimate is *not* an error: its status is in the returned
dict and in ``result.json`` (callers decide, the CLI exits with 3).
"""

from __future__ import annotations

import errno
import json
import math
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from .camera import Camera, estimate_from_pixels
from .errors import InputError, RunCutShort
from .statuses import USABLE_STATUSES

__all__ = [
    "OUTPUT_FILES",
    "check_no_fold_inside",
    "write_error",
    "USABLE_STATUSES",
    "commit_folder",
    "load_calibration",
    "load_run_matches",
    "make_temporary_folder",
    "remove_temporaries",
    "remove_temporaries_within",
    "match_images",
    "opencv_comparison",
    "plain",
    "solve_matches",
    "solve_matches_file",
    "solve_pair",
    "versions",
]

# The files a run writes; result.json last (it marks a complete run).
OUTPUT_FILES = ("extrinsics.yml", "matches.npz", "report.html", "result.json")
# USABLE_STATUSES (from stereo_ro.robust, the one table of statuses): the pose can be used as it is.


# ---------------------------------------------------------------------------
# Inputs


def load_calibration(calibration, sizes=None):
    """``(camera_left, camera_right, source)`` from calibration file(s), a Calibration or Cameras.

    A single-camera file (one ``camera_matrix``, a ROS camera_info) is used for both views;
    :func:`stereo_ro.inputs.load_cameras` also gives the warning that says so.
    """
    from .inputs import load_cameras

    c = load_cameras(calibration, sizes)
    return c.left, c.right, c.source


def check_no_fold_inside(cam, what):
    """InputError when a pinhole camera's distortion folds inside its image.

    Past a fold the distortion is not invertible: pixels there have no ray
    (``Camera.pixels_to_rays``), and the matches that are left come from the middle of the
    image only, which gave a confident, wrong pose (k1 = -1 at f = 800 px on 1280x960: status
    ok, 10 degrees off). The edge midpoints are checked, where a fold means most of the image
    is lost; a fold near the corners only (a loosely fitted model) is left to the per-match
    validity. Fisheye lenses are not checked (a circular image has no pixels at its edges).
    """
    if cam.model != "pinhole" or not np.any(cam.dist):
        return
    w, h = cam.size
    mids = np.array([[(w - 1) / 2, -0.5], [(w - 1) / 2, h - 0.5], [-0.5, (h - 1) / 2], [w - 0.5, (h - 1) / 2]])
    _, _, valid = cam.pixels_to_rays(mids, return_valid=True)
    if not valid.all():
        u, v = mids[int(np.flatnonzero(~valid)[0])]
        raise InputError(f"{what}: its distortion {np.round(cam.dist, 6).tolist()} folds inside the {w}x{h} image "
                         f"(no ray beyond {cam.valid_angle_deg:.1f} deg off axis, e.g. at pixel ({u:g}, {v:g})): "
                         "a calibration that cannot be undistorted")


# errno values that mean the environment ran out (a full disk, a quota): the run was cut short
# (exit 4), the input is fine. Other write errors (permissions, a read-only folder) are bad input.
EXHAUSTED_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.ENOMEM})


def write_error(out, exc):
    """The error to raise for an OSError met while writing into ``out``: RunCutShort or InputError."""
    text = f"{out}: cannot write the results ({exc.strerror or exc})"
    return RunCutShort(text) if getattr(exc, "errno", None) in EXHAUSTED_ERRNOS else InputError(text)


def _check_baseline(baseline_mm):
    if baseline_mm is None:
        return None
    try:
        b = float(baseline_mm)
    except (TypeError, ValueError):
        raise InputError(f"baseline_mm: expected a positive length in mm, got {baseline_mm!r}") from None
    if not math.isfinite(b) or b <= 0:
        raise InputError(f"baseline_mm: expected a positive length in mm, got {baseline_mm!r}")
    return b


# Distinct matches a pose needs (the minimal solver's five).
MIN_DISTINCT = 5
# More matches than this fraction outside the image: matches and intrinsics do not belong together.
MAX_OUTSIDE_FRACTION = 0.1
# How far (px) past the image border a match may lie: sub-pixel detectors give -0.5 .. w - 0.5.
IMAGE_MARGIN_PX = 1.0


def _check_in_image(points_left, points_right, cam_l, cam_r, total=None):
    """Warnings for matches outside their camera's image; InputError when many are.

    The camera model is defined there too (see ``Camera.pixels_to_rays``), and a few such
    matches (a synthetic scene, a detector's border) are kept with a warning. But when more
    than :data:`MAX_OUTSIDE_FRACTION` of them lie outside the image the intrinsics were
    calibrated for, the matches and the intrinsics belong to different images (another
    resolution, a crop, swapped files) and the pose would be wrong without a sign of it.
    Fewer than :data:`MIN_DISTINCT` distinct matches are an InputError too.
    """
    warnings = []
    for side, points, cam in (("left", points_left, cam_l), ("right", points_right, cam_r)):
        try:
            p = np.asarray(points, dtype=np.float64)
        except (TypeError, ValueError):
            return warnings  # the estimate names the malformed input
        if p.ndim != 2 or p.shape[1:] != (2,) or not len(p) or not np.all(np.isfinite(p)):
            return warnings
        w, h = cam.size
        lo = -0.5 - IMAGE_MARGIN_PX
        outside = ((p[:, 0] < lo) | (p[:, 0] > w - 0.5 + IMAGE_MARGIN_PX)
                   | (p[:, 1] < lo) | (p[:, 1] > h - 0.5 + IMAGE_MARGIN_PX))
        if outside.any():
            i = int(np.flatnonzero(outside)[0])
            text = (f"{int(outside.sum())} of {len(p)} {side} points lie outside the {w}x{h} image of the {side} "
                    f"camera (first: match {i + 1} at ({p[i, 0]:.6g}, {p[i, 1]:.6g}))")
            if outside.mean() > MAX_OUTSIDE_FRACTION:
                raise InputError(f"{text}; are the matches and the intrinsics from images of the same size?")
            warnings.append(text)
    both = np.concatenate([np.asarray(points_left, np.float64), np.asarray(points_right, np.float64)], axis=1)
    distinct = len(np.unique(both, axis=0))
    if distinct < MIN_DISTINCT:
        raise InputError(f"only {distinct} distinct matches among {total or len(both)} (need {MIN_DISTINCT}): "
                         "no pose can be estimated from repeated matches")
    return warnings


# Views whose matches move less than this (px, at the 95th percentile) are one view twice:
# no baseline can be seen, whatever the cameras say (the same image as left and right).
IDENTICAL_VIEWS_PX = 0.5


def drop_duplicate_matches(points_left, points_right, scores=None):
    """Exact repeats of a match (the same four coordinates) removed, the first kept.

    A row repeated k times weighs k times in the fit and shrinks the reported sigmas by
    sqrt(k) without adding information. Returns ``(points_left, points_right, scores,
    dropped)``; malformed input is returned as it is (the estimate names it).
    """
    try:
        pl = np.asarray(points_left, dtype=np.float64)
        pr = np.asarray(points_right, dtype=np.float64)
    except (TypeError, ValueError):
        return points_left, points_right, scores, 0
    if pl.ndim != 2 or pl.shape[1:] != (2,) or pr.shape != pl.shape or not len(pl):
        return points_left, points_right, scores, 0
    _, first = np.unique(np.concatenate([pl, pr], axis=1), axis=0, return_index=True)
    if len(first) == len(pl):
        return pl, pr, scores, 0
    keep = np.sort(first)
    sc = None if scores is None else np.asarray(scores, dtype=np.float64)[keep]
    return pl[keep], pr[keep], sc, len(pl) - len(keep)


def identical_views(points_left, points_right):
    """``(True, p95_px)`` when the matches hardly move between the views (:data:`IDENTICAL_VIEWS_PX`)."""
    try:
        d = np.linalg.norm(np.asarray(points_left, float) - np.asarray(points_right, float), axis=1)
    except (TypeError, ValueError):
        return False, None
    if len(d) < MIN_DISTINCT or not np.all(np.isfinite(d)):
        return False, None
    p95 = float(np.percentile(d, 95))
    return p95 < IDENTICAL_VIEWS_PX, p95


class _NoEstimate:
    """What ``_run`` records for valid input that no estimate was made from (status, message)."""

    def __init__(self, status, message, n):
        nan3 = np.full(3, np.nan)
        self.status, self.message = status, message
        self.R, self.t, self.q = np.full((3, 3), np.nan), nan3, np.full(4, np.nan)
        self.inliers = np.zeros(n, bool)
        self.rms_px = self.sigma_px = self.threshold_px = np.nan
        self.rotation_sigma_deg = self.baseline_sigma_deg = np.nan
        self.diagnostics = {}
        self.competing_minima = []  # no search was made
        self.sigma_scale = self.information_scale = None


def _check_out_dir(out_dir, overwrite):
    """The output folder as a Path; InputError if it is a file or holds results (without overwrite)."""
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    if out.is_dir() and not overwrite:
        present = [f for f in OUTPUT_FILES if (out / f).exists()]
        if present:
            raise InputError(f"{out}: already holds results ({', '.join(present)}); use --overwrite to replace them")
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        raise InputError(f"{out}: parent folder {parent} " + ("is not a folder" if parent.exists() else "does not exist"))
    return out


# ---------------------------------------------------------------------------
# Output


def plain(v):
    """JSON-safe plain types; NaN and inf become None."""
    if isinstance(v, dict):
        return {str(k): plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [plain(x) for x in v]
    if isinstance(v, np.ndarray):
        return plain(v.tolist())
    if isinstance(v, (np.bool_, bool)):
        return bool(v)
    if isinstance(v, (np.integer, int)):
        return int(v)
    if isinstance(v, (np.floating, float)):
        f = float(v)
        return f if math.isfinite(f) else None
    if v is None or isinstance(v, str):
        return v
    return str(v)


def versions():
    """Versions of stereo_ro and what it runs on, for every record."""
    import cv2
    import scipy

    from . import __version__

    return {"stereo_ro": __version__, "opencv": cv2.__version__, "numpy": np.__version__,
            "scipy": scipy.__version__, "python": platform.python_version()}


def commit_folder(tmp, out, names=OUTPUT_FILES):
    """Move the files ``names`` of the temporary folder ``tmp`` into ``out``, in that order.

    A new ``out`` is the renamed ``tmp`` (all files appear at once); into an existing one the
    files are moved one by one, the last name (``result.json``, the mark of a complete run)
    last, and stale files of an earlier run that this run did not write are removed. The
    earlier run's mark is removed first, and if a move fails (a full disk, an unwritable
    folder, Ctrl-C) the files already moved are removed again, with ``out`` itself when this
    call made it: ``out`` never holds a mark beside files of another run, nor half a run.
    """
    out = Path(out)
    if not out.exists():
        try:
            os.rename(tmp, out)
            return
        except OSError:
            pass  # e.g. made meanwhile: per-file moves below
    created = not out.is_dir()
    if created:
        out.mkdir()
    moved, touched = [], False
    mark, old_mark = out / names[-1], tmp / f".old-{names[-1]}"
    try:
        if mark.exists() and (tmp / names[-1]).exists():
            os.replace(mark, old_mark)  # kept until the new run is complete, restored if nothing changed
        for name in names:
            src = tmp / name
            if src.exists():
                os.replace(src, out / name)
                moved.append(name)
                touched = True
            elif (out / name).exists():
                (out / name).unlink()  # a stale file of an earlier run (overwrite)
                touched = True
    except BaseException:
        for name in moved:
            try:
                (out / name).unlink()
            except OSError:
                pass
        if not touched and old_mark.exists():
            try:
                os.replace(old_mark, mark)  # the earlier run is whole again
            except OSError:
                pass
        if created:
            try:
                out.rmdir()
            except OSError:
                pass
        raise
    shutil.rmtree(tmp, ignore_errors=True)


def opencv_comparison(R, t, pl, pr, cam_l, cam_r, *, inliers=None, time_s=None, status="ok"):
    """OpenCV's pose on the same matches, compared with ``(R, t)``, as a dict; never raises.

    An OpenCV failure (an exception, no model) is recorded under ``error``; when ``R, t``
    is not a full pose (``pure_rotation``, a failed search) OpenCV's pose is recorded
    without a comparison.
    """
    from .opencv_ref import compare, opencv_relative_pose

    try:
        cvp = opencv_relative_pose(pl, pr, cam_l, cam_r)
    except Exception as exc:  # noqa: BLE001  (any OpenCV or input problem: the comparison is optional)
        return {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
    pose_ok = np.all(np.isfinite(R)) and np.all(np.isfinite(t))
    if not pose_ok:
        return {"ok": bool(cvp.ok), "method": cvp.method, "error": cvp.error,
                "note": f"no comparison: stereo_ro's result ({status}) has no full pose",
                "R": cvp.R, "t": cvp.t, "inliers": cvp.n_inliers, "time_s": cvp.time_s, "cv_version": cvp.cv_version}
    try:
        return compare(R, t, cvp, pl, pr, cam_l, cam_r, inliers=inliers, time_s=time_s).as_dict()
    except Exception as exc:  # noqa: BLE001  (the comparison never stops a run)
        return {"ok": False, "method": cvp.method, "error": f"compare: {type(exc).__name__}: {exc}"}


def _temporary_prefix(out):
    return f".{out.name}.tmp-"


def remove_temporaries(out):
    """Remove the temporary folders of ``out`` left by a run that was killed (SIGKILL, power loss).

    They are the hidden ``.<name>.tmp-*`` folders beside ``out`` (:func:`make_temporary_folder`);
    a run in progress into the same ``out`` is not supported, so any found is stale.
    """
    out = Path(out)
    parent = out.parent if str(out.parent) else Path(".")
    prefix = _temporary_prefix(out)
    try:
        found = [p for p in parent.iterdir() if p.name.startswith(prefix) and p.is_dir() and not p.is_symlink()]
    except OSError:
        return
    for p in found:
        shutil.rmtree(p, ignore_errors=True)


def remove_temporaries_within(folder):
    """:func:`remove_temporaries` of every folder in ``folder`` at once, with one listing.

    A batch of pair folders cleans them this way before it starts, and its pairs skip their
    own clean-up (``clean_stale=False``): a listing a pair would make the run quadratic in its
    number of pairs.
    """
    folder = Path(folder)
    try:
        found = [p for p in folder.iterdir()
                 if p.name.startswith(".") and ".tmp-" in p.name and p.is_dir() and not p.is_symlink()]
    except OSError:
        return
    for p in found:
        shutil.rmtree(p, ignore_errors=True)


def make_temporary_folder(out):
    """An empty folder beside ``out`` (same file system, so a rename moves it), mode as mkdir's."""
    out_parent = out.parent if str(out.parent) else Path(".")
    try:
        tmp = Path(tempfile.mkdtemp(dir=out_parent, prefix=_temporary_prefix(out)))
    except OSError as exc:
        raise write_error(out, exc) from None
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o777 & ~umask)  # mkdtemp's 0700 would become out_dir's mode on rename
    return tmp


def _opencv_record(result, pl, pr, cam_l, cam_r):
    return opencv_comparison(result.R, result.t, pl, pr, cam_l, cam_r, inliers=result.inliers,
                             time_s=result.diagnostics.get("timings", {}).get("total"), status=result.status)


def _write_matches(path, pl, pr, inliers, scores, sigma_scale=None, information_scale=None):
    """``matches.npz``: every match, its score, the final inlier mask, each match's noise
    relative to the pair's sigma and the share of its information the noise model keeps
    (``sigma_scale``, ``information_scale``: 1 with one noise scale; for pooling and reports)."""
    n = len(pl)
    scores = np.full(n, np.nan) if scores is None else np.asarray(scores, float)
    sigma_scale = np.ones(n) if sigma_scale is None else np.asarray(sigma_scale, float)
    information_scale = np.ones(n) if information_scale is None else np.asarray(information_scale, float)
    with open(path, "wb") as f:
        np.savez(f, points_left=np.asarray(pl, float), points_right=np.asarray(pr, float),
                 inliers=np.asarray(inliers, bool), scores=scores, sigma_scale=sigma_scale,
                 information_scale=information_scale)
        f.flush()
        os.fsync(f.fileno())


def load_run_matches(run_dir):
    """``(points_left, points_right, inliers)`` of a finished run's ``matches.npz``.

    Raises
    ------
    InputError
        The file is missing or not one of ours.
    """
    path = Path(run_dir) / "matches.npz"
    try:
        with np.load(path) as z:
            pl, pr, inl = (np.asarray(z[k]) for k in ("points_left", "points_right", "inliers"))
    except (OSError, KeyError, ValueError) as exc:
        raise InputError(f"{path}: cannot read the matches of the run ({exc})") from None
    if pl.shape != pr.shape or pl.ndim != 2 or pl.shape[1:] != (2,) or inl.shape != (len(pl),):
        raise InputError(f"{path}: inconsistent arrays")
    return pl.astype(float), pr.astype(float), inl.astype(bool)


def _pair_report(tmp, record, pl, pr, inliers, cam_l, cam_r, images):
    """``report.html`` of one run; a failure to draw is a warning, never a failed run."""
    from .report import PairView, write_report

    try:
        name = record.get("name") or Path(str(record["inputs"].get("left") or record["inputs"].get("matches")
                                               or "pair")).stem
        view = PairView(name=name, record=plain(record), image_left=images[0], image_right=images[1],
                        points_left=pl, points_right=pr, inliers=inliers, camera_left=cam_l, camera_right=cam_r)
        write_report(tmp / "report.html", [view], title=f"stereo_ro: {name}", warnings=record["warnings"])
        return True
    except Exception as exc:  # noqa: BLE001  (the report is a picture of the result, not the result)
        record["warnings"].append(f"report.html not written: {type(exc).__name__}: {exc}")
        return False


def _run(pl, pr, cam_l, cam_r, *, out_dir, baseline_mm, rng, overwrite, inputs, timings, extra=None,
         robust=None, scores=None, report=True, images=(None, None), cameras=None, few_matches=None,
         write_unusable=False, clean_stale=True):
    """Estimate and write one run. ``few_matches``: the message of a valid pair of images with
    fewer than MIN_MATCHES matches (a ``too_few_matches`` result, exit 3, instead of an InputError)."""
    from .inputs import CameraInputs, resolve_baseline
    from .io import write_extrinsics

    t0 = time.perf_counter()
    cameras = cameras if cameras is not None else CameraInputs(cam_l, cam_r)
    baseline_mm, baseline_source = resolve_baseline(baseline_mm, cameras)
    baseline_mm = _check_baseline(baseline_mm)
    out = _check_out_dir(out_dir, overwrite)
    given = len(pl) if hasattr(pl, "__len__") else None
    pl, pr, scores, dropped = drop_duplicate_matches(pl, pr, scores)
    warnings = list(cameras.warnings)
    if dropped:
        warnings.append(f"{dropped} repeated match rows dropped (an exact repeat counts once; it would shrink "
                        "the sigmas without adding information)")
    options = dict(robust or {})
    options.setdefault("rng", rng)
    if scores is not None and "scores" not in options and np.all(np.isfinite(scores)):
        options["scores"] = scores  # the matches' ratio scores order PROSAC's samples
    same, p95 = identical_views(pl, pr) if few_matches is None else (False, None)
    if few_matches is not None:
        result = _NoEstimate("too_few_matches", few_matches, len(pl))
    elif same:
        warnings += _check_in_image(pl, pr, cam_l, cam_r, given)
        result = _NoEstimate("identical_views", f"the two views are one view: 95% of the {len(pl)} matches move "
                             f"at most {p95:.2g} px between them (the same image twice?); no baseline can be "
                             "seen", len(pl))
    else:
        warnings += _check_in_image(pl, pr, cam_l, cam_r, given)
        result = estimate_from_pixels(pl, pr, cam_l, cam_r, **options)
    timings["estimate_s"] = time.perf_counter() - t0
    t1 = time.perf_counter()
    if isinstance(result, _NoEstimate):
        opencv = {"ok": False, "error": f"not run: {result.status}"}
    else:
        opencv = _opencv_record(result, pl, pr, cam_l, cam_r)
    timings["opencv_s"] = time.perf_counter() - t1
    timings["stereo_ro"] = result.diagnostics.get("timings", {})

    has_pose = bool(np.all(np.isfinite(result.R)) and np.all(np.isfinite(result.t)))
    write_pose = has_pose and (result.status in USABLE_STATUSES or write_unusable)
    if not has_pose:
        warnings.append(f"extrinsics.yml not written: status {result.status} has no baseline direction")
    elif not write_pose:
        # every OpenCV reader would use the file; its status key is read by nobody
        warnings.append(f"extrinsics.yml not written: status {result.status} is not a usable estimate "
                        "(--write-unusable writes it anyway)")
    elif result.status not in USABLE_STATUSES:
        warnings.append(f"status {result.status}: the pose in extrinsics.yml is not to be trusted "
                        "(written because of --write-unusable)")
    record = {
        "format": "stereo_ro.result", "version": 1,
        "convention": "X_right = R @ X_left + t, |t| = 1; q = (w, x, y, z); baseline b = -t",
        "status": result.status, "message": result.message, "ok": result.status in USABLE_STATUSES,
        "R": result.R, "t": result.t, "q": result.q,
        "inliers": int(np.sum(result.inliers)), "matches": len(pl), "repeated_matches_dropped": dropped,
        "rms_px": result.rms_px, "sigma_px": result.sigma_px, "threshold_px": result.threshold_px,
        "rotation_sigma_deg": result.rotation_sigma_deg, "baseline_sigma_deg": result.baseline_sigma_deg,
        "baseline_mm": baseline_mm, "T_units": "unit" if baseline_mm is None else "mm",
        "baseline_source": baseline_source, "calibration": cameras.record(),
        "diagnostics": {k: v for k, v in result.diagnostics.items() if k != "timings"},
        "competing_minima": result.competing_minima,
        "opencv": opencv, "inputs": inputs, "cameras": {"left": repr(cam_l), "right": repr(cam_r)},
        "warnings": warnings, "files": [], "timings": timings, "versions": versions(),
    }
    if extra:
        record.update(extra)

    if clean_stale:
        remove_temporaries(out)
    tmp = make_temporary_folder(out)
    try:
        if write_pose:
            write_extrinsics(tmp / "extrinsics.yml", result, cam_l, cam_r, baseline_mm=baseline_mm)
            record["files"].append("extrinsics.yml")
        _write_matches(tmp / "matches.npz", pl, pr, result.inliers, scores, result.sigma_scale,
                       result.information_scale)
        record["files"].append("matches.npz")
        if report:
            t2 = time.perf_counter()
            if _pair_report(tmp, record, np.asarray(pl, float), np.asarray(pr, float), result.inliers, cam_l, cam_r,
                            images):
                record["files"].append("report.html")
            timings["report_s"] = time.perf_counter() - t2
        record["files"].append("result.json")
        timings["total_s"] = time.perf_counter() - t0 + timings.get("matching_s", 0.0)
        text = json.dumps(plain(record), indent=2, allow_nan=False) + "\n"
        with open(tmp / "result.json", "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        commit_folder(tmp, out)
    except OSError as exc:
        raise write_error(out, exc) from None
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    record = plain(record)
    record["out_dir"] = str(out)
    return record


# ---------------------------------------------------------------------------
# Public entry points


def solve_matches(points_left, points_right, calibration, *, out_dir, baseline_mm=None, rng=0, overwrite=False,
                  inputs=None, sizes=None, write_unusable=False):
    """Relative orientation of matched pixels, written into ``out_dir``.

    Parameters
    ----------
    points_left, points_right : (N, 2) array_like
        Matched pixels ``(u, v)``.
    calibration : path, [left path, right path], stereo_ro.io.Calibration, Camera or (Camera, Camera)
        The intrinsics (:func:`stereo_ro.inputs.load_cameras`); a single camera is used for
        both views, with a warning.
    out_dir : path
        Created (atomically, with all its files) when the run succeeds.
    baseline_mm : float or "from-calibration", optional
        Metric baseline length: ``extrinsics.yml`` then has ``T`` in mm. ``"from-calibration"``
        takes ``|T|`` of the calibration's metric pose (``result.json``'s ``baseline_source``
        says where it came from).
    rng : int or numpy.random.Generator
        Seed of the robust search.
    overwrite : bool
        Replace the results of an earlier run in ``out_dir``.
    inputs : dict, optional
        Provenance recorded in ``result.json`` (file names).
    sizes : (width, height) or a pair of them, optional
        Image sizes for calibration files that have none (checked where they have one).
    write_unusable : bool
        Write ``extrinsics.yml`` for a pose whose status is not usable too (by default only
        ``result.json`` and the report say what was found).

    Returns
    -------
    dict
        The contents of ``result.json`` plus ``out_dir``. ``status`` outside
        :data:`USABLE_STATUSES` means a degenerate or failed estimate (still written).

    Raises
    ------
    InputError
        Bad calibration, points, baseline or output folder; fewer than 5 usable pairs.
        Nothing is written then.
    """
    from .inputs import load_cameras

    cams = load_cameras(calibration, sizes)
    timings = {}
    info = dict(inputs or {})
    if cams.source is not None:
        info.setdefault("intrinsics", cams.source)
    return _run(points_left, points_right, cams.left, cams.right, out_dir=out_dir, baseline_mm=baseline_mm, rng=rng,
                overwrite=overwrite, inputs=info, timings=timings, cameras=cams, write_unusable=write_unusable)


def solve_matches_file(matches, calibration, *, out_dir, baseline_mm=None, rng=0, overwrite=False, sizes=None,
                       write_unusable=False):
    """:func:`solve_matches` on a matches file (:func:`stereo_ro.features.load_matches`).

    InputError messages of the estimate name the file.
    """
    from .features import MIN_MATCHES, load_matches
    from .inputs import load_cameras, resolve_baseline

    cams = load_cameras(calibration, sizes)
    m = load_matches(matches, min_rows=MIN_MATCHES)
    resolve_baseline(baseline_mm, cams)
    _check_out_dir(out_dir, overwrite)
    try:
        return solve_matches(m.points_left, m.points_right, cams.calibration or (cams.left, cams.right),
                             out_dir=out_dir, baseline_mm=baseline_mm, rng=rng, overwrite=overwrite,
                             inputs={"matches": str(matches), "intrinsics": cams.source}, sizes=sizes,
                             write_unusable=write_unusable)
    except InputError as exc:
        text = str(exc)
        if text.startswith((str(Path(out_dir)), "baseline_mm")) or (cams.source and text.startswith(cams.source)):
            raise
        raise InputError(f"{matches}: {text}") from None


def _are_cameras(calibration):
    if isinstance(calibration, Camera):
        return True
    return isinstance(calibration, (tuple, list)) and bool(calibration) and all(
        isinstance(c, Camera) for c in calibration)


def match_images(image_left, image_right, cam_l, cam_r, features=None, images=None, allow_few=False):
    """Read two images, check them against their cameras and match them.

    Parameters
    ----------
    image_left, image_right : path
    cam_l, cam_r : Camera
    features : dict, optional
        Keyword arguments of :func:`stereo_ro.features.detect_and_match` (``detector``,
        ``max_features``, ``ratio``, ``mutual``, ``matcher``); ``detector="chessboard"``
        with ``pattern_size`` finds the inner corners of a chessboard instead
        (:func:`stereo_ro.features.chessboard_correspondences`).
    images : (ndarray, ndarray), optional
        The two images already read (else they are read here).
    allow_few : bool
        Return fewer than 5 matches (a valid pair without enough texture: the caller
        records a ``too_few_matches`` result) instead of raising.

    Returns
    -------
    matches : stereo_ro.features.Matches
    images : tuple of ndarray
        The two images as read.
    seconds : float
        Detection and matching time.

    Raises
    ------
    InputError
        Unreadable images, a size that differs from the camera's, no board, fewer than 5 matches.
    """
    from .features import (
        MIN_MATCHES,
        chessboard_correspondences,
        detect_and_match,
        load_image,
    )

    given = images
    images = []
    for i, (path, cam) in enumerate(((image_left, cam_l), (image_right, cam_r))):
        img = load_image(path, name=None) if given is None else given[i]
        h, w = img.shape[:2]
        if (w, h) != tuple(cam.size):
            raise InputError(f"{path}: image is {w}x{h} but the intrinsics say {cam.size[0]}x{cam.size[1]}")
        images.append(img)
    options = dict(features or {})
    detector = options.pop("detector", "sift")
    t0 = time.perf_counter()
    try:
        if detector == "chessboard":
            m = chessboard_correspondences(images[0], images[1],
                                           pattern_size=tuple(options.get("pattern_size", (9, 6))))
        else:
            options.pop("pattern_size", None)
            m = detect_and_match(images[0], images[1], detector, **options)
    except InputError as exc:
        text = str(exc).replace("img_left", str(image_left)).replace("img_right", str(image_right))
        raise InputError(text if text.startswith((str(image_left), str(image_right)))
                         else f"{image_left}: {text}") from None
    seconds = time.perf_counter() - t0
    if len(m) < MIN_MATCHES and not allow_few:
        raise InputError(f"{image_left}: only {len(m)} matches with {image_right} (need {MIN_MATCHES})")
    return m, tuple(images), seconds


def _few_matches_message(m, image_left, image_right):
    """Why a valid pair of images gave fewer than MIN_MATCHES matches, in one line."""
    from .features import MIN_MATCHES

    kps = m.info.get("keypoints")
    if kps is not None and min(kps) == 0:
        which = [str(p) for p, k in zip((image_left, image_right), kps) if k == 0]
        return (f"no features found in {' and '.join(which)} (a uniform or featureless image?); "
                f"{len(m)} matches, need {MIN_MATCHES}")
    found = f" ({kps[0]} and {kps[1]} keypoints)" if kps is not None else ""
    return f"only {len(m)} matches between the images{found}, need {MIN_MATCHES}: too little shared texture"


def solve_pair(image_left, image_right, calibration, *, out_dir, detector="sift", max_features=8000, ratio=0.8,
               features=None, robust=None, baseline_mm=None, rng=0, overwrite=False, report=True, name=None,
               write_unusable=False, fingerprint=None, clean_stale=True):
    """Match two images (:func:`match_images`) and solve as :func:`solve_matches`.

    Parameters
    ----------
    image_left, image_right : path
    calibration, out_dir, baseline_mm, rng, overwrite
        As for :func:`solve_matches`.
    detector, max_features, ratio
        Passed to ``detect_and_match`` (unless ``features`` is given).
    features : dict, optional
        All the matching options (:func:`match_images`); overrides the three above.
    robust : dict, optional
        Options of :func:`stereo_ro.robust.estimate_relative_orientation` (``rng`` defaults
        to ``rng``).
    report : bool
        Also write ``report.html``.
    name : str, optional
        The pair's name in the record and the report.
    write_unusable : bool
        As for :func:`solve_matches`.
    fingerprint : dict, optional
        What the result depends on (:mod:`stereo_ro.runstate`), recorded in ``result.json``.
    clean_stale : bool
        Remove the temporary folders a killed run left beside ``out_dir`` first (one listing
        of its parent); a batch that cleaned its pair folders at once passes False.

    Returns
    -------
    dict
        As :func:`solve_matches`, with ``features`` (the matching counts).

    Raises
    ------
    InputError
        Unreadable images or calibration, an image whose size differs from its camera's,
        an unknown detector, fewer than 5 matches (naming the left image), a bad output
        folder. Nothing is written then.
    """
    from .features import load_image
    from .inputs import load_cameras, resolve_baseline

    pictures = None
    sizes = None
    if not _are_cameras(calibration):
        # The images' sizes complete (or are checked against) the calibration files'.
        pictures = (load_image(image_left, name=None), load_image(image_right, name=None))
        sizes = [(int(p.shape[1]), int(p.shape[0])) for p in pictures]
    from .io.model import ImageSizeMismatch

    try:
        cams = load_cameras(calibration, sizes)
    except ImageSizeMismatch as exc:
        image = (image_left, image_right)[exc.side]
        w, h = exc.image_size
        raise InputError(f"{image}: image is {w}x{h} but the intrinsics say {exc.file_size[0]}x{exc.file_size[1]} "
                         f"({exc})") from None
    cam_l, cam_r, source = cams.left, cams.right, cams.source
    _check_baseline(resolve_baseline(baseline_mm, cams)[0])
    _check_out_dir(out_dir, overwrite)
    if features is None:
        features = {"detector": detector, "max_features": max_features, "ratio": ratio}
    from .features import MIN_MATCHES

    m, images, seconds = match_images(image_left, image_right, cam_l, cam_r, features, images=pictures,
                                      allow_few=True)
    few = _few_matches_message(m, image_left, image_right) if len(m) < MIN_MATCHES else None
    timings = {"matching_s": seconds}
    info = {k: plain(v) for k, v in m.info.items()}
    inputs = {"left": str(image_left), "right": str(image_right), "intrinsics": source}
    extra = {"features": info}
    if name is not None:
        extra["name"] = name
    if fingerprint is not None:
        extra["fingerprint"] = fingerprint
    try:
        return _run(m.points_left, m.points_right, cam_l, cam_r, out_dir=out_dir, baseline_mm=baseline_mm, rng=rng,
                    overwrite=overwrite, inputs=inputs, timings=timings, extra=extra, robust=robust,
                    scores=m.scores, report=report, images=images, cameras=cams, few_matches=few,
                    write_unusable=write_unusable, clean_stale=clean_stale)
    except InputError as exc:
        text = str(exc)
        if text.startswith(str(Path(out_dir))):
            raise
        raise InputError(f"{image_left}: {text}") from None
