"""Target-free calibration of a stereo rig's extrinsics from many image pairs.

:func:`calibrate_rig` runs a rig configuration (:mod:`stereo_ro.config`):

1. pair the images (:func:`stereo_ro.pairing.pair_images`);
2. estimate every pair on its own (:func:`stereo_ro.batch.run_pairs`: matches, the robust
   Horn solve, the OpenCV comparison, ``pairs/<name>/``);
3. pool the inliers of the usable pairs into one weighted solve and flag the pairs that
   disagree with it (:func:`stereo_ro.reduction.pool_by_reduction`: each pair's normal
   equations summed on the workers, from its ``inlier_rays.npz``; the rays never reach the
   parent);
4. compare the pooled pose with OpenCV's on the pooled matches, and write ``extrinsics.yml``
   (and the other formats the configuration asks for), ``result.json`` and ``report.html``.

:func:`solve_sequence` does steps 1-2 for consecutive frames of one moving camera and writes
the table of their relative orientations (``sequence.csv``, ``sequence.json``).

Every top-level file is written into a temporary folder first and moved into place when all
are written (``result.json`` last); the pair folders appear whole or not at all, so an
interrupted run resumes (``resume=True``) where it stopped, with the same results.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .batch import PAIRS_FOLDER, run_pairs
from .errors import InputError
from .inputs import image_size, load_cameras
from .io.model import MissingImageSize
from .runstate import OutputLock
from .pipeline import (
    USABLE_STATUSES,
    commit_folder,
    load_run_matches,
    make_temporary_folder,
    opencv_comparison,
    plain,
    remove_temporaries,
    versions,
    write_error,
)
from .statuses import POOLABLE_STATUSES

__all__ = ["RIG_FILES", "SEQUENCE_FILES", "calibrate_rig", "solve_sequence"]

RIG_FILES = ("extrinsics.yml", "calibration.json", "camchain.yaml", "left.yaml", "right.yaml", "orbslam3.yaml",
             "left.cameramodel", "right.cameramodel", "cameras.txt", "basalt_calibration.json", "report.html",
             "result.json")
SEQUENCE_FILES = ("sequence.csv", "sequence.json", "report.html", "result.json")
# POOLABLE_STATUSES (stereo_ro.statuses.STATUS_TABLE): the pair statuses whose inliers go into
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


def run_fingerprint(command, pairs, cameras, options):
    """The fingerprint of a multi-pair run's top level: options, cameras, the pairs by name.

    The images' content is in each pair's own fingerprint (:func:`stereo_ro.batch.pair_fingerprint`).
    """
    import hashlib

    from .runstate import fingerprint

    names = "\n".join(p.name for p in pairs)
    return fingerprint(command, {"pairs": hashlib.sha256(names.encode()).hexdigest()}, cameras, options)


def check_resume_top(out, fmt, fp, resume, overwrite):
    """On ``--resume``: refuse a folder of another command, or a finished run with another fingerprint.

    With ``--overwrite`` too, a finished run with other options is recomputed (its matching
    pairs kept); a folder of another command is refused either way (its pairs are not ours).
    """
    from .runstate import differences

    path = Path(out) / "result.json"
    if not resume or not path.is_file():
        return
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return  # unreadable: the run is done again
    if not isinstance(record, dict):
        return
    if record.get("format") != fmt:
        raise InputError(f"{out}: --resume refused: the folder holds the results of another command "
                         f"({plain(record.get('format'))!s:.60}, not {fmt}); give another --out")
    diff = differences(record.get("fingerprint"), fp)
    if diff and not overwrite:
        raise InputError(f"{out}: --resume refused: its finished run was made with other inputs or options "
                         f"({', '.join(diff[:6])}); --resume --overwrite redoes what differs, --overwrite starts over")


def remove_if_empty(out, created):
    """After a run that wrote nothing: remove an empty ``pairs/``, and ``out`` when this run made it."""
    for folder, mine in ((Path(out) / PAIRS_FOLDER, True), (Path(out), created)):
        try:
            if mine and folder.is_dir() and not any(folder.iterdir()):
                folder.rmdir()
        except OSError:
            pass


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


# The pooled OpenCV comparison runs on at most this many matches (of evenly spaced pairs):
# its cost and the parent's memory stay bounded however many pairs a rig has.
OPENCV_POOLED_MAX_POINTS = 200_000


def _pool_entries(outcomes):
    """``(name, folder, sigma_px, R, t, inliers)`` of every poolable pair, from the records only."""
    entries = []
    for o in outcomes:
        r = o.record
        if r is None or r["status"] not in POOLABLE_STATUSES or not r.get("sigma_px") or (r.get("inliers") or 0) < 5:
            continue
        entries.append((o.name, str(o.out_dir), float(r["sigma_px"]), np.asarray(r["R"], float),
                        np.asarray(r["t"], float), int(r["inliers"])))
    return entries


def _pool(entries, cameras, executor, cfg, seed):
    """The pooled pose: a reduction over the pair folders on the executor's workers.

    The reduction refines the exact image-plane weighted error (the solver's default); a
    configuration asking the solver for another weighting pools in memory
    (:func:`stereo_ro.rig.pool_pairs`, the reference implementation).
    """
    if cfg.solver.get("weighting", "exact") != "exact":
        from .rig import PairObservations, pool_pairs

        obs = []
        for name, folder, sigma, R, t, _ in entries:
            from .reduction_tasks import load_pair_noise, load_pair_rays

            obs.append(PairObservations(name, *load_pair_rays(folder, cameras), sigma, R, t,
                                        **load_pair_noise(folder)))
        return pool_pairs(obs, rng=seed, **cfg.pooling, **cfg.solver)
    from .reduction import pool_by_reduction
    from .reduction_tasks import FolderSource

    source = FolderSource(executor, [(e[1], e[2]) for e in entries], cameras)
    return pool_by_reduction(source, [e[0] for e in entries], [e[5] for e in entries], [e[2] for e in entries],
                             [(e[3], e[4]) for e in entries], **cfg.pooling)


def _pooled_matches(entries):
    """The matches of the pooled pairs for the OpenCV comparison (evenly spaced pairs within the budget)."""
    total = sum(e[5] for e in entries)
    stride = max(1, int(np.ceil(total / OPENCV_POOLED_MAX_POINTS)))
    chosen = entries[::stride]
    parts = [load_run_matches(e[1]) for e in chosen]
    return (np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]),
            np.concatenate([p[2] for p in parts]), len(chosen))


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
        raise write_error(out, exc) from None
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def calibrate_rig(config, out_dir=None, *, jobs=1, resume=False, overwrite=False, progress=None, scheduler=None,
                  executor=None):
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
    scheduler : str, optional
        A Dask scheduler (``local:N``, ``tcp://host:port``, ``tls://host:port``); default the
        configuration's ``run.scheduler``, else ``STEREO_RO_SCHEDULER``, else the local pool of
        ``jobs`` processes (:func:`stereo_ro.executors.resolve_scheduler`).
    executor : stereo_ro.executors.Executor, optional
        An executor already open (then ``scheduler`` and ``jobs`` are not used; it stays open).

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
    pairing = None
    try:
        calibration = cfg.load_calibration()
    except MissingImageSize:
        # A file without an image size (stereo_calib's intrinsics.yml): the first pair's images give it
        # (every pair's images are checked against their cameras when matched).
        pairing = pair_images(cfg.images["left"], cfg.images.get("right"), cfg.images.get("pairing", "auto"))
        if not pairing.pairs:
            raise
        first = pairing.pairs[0]
        calibration = cfg.load_calibration((image_size(first.left), image_size(first.right)))
    cams = load_cameras(calibration)
    _check_output_formats(cfg, cams.left, cams.right)
    ext_name = cfg.output["extrinsics"].name if cfg.output.get("extrinsics") is not None else "extrinsics.yml"
    if out_dir is None:
        out_dir = (cfg.output["extrinsics"].parent if cfg.output.get("extrinsics") is not None
                   else cfg.path.parent / f"{cfg.path.stem}_ro")
    names = tuple(dict.fromkeys((ext_name,) + RIG_FILES))
    out = _check_out(out_dir, overwrite, resume, names)
    with OutputLock(out) as lock:  # a second run on this folder refuses at once
        out = _check_out(out, overwrite, resume, names)  # under the lock
        if pairing is None:
            pairing = pair_images(cfg.images["left"], cfg.images.get("right"), cfg.images.get("pairing", "auto"))
        robust = dict(cfg.robust)
        seed = robust.pop("rng", 0)
        fp = run_fingerprint("calibrate", pairing.pairs, (cams.left, cams.right), {
            "features": cfg.features, "robust": robust, "seed": seed, "baseline_mm": cfg.baseline_mm,
            "solver": cfg.solver, "pooling": cfg.pooling,
            "output": {"extrinsics": ext_name, "header": cfg.output.get("header"),
                       "formats": cfg.output.get("formats")}})
        check_resume_top(out, "stereo_ro.rig_result", fp, resume, overwrite)
        run = _RigRun(cfg, out, ext_name, names, pairing, cams, robust, seed, fp, lock, created=not out.exists())
        out.mkdir(exist_ok=True)
        with _open_executor(executor, scheduler, cfg.run.get("scheduler"), jobs) as ex:
            return _calibrate(run, ex, t0, resume=resume, overwrite=overwrite, progress=progress)


@contextlib.contextmanager
def _open_executor(executor, scheduler, configured, jobs):
    """The given executor (left open), or one made from the scheduler's choice and closed after."""
    if executor is not None:
        yield executor
        return
    from .executors import make_executor, resolve_scheduler

    chosen, _ = resolve_scheduler(scheduler, configured)
    with make_executor(chosen, jobs) as ex:
        yield ex


@dataclass(frozen=True)
class _RigRun:
    """What :func:`calibrate_rig` settled before the pairs run: the inputs, the folder and its lock."""

    cfg: object
    out: Path
    ext_name: str
    names: tuple
    pairing: object
    cams: object
    robust: dict
    seed: int
    fingerprint: dict
    lock: object
    created: bool


def _calibrate(run, executor, t0, *, resume, overwrite, progress):
    cfg, out, pairing, cams = run.cfg, run.out, run.pairing, run.cams
    cam_l, cam_r = cams.left, cams.right
    t1 = time.perf_counter()
    try:
        _start_over(out, overwrite, resume)
        outcomes = run_pairs(pairing.pairs, (cam_l, cam_r), out, features=cfg.features, robust=run.robust,
                             baseline_mm=cfg.baseline_mm, seed=run.seed, resume=resume, overwrite=overwrite,
                             progress=progress, command="calibrate", executor=executor)
        _all_failed(outcomes)
    except BaseException:
        remove_if_empty(out, run.created)
        raise
    timings = {"pairs_s": time.perf_counter() - t1}

    warnings = list(cams.warnings)
    if pairing.unpaired_left or pairing.unpaired_right:
        warnings.append(f"unpaired images: {pairing.describe()}")
    for o in outcomes:
        if o.record is None:
            warnings.append(f"pair {o.name}: {o.error}")
        elif o.record["status"] not in USABLE_STATUSES:
            warnings.append(f"pair {o.name}: {o.record['status']}: {o.record['message']}")

    t2 = time.perf_counter()
    entries = _pool_entries(outcomes)
    record = {"format": "stereo_ro.rig_result", "version": 1, "convention": CONVENTION, "config": str(cfg.path),
              "pairing": {"rule": pairing.rule, "pairs": len(pairing.pairs),
                          "unpaired_left": [str(p) for p in pairing.unpaired_left],
                          "unpaired_right": [str(p) for p in pairing.unpaired_right]},
              "baseline_mm": cfg.baseline_mm, "T_units": "unit" if cfg.baseline_mm is None else "mm",
              "calibration": cams.record(), "fingerprint": run.fingerprint}
    pooled = None
    if not entries:
        record.update(status="failed", ok=False, message=f"no usable pair among {len(outcomes)}: nothing to pool",
                      R=None, t=None, q=None)
    else:
        pooled = _pool(entries, (cam_l, cam_r), executor, cfg, run.seed)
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
            noise_scale=s.noise_scale, covariance=s.covariance, pairs_used=pooled.used, pairs_flagged=pooled.flagged,
            pair_tests=pooled.pairs, flag_threshold_chi2=pooled.threshold, flag_noise_scale2=pooled.noise_scale2)
        record["pooling"] = {"method": pooled.info.get("method", "in_memory"), "rounds": pooled.info["rounds"],
                             "evaluations": pooled.info.get("evaluations")}
        t3 = time.perf_counter()
        compared = [e for e in entries if e[0] in used]
        pl, pr, inl, taken = _pooled_matches(compared)
        record["opencv"] = opencv_comparison(s.R, s.t, pl, pr, cam_l, cam_r, inliers=inl)
        if taken < len(compared):
            record["opencv"]["note"] = (f"on the matches of {taken} of the {len(compared)} pooled pairs (evenly "
                                        f"spaced, at most {OPENCV_POOLED_MAX_POINTS} points)")
        timings["opencv_s"] = time.perf_counter() - t3
    flagged = {f["name"]: f["reason"] for f in (pooled.flagged if pooled else [])}
    record["pairs"] = [dict(_pair_summary(o), used=pooled is not None and o.name in pooled.used,
                            flagged=o.name in flagged) for o in outcomes]
    timings["pooling_s"] = time.perf_counter() - t2 - timings.get("opencv_s", 0.0)
    record["warnings"] = warnings
    record["versions"] = versions()
    record["executor"] = executor.describe()
    record["timings"] = timings

    def write(tmp):
        files = []
        if pooled is not None:
            files += _write_calibration_files(tmp, run.ext_name, pooled.solution, cam_l, cam_r, cfg)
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
    run.lock.check()  # still this run's folder
    _finish(out, run.names, write)
    result = plain(record)
    result["out_dir"] = str(out)
    return result


