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
    """The folder of the shipped sample pair: ``left.png``, ``right.png``, ``intrinsics.yml``, ``truth.json``."""
    return Path(str(resources.files("stereo_ro") / "sample_data"))


def sample_demo(out_dir, *, seed=0):
    """Calibrate the shipped sample pair with :func:`stereo_ro.pipeline.solve_pair` and describe it.

    Parameters
    ----------
    out_dir : str or Path
        Where ``extrinsics.yml`` and ``result.json`` go (replaced if present).
    seed : int

    Returns
    -------
    str
        A multi-line report: status, pose against the truth, OpenCV's pose, the files written.
    """
    from .pipeline import solve_pair

    data = sample_data_dir()
    truth = json.loads((data / "truth.json").read_text())
    record = solve_pair(data / "left.png", data / "right.png", data / "intrinsics.yml", out_dir=out_dir,
                        rng=seed, overwrite=True)
    lines = [f"sample pair: {data} (rendered; truth in truth.json)",
             f"status: {record['status']}: {record['message']}"]
    if record.get("t") is not None:
        R, t = np.asarray(record["R"]), np.asarray(record["t"])
        R_true, t_true = np.asarray(truth["R"]), np.asarray(truth["t_m"])
        lines += [
            f"rotation error:           {np.rad2deg(rotation_angle(R, R_true)):.4f} deg "
            f"(predicted 1-sigma {record['rotation_sigma_deg']:.4f} deg)",
            f"baseline direction error: {np.rad2deg(direction_angle(t, t_true)):.4f} deg "
            f"(predicted 1-sigma {record['baseline_sigma_deg']:.4f} deg)",
            f"inliers: {record['inliers']}, noise {record['sigma_px']:.3f} px, Sampson RMS {record['rms_px']:.3f} px",
        ]
    cv = record.get("opencv") or {}
    if cv.get("ok"):
        lines.append(f"OpenCV ({cv.get('method', 'USAC_MAGSAC')}) differs by {cv['rotation_angle_deg']:.4f} deg "
                     f"(rotation) and {cv['baseline_angle_deg']:.4f} deg (baseline)")
    elif cv:
        lines.append(f"OpenCV: {cv.get('error', 'no result')}")
    lines.append(f"wrote {', '.join(record['files'])} in {record['out_dir']}")
    return "\n".join(lines)
