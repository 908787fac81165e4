"""Many rigs at once: every rig of a fleet calibrated on one executor, one folder each, one summary.

:func:`calibrate_fleet` runs :func:`stereo_ro.calibrate.calibrate_rig` for every rig
configuration (given as files, or listed in a fleet file: :func:`load_fleet`) on one executor
(the local pool, or one Dask cluster shared by all rigs), into ``<out>/<rig>/``, and writes
``<out>/fleet.csv`` and ``<out>/fleet.json``: one row per rig with its status, its pose and its
drift against the rig's previous calibration (:func:`drift`).

A rig whose configuration or inputs are bad is that rig's row (``input_error``), not the end
of the fleet; a run cut short by its environment (a cluster lost) ends the fleet (``--resume``
completes it). The exit status is the worst rig's: the largest of 0 (ok), 2 (bad input) and
3 (a failed estimate).

Fleet file::

    version: 1
    fleet:
      - rigs/car01.yaml                                  # a rig configuration
      - {config: rigs/car02.yaml, previous: prev/car02/extrinsics.yml}

Relative paths are relative to the fleet file. ``previous`` (per rig), else ``--previous``
(a file for one rig, or a folder holding ``<rig>/extrinsics.yml`` such as an earlier fleet
run's ``--out``) names the previous calibration: any extrinsics file
:func:`stereo_ro.io.read_extrinsics` reads; its ``covariance`` (stereo_ro's files) gives the
drift's significance.
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path

import numpy as np

from .errors import ExitCode, InputError

__all__ = ["load_fleet", "calibrate_fleet", "drift", "is_fleet_file", "FLEET_COLUMNS"]

FLEET_COLUMNS = ("rig", "status", "exit", "pairs_used", "pairs", "rotation_deg", "drift_rotation_deg",
                 "drift_baseline_deg", "drift_chi2", "drift_p_value", "previous", "message", "folder")


def _exit_of(status):
    if status in ("ok", "near_planar"):
        return int(ExitCode.OK)
    if status == "input_error":
        return int(ExitCode.BAD_INPUT)
    return int(ExitCode.ESTIMATE_FAILED)


def load_fleet(path):
    """``[(config path, previous path or None)]`` of a fleet file.

    Raises
    ------
    InputError
        One line naming the file: not YAML, not ``version: 1`` with a ``fleet`` list, an entry
        that is neither a path nor ``{config, previous}``, a repeated rig name.
    """
    import yaml

    from .io._common import read_text

    p = Path(path)
    text = read_text(p)
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        raise InputError(f"{p}:{mark.line + 1 if mark else 1}: malformed YAML") from None
    if not isinstance(data, dict) or data.get("version") != 1 or not isinstance(data.get("fleet"), list) \
            or set(data) != {"version", "fleet"}:
        raise InputError(f"{p}: expected a fleet file: version: 1 and fleet: [rig configurations]")
    base = p.resolve().parent
    rigs = []
    for i, entry in enumerate(data["fleet"]):
        if isinstance(entry, str) and entry.strip():
            rigs.append((base / entry, None))
        elif isinstance(entry, dict) and set(entry) <= {"config", "previous"} and isinstance(entry.get("config"), str):
            prev = entry.get("previous")
            if prev is not None and not isinstance(prev, str):
                raise InputError(f"{p}: fleet[{i}].previous: expected a path")
            rigs.append((base / entry["config"], base / prev if prev else None))
        else:
            raise InputError(f"{p}: fleet[{i}]: expected a configuration path or {{config: PATH, previous: PATH}}")
    if not rigs:
        raise InputError(f"{p}: fleet: no rigs listed")
    return rigs


def is_fleet_file(path):
    """Whether ``path`` is a fleet file (a YAML mapping with a ``fleet`` key) rather than a rig config."""
    import yaml

    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        return False
    try:
        root = yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.YAMLError:
        return False
    return isinstance(root, yaml.MappingNode) and any(
        isinstance(k, yaml.ScalarNode) and k.value == "fleet" for k, _ in root.value)


def _rig_names(configs):
    """Folder names of the rigs: the configuration's stem, with its folder's name where stems repeat."""
    stems = [Path(c).stem for c in configs]
    names = [s if stems.count(s) == 1 else f"{Path(c).parent.name}_{s}" for c, s in zip(configs, stems)]
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise InputError(f"{configs[names.index(dup[0])]}: two rigs would share the output folder {dup[0]}")
    return names


def _previous_path(previous, name, several):
    if previous is None:
        return None
    p = Path(previous)
    if p.is_dir():
        for candidate in (p / name / "extrinsics.yml", p / name / "extrinsics.yaml", p / f"{name}.yml"):
            if candidate.is_file():
                return candidate
        return None
    if several:
        raise InputError(f"{p}: --previous with several rigs must be a folder holding <rig>/extrinsics.yml")
    return p


def drift(R, t, covariance, previous):
    """The pose's change against a previous calibration, and its significance.

    Parameters
    ----------
    R, t : ndarray
        The new pose (``X_right = R @ X_left + t``).
    covariance : (5, 5) ndarray or None
        Of the new pose's ``(omega, beta)`` (:class:`stereo_ro.RelativeOrientation`).
    previous : stereo_ro.io.Extrinsics

    Returns
    -------
    dict
        ``rotation_deg`` (the angle of ``R R_prev^T``), ``baseline_deg`` (between the baseline
        directions), and when the previous file carries a covariance: ``chi2`` (5 dof, of
        ``delta = (log(R R_prev^T), beta)`` under the sum of both covariances, the previous one
        carried into the new pose's tangent basis) and ``p_value``; else both None.
    """
    from scipy.special import gammaincc

    from .geometry import direction_angle, log_so3, rotation_angle, tangent_basis

    R = np.asarray(R, float)
    t = np.asarray(t, float) / np.linalg.norm(t)
    R0 = np.asarray(previous.R, float)
    t0 = np.asarray(previous.T, float).ravel()
    t0 = t0 / np.linalg.norm(t0)
    out = {"rotation_deg": float(np.rad2deg(rotation_angle(R, R0))),
           "baseline_deg": float(np.rad2deg(direction_angle(t, t0))), "chi2": None, "p_value": None}
    cov0 = previous.fields.get("covariance")
    if cov0 is None or covariance is None:
        return out
    cov0 = np.asarray(cov0, float).reshape(5, 5)
    omega = log_so3(R @ R0.T)  # R = exp([omega]x) R0 (right-camera frame)
    b, b0 = -t, -t0
    B, B0 = tangent_basis(b), tangent_basis(b0)
    # beta: b0 seen from b, in b's tangent basis (the log map of the sphere)
    c = float(b @ b0)
    v = b0 - c * b
    # The angle from its sine and cosine: arccos is ill-conditioned where the directions agree.
    angle = math.atan2(float(np.linalg.norm(np.cross(b, b0))), c)
    norm_v = float(np.linalg.norm(v))
    beta = B.T @ (v / norm_v * angle) if norm_v > 0.0 else np.zeros(2)
    delta = np.r_[omega, -beta]  # the new pose's offset from the previous one
    T = np.eye(5)
    T[3:, 3:] = B.T @ B0
    C = np.asarray(covariance, float) + T @ cov0 @ T.T
    try:
        chi2 = float(delta @ np.linalg.solve(C, delta))
    except np.linalg.LinAlgError:
        return out
    out["chi2"] = chi2
    out["p_value"] = float(gammaincc(2.5, chi2 / 2.0))
    return out


def _row(name, folder, record, previous_path, error=None):
    from .geometry import rotation_angle

    row = dict.fromkeys(FLEET_COLUMNS)
    row.update(rig=name, folder=str(folder), previous=None if previous_path is None else str(previous_path))
    if error is not None:
        row.update(status="input_error", exit=int(ExitCode.BAD_INPUT), message=error)
        return row
    row.update(status=record["status"], exit=_exit_of(record["status"]), message=record["message"],
               pairs=len(record.get("pairs") or []), pairs_used=len(record.get("pairs_used") or []))
    if record.get("R") is not None:
        R = np.asarray(record["R"], float)
        row["rotation_deg"] = float(np.rad2deg(rotation_angle(R, np.eye(3))))
        if previous_path is not None:
            from .io import read_extrinsics

            try:
                prev = read_extrinsics(previous_path)
            except InputError as exc:
                row["message"] = f"{record['message']}; previous calibration unreadable: {exc}"
                return row
            d = drift(R, record["t"], record.get("covariance"), prev)
            row.update(drift_rotation_deg=d["rotation_deg"], drift_baseline_deg=d["baseline_deg"],
                       drift_chi2=d["chi2"], drift_p_value=d["p_value"])
    return row


def calibrate_fleet(configs, out_dir, *, previous=None, jobs=1, scheduler=None, resume=False, overwrite=False,
                    progress=None, executor=None):
    """Calibrate every rig of ``configs`` into ``out_dir/<rig>/`` on one executor; the summary table.

    Parameters
    ----------
    configs : sequence of path or (path, previous path)
        Rig configurations (a fleet file's entries: :func:`load_fleet`).
    out_dir : path
    previous : path, optional
        A previous calibration (one rig) or a folder of them (``<rig>/extrinsics.yml``), for
        the rigs that name none themselves.
    jobs, scheduler, resume, overwrite, progress, executor
        As :func:`stereo_ro.calibrate.calibrate_rig` (``scheduler``: the command line's; a
        rig configuration's ``run.scheduler`` is not used, the fleet shares one executor).

    Returns
    -------
    dict
        ``fleet.json``'s contents: ``status`` (``ok``, or the worst rig's), ``exit`` (the
        worst rig's exit status), ``rows``, ``executor``, plus ``out_dir``.
    """
    from .calibrate import _open_executor, _write_json, calibrate_rig
    from .pipeline import versions

    entries = [(Path(c), None) if not isinstance(c, tuple) else (Path(c[0]), c[1]) for c in configs]
    if not entries:
        raise InputError("calibrate: no rig configurations")
    names = _rig_names([c for c, _ in entries])
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{out}: cannot create the folder ({exc.strerror or exc})") from None
    rows = []
    with _open_executor(executor, scheduler, None, jobs) as ex:
        for (config, own_previous), name in zip(entries, names):
            folder = out / name
            prev = own_previous if own_previous is not None else _previous_path(previous, name, len(entries) > 1)
            try:
                record = calibrate_rig(config, folder, resume=resume, overwrite=overwrite, progress=progress,
                                       executor=ex)
                rows.append(_row(name, folder, record, prev))
            except InputError as exc:
                rows.append(_row(name, folder, None, prev, error=" ".join(str(exc).split())))
        described = ex.describe()
    worst = max(rows, key=lambda r: r["exit"])
    status = "ok" if worst["exit"] == 0 else worst["status"]
    record = {"format": "stereo_ro.fleet_result", "version": 1, "status": status, "exit": worst["exit"],
              "ok": worst["exit"] == 0,
              "message": f"{sum(r['exit'] == 0 for r in rows)} of {len(rows)} rigs calibrated"
                         + ("" if worst["exit"] == 0 else f"; worst: {worst['rig']} ({worst['status']})"),
              "columns": list(FLEET_COLUMNS), "rows": rows, "executor": described, "versions": versions()}
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=FLEET_COLUMNS, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if v is None else (repr(float(v)) if isinstance(v, float) else v)) for k, v in r.items()})
    _write_atomically(out / "fleet.csv", buf.getvalue())
    tmp = out / ".fleet.json.tmp"
    _write_json(tmp, record)
    tmp.replace(out / "fleet.json")
    record["out_dir"] = str(out)
    return record


def _write_atomically(path, text):
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)


def summary_lines(record):
    """The summary table for the terminal."""
    lines = [f"{'rig':20s} {'status':14s} {'pairs':>9s} {'drift rot':>10s} {'drift base':>10s} {'p':>8s}  message"]

    def f(v, fmt):
        return "-" if v is None else format(v, fmt)

    for r in record["rows"]:
        pairs = "-" if r["pairs"] is None else f"{r['pairs_used']}/{r['pairs']}"
        lines.append(f"{r['rig'][:20]:20s} {r['status'][:14]:14s} {pairs:>9s} {f(r['drift_rotation_deg'], '.4f'):>10s} "
                     f"{f(r['drift_baseline_deg'], '.4f'):>10s} {f(r['drift_p_value'], '.3g'):>8s}  "
                     f"{(r['message'] or '')[:90]}")
    lines.append(f"fleet: {record['message']} (drift in degrees against each rig's previous calibration; "
                 f"written: fleet.csv, fleet.json in {record['out_dir']})")
    return lines
