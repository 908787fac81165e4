"""The synthetic demo: a seeded scene with ground truth, solved and reported against the truth.

Until image pairs can be calibrated from the command line (``stereo-ro calibrate``), this is the
main job on data the project makes itself.
"""

from __future__ import annotations

import numpy as np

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
