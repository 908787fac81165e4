"""Target-free calibration of a stereo rig's extrinsics from many image pairs.

:func:`calibrate_rig` runs a rig configuration (:mod:`stereo_ro.config`):

1. pair the images (:func:`stereo_ro.pairing.pair_images`);
2. estimate every pair on its own (:func:`stereo_ro.batch.run_pairs`: matches, the robust
   Horn solve, the OpenCV comparison, ``pairs/<name>/``);
3. pool the inliers of the usable pairs into one weighted solve and flag the pairs that
   disagree with it (:func:`stereo_ro.rig.pool_pairs`);
4. compare the pooled pose with OpenCV's on the pooled matches, and write ``extrinsics.yml``
   (and the other formats the configuration asks for), ``result.json`` and ``report.html``.

:func:`solve_sequence` does steps 1-2 for consecutive frames of one moving camera and writes
the table of their relative orientations (``sequence.csv``, ``sequence.json``).

Every top-level file is written into a temporary folder first and moved into place when all
are written (``result.json`` last); the pair folders appear whole or not at all, so an
interrupted run resumes (``resume=True``) where it stopped, with the same results.
"""

from __future__ import annotations

import csv
import io
import json
import shutil
import time
from pathlib import Path

import numpy as np

from .batch import PAIRS_FOLDER, run_pairs
from .errors import InputError
from .pipeline import (
    USABLE_STATUSES,
    commit_folder,
    load_calibration,
    load_run_matches,
    make_temporary_folder,
    opencv_comparison,
    plain,
    remove_temporaries,
    versions,
)
from .robust import POOLABLE_STATUSES

__all__ = ["RIG_FILES", "SEQUENCE_FILES", "calibrate_rig", "solve_sequence"]

RIG_FILES = ("extrinsics.yml", "calibration.json", "camchain.yaml", "left.yaml", "right.yaml", "report.html",
             "result.json")
SEQUENCE_FILES = ("sequence.csv", "sequence.json", "report.html", "result.json")
# POOLABLE_STATUSES (stereo_ro.robust.STATUS_TABLE): the pair statuses whose inliers go into
# the pooled solve. Low parallax or an ambiguity leaves a pair's own pose undetermined, but
# its inliers still constrain the pooled pose (stereo_ro.rig's test guards against a wrong
# inlier set).
CONVENTION = "X_right = R @ X_left + t, |t| = 1; q = (w, x, y, z); baseline b = -t"


def _check_out(out, overwrite, resume, names):
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        raise InputError(f"{out}: parent folder {parent} " + ("is not a folder" if parent.exists() else "does not exist"))
    if out.is_dir() and not (overwrite or resume):
        present = [n for n in names if (out / n).exists()]
        if (out / PAIRS_FOLDER).is_dir() and any((out / PAIRS_FOLDER).iterdir()):
            present.append(f"{PAIRS_FOLDER}/")
        if present:
            raise InputError(f"{out}: already holds results ({', '.join(present)}); "
                             "use --overwrite to replace them or --resume to complete them")
    return out


def _all_failed(outcomes):
    """InputError when no pair got as far as an estimate (every one a bad input)."""
    if outcomes and all(o.record is None for o in outcomes):
        more = f" (and {len(outcomes) - 1} more pairs failed)" if len(outcomes) > 1 else ""
        raise InputError(f"{outcomes[0].error}{more}")


def _start_over(out, overwrite, resume):
    """Before an overwriting run: the earlier ``result.json`` goes first, so that an interrupted
    run is never mistaken for a complete one (``--resume`` completes it)."""
    if overwrite and not resume and (out / "result.json").is_file():
        (out / "result.json").unlink()


def _drop_stale_pairs(out, pairs):
    """Pair folders of an earlier run that this run's pairing does not have."""
    root = out / PAIRS_FOLDER
    names = {p.name for p in pairs}
    if root.is_dir():
        for d in root.iterdir():
            if d.is_dir() and not d.name.startswith(".") and d.name not in names:
                shutil.rmtree(d, ignore_errors=True)