def _check_output_formats(cfg, cam_l, cam_r):
    """InputError before any work when output.formats cannot be written for these cameras.

    A metric format without a baseline, or cameras a format cannot hold (Kalibr's radtan has no k3,
    ORB-SLAM3's PinHole no k4..k6): every format asked for is written once, with a stand-in pose,
    into a temporary folder.
    """
    import tempfile
    from types import SimpleNamespace

    metric = [f for f in cfg.output.get("formats", []) if f in ("ros", "kalibr", "orbslam3", "basalt")]
    if metric and cfg.baseline_mm is None:
        raise InputError(f"{cfg.path}: output.formats {', '.join(metric)} need a metric baseline (their readers take "
                         "|T| = 1 as 1 metre); set rig.baseline_mm or drop them")
    stand_in = SimpleNamespace(R=np.eye(3), t=np.array([-1.0, 0.0, 0.0]), rotation_sigma_deg=float("nan"),
                               baseline_sigma_deg=float("nan"))
    try:
        folder = tempfile.TemporaryDirectory()
    except OSError:
        return  # no temporary folder: the formats are checked when they are written
    with folder as d:
        try:
            _write_calibration_files(Path(d), "extrinsics.yml", stand_in, cam_l, cam_r, cfg)
        except InputError as exc:
            text = str(exc).replace(str(Path(d)) + "/", "")
            raise InputError(f"{cfg.path}: output.formats: {text}") from None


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
    if "orbslam3" in formats:
        from .io.orbslam import write_orbslam3

        write_orbslam3(tmp / "orbslam3.yaml", calib)
        files.append("orbslam3.yaml")
    if "mrcal" in formats:
        from .io.mrcal import write_mrcal

        write_mrcal(tmp / "left.cameramodel", tmp / "right.cameramodel", calib)
        files += ["left.cameramodel", "right.cameramodel"]
    if "colmap" in formats:
        from .io.colmap import write_colmap_cameras

        write_colmap_cameras(tmp / "cameras.txt", calib)
        files.append("cameras.txt")
    if "basalt" in formats:
        from .io.basalt import write_basalt

        write_basalt(tmp / "basalt_calibration.json", calib)
        files.append("basalt_calibration.json")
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


