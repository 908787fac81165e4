"""Render the sample image pair that ships with stereo_ro (``stereo_ro/sample_data/``).

The project makes its own sample data: a textured room seen by two different distorted
cameras (``stereo_ro.render.render_scene``), saved as PNG with the cameras' intrinsics
(``intrinsics.yml``, OpenCV stereo_calib keys) and the true relative pose (``truth.json``,
``X_right = R @ X_left + t``, metres). Deterministic: re-running it rewrites the same files.

    python scripts/make_sample_data.py [--seed 2] [--out stereo_ro/sample_data]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np

from stereo_ro.io import write_intrinsics
from stereo_ro.render import render_scene


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=2)
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "stereo_ro" / "sample_data")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    scene = render_scene(seed=args.seed)
    left, right = scene.images
    cv2.imwrite(str(args.out / "left.png"), left)
    cv2.imwrite(str(args.out / "right.png"), right)
    cam_l, cam_r = scene.cameras
    write_intrinsics(args.out / "intrinsics.yml", cam_l, cam_r)
    R, t = scene.relative_pose(0, 1)
    truth = {"convention": "X_right = R @ X_left + t", "R": np.asarray(R).tolist(),
             "t_m": np.asarray(t).ravel().tolist(), "seed": args.seed}
    (args.out / "truth.json").write_text(json.dumps(truth, indent=2) + "\n")
    print(f"wrote {args.out}: left.png, right.png, intrinsics.yml, truth.json")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