def _pair_summary(o):
    r = o.record
    base = {"name": o.name, "left": o.left, "right": o.right, "folder": f"{PAIRS_FOLDER}/{o.name}",
            "resumed": o.resumed}
    if r is None:
        return {**base, "status": "input_error", "message": o.error, "ok": False}
    cv = r.get("opencv") or {}
    return {**base, "status": r["status"], "message": r["message"], "ok": r["status"] in USABLE_STATUSES,
            "R": r.get("R"), "t": r.get("t"), "q": r.get("q"), "inliers": r.get("inliers"),
            "matches": r.get("matches"), "rms_px": r.get("rms_px"), "sigma_px": r.get("sigma_px"),
            "rotation_sigma_deg": r.get("rotation_sigma_deg"), "baseline_sigma_deg": r.get("baseline_sigma_deg"),
            "opencv_rotation_deg": cv.get("rotation_angle_deg"), "opencv_baseline_deg": cv.get("baseline_angle_deg"),
            "opencv_ok": cv.get("ok"), "timings": r.get("timings")}


def _observations(outcomes, cam_l, cam_r):
    """``(PairObservations, (points_left, points_right))`` of every usable pair."""
    from .rig import PairObservations

    obs, points = [], []
    for o in outcomes:
        r = o.record
        if r is None or r["status"] not in POOLABLE_STATUSES or not r.get("sigma_px"):
            continue
        pl, pr, inl = load_run_matches(o.out_dir)
        if inl.sum() < 5:
            continue
        rl, jl = cam_l.pixels_to_rays(pl[inl])
        rr, jr = cam_r.pixels_to_rays(pr[inl])
        obs.append(PairObservations(o.name, rl, rr, jl, jr, float(r["sigma_px"]),
                                    np.asarray(r["R"], float), np.asarray(r["t"], float)))
        points.append((pl, pr, inl))
    return obs, points


def _views(outcomes, cam_l, cam_r, flagged):
    """The report's pair views (images read again; their figures are drawn by the report).

    Only the pairs that get figures (the report's default: all up to 30, beyond that the
    first, the flagged and the failed ones) have their images read: a long job's report
    does not hold every image of the job in memory at once.
    """
    from .features import load_image
    from .report import PairView, default_figures_for

    records = []
    for o in outcomes:
        record = dict(o.record) if o.record is not None else {
            "status": "input_error", "message": o.error, "R": None, "t": None, "warnings": [o.error]}
        record["flagged"] = o.name in flagged
        if o.name in flagged:
            record.setdefault("warnings", []).append(f"left out of the pooled pose: {flagged[o.name]}")
        records.append(plain(record))
    with_figs = default_figures_for([PairView(name=o.name, record=r) for o, r in zip(outcomes, records)], flagged)
    views = []
    for i, (o, record) in enumerate(zip(outcomes, records)):
        images = [None, None]
        pl = pr = inl = None
        if i in with_figs:
            for k, path in enumerate((o.left, o.right)):
                try:
                    images[k] = load_image(path, name=None)
                except InputError:
                    pass
            if o.record is not None:
                try:
                    pl, pr, inl = load_run_matches(o.out_dir)
                except InputError:
                    pass
        views.append(PairView(name=o.name, record=record, image_left=images[0], image_right=images[1],
                              points_left=pl, points_right=pr, inliers=inl, camera_left=cam_l, camera_right=cam_r))
    return views


def _write_report(tmp, make_views, pooled, title, warnings, config):
    try:
        from .report import write_report

        write_report(tmp / "report.html", make_views(), pooled=pooled, title=title, warnings=warnings,
                     config=config)
        return None
    except Exception as exc:  # noqa: BLE001  (a failed drawing never loses the results)
        return f"report.html not written: {type(exc).__name__}: {exc}"


def _write_json(path, record):
    text = json.dumps(plain(record), indent=2, allow_nan=False) + "\n"
    with open(path, "w", encoding="utf-8") as f:
        f.write(text)


