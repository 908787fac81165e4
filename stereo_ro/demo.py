"""The demos: the shipped sample image pair through the whole pipeline, and a synthetic scene.

Both are reported against their ground truth. The sample pair (``stereo_ro/sample_data``) is
rendered by ``scripts/make_sample_data.py`` with the project's own renderer.
"""

from __future__ import annotations

import numpy as np

import json
from importlib import resources
from pathlib import Path

from .geometry import direction_angle, rotation_angle
from .scene import make_scene
from .solver import relative_orientation


def synthetic_demo(kind="general", n=500, sigma_px=1.0, seed=0):
    """Solve a synthetic scene and describe the result against its truth.

    Parameters
    ----------
    kind : str
        A scene kind of :func:`stereo_ro.scene.make_scene`.
    n : int
        Ray pairs.
    sigma_px : float
        Pixel noise (standard deviation per coordinate).
    seed : int
        Seeds the scene and the solver's starts.

    Returns
    -------
    str
        A multi-line report.
    """
    scene = make_scene(kind, n=n, sigma_px=sigma_px, rng=seed)
    sigma = sigma_px if sigma_px > 0 else None
    ro = relative_orientation(
        scene.rays_left, scene.rays_right, sigma_left=sigma, sigma_right=sigma,
        ray_jacobian_left=scene.ray_jacobian_left, ray_jacobian_right=scene.ray_jacobian_right,
        rng=seed,
    )
    rot_err = np.rad2deg(rotation_angle(ro.R, scene.R_right_from_left))
    base_err = np.rad2deg(direction_angle(ro.t, scene.t_right_from_left))
    fmt = {"float_kind": lambda x: f"{x: .6f}"}
    in_front = int(np.sum((ro.depths > 0).all(axis=1)))
    lines = [
        f"scene: {kind}, {n} ray pairs, pixel noise {sigma_px} px, seed {seed}",
        "convention: X_right = R @ X_left + t, |t| = 1; q = (w, x, y, z)",
        "R (stereo_ro):", np.array2string(ro.R, formatter=fmt),
        "R (truth):", np.array2string(scene.R_right_from_left, formatter=fmt),
        f"t (stereo_ro): {np.array2string(ro.t, formatter=fmt)}",
        f"t (truth):     {np.array2string(scene.t_right_from_left, formatter=fmt)}",
        f"q (stereo_ro): {np.array2string(ro.q, formatter=fmt)}",
        f"rotation error:           {rot_err:.4f} deg (predicted 1-sigma {ro.rotation_sigma_deg:.4f} deg)",
        f"baseline direction error: {base_err:.4f} deg (predicted 1-sigma {ro.baseline_sigma_deg:.4f} deg)",
        f"Sampson RMS: {ro.rms_px:.3f} px; points in front of both cameras: {in_front} of {n}",
        f"starts: {ro.info['starts']}, distinct minima: {len(ro.minima)}, "
        f"time: {ro.info['timings']['total'] * 1e3:.1f} ms",
    ]
    return "\n".join(lines)


def sample_data_dir():
    """The folder of the shipped sample rig: ``rig.yaml``, ``intrinsics.yml``, ``left/``, ``right/``, ``truth.json``."""
    return Path(str(resources.files("stereo_ro") / "sample_data"))


def sample_demo(out_dir, *, seed=0, jobs=1):
    """Calibrate the shipped sample rig with :func:`stereo_ro.calibrate.calibrate_rig` and describe it.

    Parameters
    ----------
    out_dir : str or Path
        Where the results go (replaced if present).
    seed : int
        Seed of the robust search.
    jobs : int
        Worker processes.

    Returns
    -------
    dict
        The pooled ``result.json`` (:func:`describe_sample` turns it into text).
    """
    from .calibrate import calibrate_rig
    from .config import load_rig_config

    cfg = load_rig_config(sample_data_dir() / "rig.yaml")
    cfg.robust["rng"] = seed
    return calibrate_rig(cfg, out_dir, overwrite=True, jobs=jobs)


def describe_sample(record):
    """Each pair and the pooled pose of a :func:`sample_demo` run against the truth, as text."""
    data = sample_data_dir()
    truth = json.loads((data / "truth.json").read_text())
    R_true, t_true = np.asarray(truth["R"]), np.asarray(truth["t_m"])

    def errors(R, t):
        return (np.rad2deg(rotation_angle(np.asarray(R, float), R_true)),
                np.rad2deg(direction_angle(np.asarray(t, float), t_true)))

    lines = [f"sample rig: {data} ({len(record['pairs'])} rendered pairs; truth in truth.json)",
             "convention: X_right = R @ X_left + t; errors against the truth, in degrees"]
    for p in record["pairs"]:
        if p.get("R") is not None and p.get("t") is not None:
            er, eb = errors(p["R"], p["t"])
            lines.append(f"  pair {p['name']}: {p['status']}, {p['inliers']} inliers, rotation error {er:.4f} deg "
                         f"(1-sigma {p['rotation_sigma_deg']:.4f}), baseline {eb:.4f} deg "
                         f"(1-sigma {p['baseline_sigma_deg']:.4f})")
        else:
            lines.append(f"  pair {p['name']}: {p['status']}: {p['message']}")
    lines.append(f"pooled: {record['status']}: {record['message']}")
    if record.get("R") is not None:
        er, eb = errors(record["R"], record["t"])
        lines += [f"  rotation error:           {er:.4f} deg (predicted 1-sigma {record['rotation_sigma_deg']:.4f} deg)",
                  f"  baseline direction error: {eb:.4f} deg (predicted 1-sigma {record['baseline_sigma_deg']:.4f} deg)",
                  f"  T = {np.round(np.asarray(record['t']) * truth['baseline_mm'], 2).tolist()} mm "
                  f"(|T| from rig.yaml's baseline_mm)"]
    cv = record.get("opencv") or {}
    if cv.get("ok"):
        lines.append(f"OpenCV ({cv.get('method', 'USAC_MAGSAC')}, pooled matches) differs by "
                     f"{cv['rotation_angle_deg']:.4f} deg (rotation) and {cv['baseline_angle_deg']:.4f} deg (baseline)")
    elif cv:
        lines.append(f"OpenCV: {cv.get('error', 'no result')}")
    lines.append(f"wrote {', '.join(record['files'])} in {record['out_dir']} (open report.html; pairs/ per pair)")
    return "\n".join(lines)