def _csv_value(v):
    return "" if v is None else (repr(float(v)) if isinstance(v, float) else v)


def _csv_text(rows):
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=SEQUENCE_COLUMNS, lineterminator="\n")
    w.writeheader()
    for row in rows:
        w.writerow({k: _csv_value(v) for k, v in row.items()})
    return buf.getvalue()


def solve_sequence(folder, calibration, out_dir, *, step=1, features=None, robust=None, seed=0, jobs=1,
                   resume=False, overwrite=False, progress=None, scheduler=None, executor=None, options=None):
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
    seed, jobs, resume, overwrite, progress, executor
        As for :func:`calibrate_rig`.
    scheduler : str, optional
        A Dask scheduler, else ``STEREO_RO_SCHEDULER``, else the local pool.
    options : stereo_ro.stream.SequenceOptions, optional
        Beyond ``options.embed_max`` frame pairs (2000) the run streams
        (:func:`stereo_ro.stream.solve_sequence_stream`): rows written as pairs finish, the
        parent's memory flat, ``result.json`` and the report summarise instead of listing
        every pair.

    Returns
    -------
    dict
        The contents of ``result.json``: ``status`` (``ok`` when every pair is usable,
        else ``degenerate_pairs``), ``rows`` (the table), ``timings``, plus ``out_dir``.
        Each row's pose is frame ``b`` from frame ``a``: ``X_b = R @ X_a + t``, ``|t| = 1``.
    """
    from .pairing import sequence_frames

    from .stream import SequenceOptions, count_pairs, solve_sequence_stream

    opts = options or SequenceOptions()
    if count_pairs(folder, step) > opts.embed_max:
        from .stream import _frames

        # Bad input before a cluster is reached (the size from the first frame, as embedded).
        load_cameras(calibration, (image_size(_frames(folder, step)[0]), None), two_views=False)
        with _open_executor(executor, scheduler, None, jobs) as ex:
            return solve_sequence_stream(folder, calibration, out_dir, step=step, features=features, robust=robust,
                                         seed=seed, executor=ex, resume=resume, overwrite=overwrite,
                                         progress=progress, options=opts)
    t0 = time.perf_counter()
    pairs = sequence_frames(folder, step)
    # One moving camera: the left camera of a two-camera file, no warning; the size from the frames.
    cams = load_cameras(calibration, (image_size(pairs[0].left), None) if pairs else None, two_views=False)
    cam, source = cams.left, cams.source
    out = _check_out(out_dir, overwrite, resume, SEQUENCE_FILES)
    with OutputLock(out) as lock:  # a second run on this folder refuses at once
        out = _check_out(out, overwrite, resume, SEQUENCE_FILES)  # under the lock
        fp = run_fingerprint("sequence", pairs, (cam, cam), {"features": features or {}, "robust": robust or {},
                                                             "seed": seed, "step": step})
        check_resume_top(out, "stereo_ro.sequence_result", fp, resume, overwrite)
        created = not out.exists()
        out.mkdir(exist_ok=True)
        try:
            _start_over(out, overwrite, resume)
            with _open_executor(executor, scheduler, None, jobs) as ex:
                outcomes = run_pairs(pairs, (cam, cam), out, features=features, robust=robust, seed=seed,
                                     resume=resume, overwrite=overwrite, progress=progress, command="sequence",
                                     executor=ex)
                described = ex.describe()
            _all_failed(outcomes)
        except BaseException:
            remove_if_empty(out, created)
            raise
        rows = [_sequence_row(o) for o in outcomes]
        bad = [r for r in rows if r["status"] not in USABLE_STATUSES]
        warnings = [f"pair {r['pair']}: {r['status']}: {r['message']}" for r in bad]
        record = {"format": "stereo_ro.sequence_result", "version": 1,
                  "convention": "X_b = R @ X_a + t for frame a -> frame b (a before b), |t| = 1; q = (w, x, y, z)",
                  "folder": str(folder), "step": step, "intrinsics": source,
                  "status": "ok" if not bad else "degenerate_pairs", "ok": not bad,
                  "message": (f"{len(rows)} frame pairs, all usable" if not bad else
                              f"{len(bad)} of {len(rows)} frame pairs degenerate or failed (see sequence.csv)"),
                  "rows": rows, "warnings": warnings, "versions": versions(), "fingerprint": fp,
                  "executor": described}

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
        lock.check()  # still this run's folder
        _finish(out, SEQUENCE_FILES, write)
        result = plain(record)
        result["out_dir"] = str(out)
        return result

