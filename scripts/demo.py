"""Demo: build a seeded synthetic stereo scene, solve it with Horn's method, print it against the truth.

Until the command line exists (issue 7) this is the main job on shipped, self-made data.

    python scripts/demo.py [--kind general] [--n 500] [--sigma-px 1.0] [--seed 0]
"""

from __future__ import annotations

import argparse

import numpy as np

from stereo_ro import relative_orientation
from stereo_ro.geometry import direction_angle, rotation_angle
from stereo_ro.scene import SCENE_KINDS, make_scene


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kind", choices=SCENE_KINDS, default="general")
    parser.add_argument("--n", type=int, default=500, help="number of ray pairs")
    parser.add_argument("--sigma-px", type=float, default=1.0, help="pixel noise, px")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    scene = make_scene(args.kind, n=args.n, sigma_px=args.sigma_px, rng=args.seed)
    ro = relative_orientation(
        scene.rays_left, scene.rays_right,
        sigma_left=args.sigma_px or None, sigma_right=args.sigma_px or None,
        ray_jacobian_left=scene.ray_jacobian_left, ray_jacobian_right=scene.ray_jacobian_right,
        rng=args.seed,
    )
    rot_err = np.rad2deg(rotation_angle(ro.R, scene.R_right_from_left))
    base_err = np.rad2deg(direction_angle(ro.t, scene.t_right_from_left))
    np.set_printoptions(precision=6, suppress=True)
    print(f"scene: {args.kind}, {args.n} ray pairs, noise {args.sigma_px} px, seed {args.seed}")
    print("convention: X_right = R @ X_left + t, |t| = 1")
    print(f"R (stereo_ro):\n{ro.R}\nR (truth):\n{scene.R_right_from_left}")
    print(f"t (stereo_ro): {ro.t}\nt (truth):     {scene.t_right_from_left}")
    print(f"q (w, x, y, z): {ro.q}")
    print(f"rotation error: {rot_err:.4f} deg (1-sigma {ro.rotation_sigma_deg:.4f} deg)")
    print(f"baseline direction error: {base_err:.4f} deg (1-sigma {ro.baseline_sigma_deg:.4f} deg)")
    print(f"Sampson RMS: {ro.rms_px:.3f} px; points in front of both cameras: "
          f"{int(np.sum((ro.depths > 0).all(axis=1)))} of {args.n}")
    print(f"starts: {ro.info['starts']}, distinct minima: {len(ro.minima)}, "
          f"time: {ro.info['timings']['total'] * 1e3:.1f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