def _finish(out, files, write):
    """Write through a temporary folder and move the files into ``out`` (``result.json`` last)."""
    out.mkdir(exist_ok=True)
    remove_temporaries(out)
    tmp = make_temporary_folder(out)
    try:
        write(tmp)
        commit_folder(tmp, out, names=files)
    except OSError as exc:
        raise InputError(f"{out}: cannot write the results ({exc.strerror or exc})") from None
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def calibrate_rig(config, out_dir=None, *, jobs=1, resume=False, overwrite=False, progress=None):
    """Calibrate a rig's extrinsics from the image pairs of a configuration.

    Parameters
    ----------
    config : path or stereo_ro.config.RigConfig
        A rig configuration with an ``images`` section.
    out_dir : path, optional
        Default: the folder of ``output.extrinsics``, else ``<config name>_ro`` beside it.
    jobs : int
        Worker processes for the pairs (results identical to ``jobs=1``).
    resume : bool
        Keep the pairs already solved in ``out_dir``; solve the rest; pool again.
    overwrite : bool
        Replace an earlier run's results.
    progress : callable, optional
        ``progress(outcome, done, total)`` after each pair (:func:`stereo_ro.batch.run_pairs`).

    Returns
    -------
    dict
        The contents of ``result.json``: the pooled ``status``, ``R``, ``t``, ``q``,
        sigmas, ``pairs_used``, ``pairs_flagged``, ``pairs`` (each pair's summary),
        ``opencv`` (on the pooled matches), ``timings``, plus ``out_dir``.

    Raises
    ------
    InputError
        A bad configuration, calibration, image folder or output folder; no pairs. Nothing
        is written then. Pairs that fail on their own are recorded, not raised.
    """
    from .config import RigConfig, load_rig_config
    from .pairing import pair_images

    t0 = time.perf_counter()
    cfg = config if isinstance(config, RigConfig) else load_rig_config(config)
    if cfg.images is None:
        raise InputError(f"{cfg.path}: images: required section missing for calibrate (left, right, pairing)")
    calibration = cfg.load_calibration()
    cam_l, cam_r, _ = load_calibration(calibration)
    ext_name = cfg.output["extrinsics"].name if cfg.output.get("extrinsics") is not None else "extrinsics.yml"
    if out_dir is None:
        out_dir = (cfg.output["extrinsics"].parent if cfg.output.get("extrinsics") is not None
                   else cfg.path.parent / f"{cfg.path.stem}_ro")
    names = tuple(dict.fromkeys((ext_name,) + RIG_FILES))
    out = _check_out(out_dir, overwrite, resume, names)
    pairing = pair_images(cfg.images["left"], cfg.images.get("right"), cfg.images.get("pairing", "auto"))
    robust = dict(cfg.robust)
    seed = robust.pop("rng", 0)
    out.mkdir(exist_ok=True)
    _start_over(out, overwrite, resume)
    t1 = time.perf_counter()
    outcomes = run_pairs(pairing.pairs, (cam_l, cam_r), out, features=cfg.features, robust=robust,
                         baseline_mm=cfg.baseline_mm, seed=seed, jobs=jobs, resume=resume, overwrite=overwrite,
                         progress=progress)
    timings = {"pairs_s": time.perf_counter() - t1}
    _all_failed(outcomes)

    warnings = []
    if pairing.unpaired_left or pairing.unpaired_right:
        warnings.append(f"unpaired images: {pairing.describe()}")
    for o in outcomes:
        if o.record is None:
            warnings.append(f"pair {o.name}: {o.error}")
        elif o.record["status"] not in USABLE_STATUSES:
            warnings.append(f"pair {o.name}: {o.record['status']}: {o.record['message']}")

    t2 = time.perf_counter()
    obs, points = _observations(outcomes, cam_l, cam_r)
    record = {"format": "stereo_ro.rig_result", "version": 1, "convention": CONVENTION, "config": str(cfg.path),
              "pairing": {"rule": pairing.rule, "pairs": len(pairing.pairs),
                          "unpaired_left": [str(p) for p in pairing.unpaired_left],
                          "unpaired_right": [str(p) for p in pairing.unpaired_right]},
              "baseline_mm": cfg.baseline_mm, "T_units": "unit" if cfg.baseline_mm is None else "mm"}
    pooled = None
    if not obs:
        record.update(status="failed", ok=False, message=f"no usable pair among {len(outcomes)}: nothing to pool",
                      R=None, t=None, q=None)
    else:
        from .rig import pool_pairs

        pooled = pool_pairs(obs, rng=seed, **cfg.pooling, **cfg.solver)
        s = pooled.solution
        used = set(pooled.used)
        flagged = {f["name"]: f["reason"] for f in pooled.flagged}
        for f in pooled.flagged:
            warnings.append(f"pair {f['name']} left out: {f['reason']}")
        n_used = len(pooled.used)
        record.update(
            status="ok", ok=True,
            message=(f"pooled {n_used} of {len(outcomes)} pairs ({pooled.rays} inlier rays)"
                     + (f"; {len(pooled.flagged)} flagged" if pooled.flagged else "")),
            R=s.R, t=s.t, q=s.q, inliers=pooled.rays, rms_px=s.rms_px,
            rotation_sigma_deg=s.rotation_sigma_deg, baseline_sigma_deg=s.baseline_sigma_deg,
            noise_scale=s.noise_scale, pairs_used=pooled.used, pairs_flagged=pooled.flagged,
            pair_tests=pooled.pairs, flag_threshold_chi2=pooled.threshold, flag_noise_scale2=pooled.noise_scale2)
        pl = np.concatenate([p[0] for o, p in zip(obs, points) if o.name in used])
        pr = np.concatenate([p[1] for o, p in zip(obs, points) if o.name in used])
        inl = np.concatenate([p[2] for o, p in zip(obs, points) if o.name in used])
        t3 = time.perf_counter()
        record["opencv"] = opencv_comparison(s.R, s.t, pl, pr, cam_l, cam_r, inliers=inl)
        timings["opencv_s"] = time.perf_counter() - t3
    flagged = {f["name"]: f["reason"] for f in (pooled.flagged if pooled else [])}
    record["pairs"] = [dict(_pair_summary(o), used=pooled is not None and o.name in pooled.used,
                            flagged=o.name in flagged) for o in outcomes]
    timings["pooling_s"] = time.perf_counter() - t2 - timings.get("opencv_s", 0.0)
    record["warnings"] = warnings
    record["versions"] = versions()
    record["timings"] = timings

    def write(tmp):
        files = []
        if pooled is not None:
            files += _write_calibration_files(tmp, ext_name, pooled.solution, cam_l, cam_r, cfg)
        t4 = time.perf_counter()
        problem = _write_report(tmp, lambda: _views(outcomes, cam_l, cam_r, flagged), plain(record),
                                f"stereo_ro rig calibration: {cfg.path.name}", warnings, str(cfg.path))
        timings["report_s"] = time.perf_counter() - t4
        if problem:
            warnings.append(problem)
        else:
            files.append("report.html")
        files.append("result.json")
        record["files"] = files
        timings["total_s"] = time.perf_counter() - t0
        _write_json(tmp / "result.json", record)

    if overwrite:
        _drop_stale_pairs(out, pairing.pairs)
    _finish(out, names, write)
    result = plain(record)
    result["out_dir"] = str(out)
    return result


def _write_calibration_files(tmp, ext_name, solution, cam_l, cam_r, cfg):
    """The pooled pose in the formats of ``output.formats``; returns the names written."""
    from .io import (
        Calibration,
        write_extrinsics,
        write_json,
        write_kalibr,
        write_ros_camera_info,
    )

    formats = cfg.output.get("formats", ["opencv"])
    files = []
    if "opencv" in formats:
        write_extrinsics(tmp / ext_name, solution, cam_l, cam_r, baseline_mm=cfg.baseline_mm,
                         header=cfg.output.get("header", "1.0"))
        files.append(ext_name)
    T = np.asarray(solution.t, float) * (cfg.baseline_mm if cfg.baseline_mm else 1.0)
    calib = Calibration(left=cam_l, right=cam_r, R=solution.R, T=T, T_units="mm" if cfg.baseline_mm else "unit",
                        format="json")
    if "json" in formats:
        write_json(tmp / "calibration.json", calib, extra={"rotation_sigma_deg": solution.rotation_sigma_deg,
                                                           "baseline_sigma_deg": solution.baseline_sigma_deg})
        files.append("calibration.json")
    if "kalibr" in formats:
        write_kalibr(tmp / "camchain.yaml", calib)
        files.append("camchain.yaml")
    if "ros" in formats:
        write_ros_camera_info(tmp / "left.yaml", tmp / "right.yaml", calib)
        files += ["left.yaml", "right.yaml"]
    return files


# ---------------------------------------------------------------------------
# Sequences of one moving camera

SEQUENCE_COLUMNS = ("pair", "frame_a", "frame_b", "status", "rotation_deg", "qw", "qx", "qy", "qz",
                    "tx", "ty", "tz", "rotation_sigma_deg", "baseline_sigma_deg", "inliers", "matches",
                    "rms_px", "sigma_px", "message")


def _sequence_row(o):
    from .geometry import rotation_angle

    r = o.record or {}
    q = r.get("q") or [None] * 4
    t = r.get("t") or [None] * 3
    R = r.get("R")
    angle = None
    if R is not None and all(v is not None for row in R for v in row):
        angle = float(np.rad2deg(rotation_angle(np.asarray(R, float), np.eye(3))))
    return {"pair": o.name, "frame_a": Path(o.left).name, "frame_b": Path(o.right).name,
            "status": o.status, "rotation_deg": angle, "qw": q[0], "qx": q[1], "qy": q[2], "qz": q[3],
            "tx": t[0], "ty": t[1], "tz": t[2], "rotation_sigma_deg": r.get("rotation_sigma_deg"),
            "baseline_sigma_deg": r.get("baseline_sigma_deg"), "inliers": r.get("inliers"),
            "matches": r.get("matches"), "rms_px": r.get("rms_px"), "sigma_px": r.get("sigma_px"),
            "message": r.get("message") if o.record is not None else o.error}


def _csv_text(rows):
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=SEQUENCE_COLUMNS, lineterminator="\n")
    w.writeheader()
    for row in rows:
        w.writerow({k: ("" if v is None else (repr(float(v)) if isinstance(v, float) else v))
                    for k, v in row.items()})
    return buf.getvalue()


def solve_sequence(folder, calibration, out_dir, *, step=1, features=None, robust=None, seed=0, jobs=1,
                   resume=False, overwrite=False, progress=None):
    """The relative orientation of each frame to the frame ``step`` later, for one moving camera.

    Parameters
    ----------
    folder : path
        A folder (or glob) of frames, in natural order of their names.
    calibration : path, Calibration or Camera
        The camera (the left one of a stereo file).
    out_dir : path
    step : int
        Frame gap.
    features, robust : dict, optional
        Options of :func:`stereo_ro.pipeline.solve_pair`.
    seed, jobs, resume, overwrite, progress
        As for :func:`calibrate_rig`.

    Returns
    -------
    dict
        The contents of ``result.json``: ``status`` (``ok`` when every pair is usable,
        else ``degenerate_pairs``), ``rows`` (the table), ``timings``, plus ``out_dir``.
        Each row's pose is frame ``b`` from frame ``a``: ``X_b = R @ X_a + t``, ``|t| = 1``.
    """
    from .pairing import sequence_frames

    t0 = time.perf_counter()
    cam, _, source = load_calibration(calibration)
    out = _check_out(out_dir, overwrite, resume, SEQUENCE_FILES)
    pairs = sequence_frames(folder, step)
    out.mkdir(exist_ok=True)
    _start_over(out, overwrite, resume)
    outcomes = run_pairs(pairs, (cam, cam), out, features=features, robust=robust, seed=seed, jobs=jobs,
                         resume=resume, overwrite=overwrite, progress=progress)
    _all_failed(outcomes)
    rows = [_sequence_row(o) for o in outcomes]
    bad = [r for r in rows if r["status"] not in USABLE_STATUSES]
    warnings = [f"pair {r['pair']}: {r['status']}: {r['message']}" for r in bad]
    record = {"format": "stereo_ro.sequence_result", "version": 1,
              "convention": "X_b = R @ X_a + t for frame a -> frame b (a before b), |t| = 1; q = (w, x, y, z)",
              "folder": str(folder), "step": step, "intrinsics": source,
              "status": "ok" if not bad else "degenerate_pairs", "ok": not bad,
              "message": (f"{len(rows)} frame pairs, all usable" if not bad else
                          f"{len(bad)} of {len(rows)} frame pairs degenerate or failed (see sequence.csv)"),
              "rows": rows, "warnings": warnings, "versions": versions()}

    def write(tmp):
        (tmp / "sequence.csv").write_text(_csv_text(rows), encoding="utf-8")
        _write_json(tmp / "sequence.json", {"convention": record["convention"], "columns": list(SEQUENCE_COLUMNS),
                                            "rows": rows})
        files = ["sequence.csv", "sequence.json"]
        problem = _write_report(tmp, lambda: _views(outcomes, cam, cam, {}), None,
                                f"stereo_ro sequence: {folder} (step {step})", warnings, None)
        if problem:
            warnings.append(problem)
        else:
            files.append("report.html")
        record["files"] = files + ["result.json"]
        record["timings"] = {"total_s": time.perf_counter() - t0}
        _write_json(tmp / "result.json", record)

    if overwrite:
        _drop_stale_pairs(out, pairs)
    _finish(out, SEQUENCE_FILES, write)
    result = plain(record)
    result["out_dir"] = str(out)
    return result

