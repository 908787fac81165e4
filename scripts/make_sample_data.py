"""Render the sample rig that ships with stereo_ro (``stereo_ro/sample_data/``).

The project makes its own sample data: a textured room (``stereo_ro.render.box_room``) seen
by a rig of two different distorted cameras (``stereo_ro.render.default_cameras``) at three
placements, saved as

- ``left/pair_NN.png``, ``right/pair_NN.png``: the image pairs (8-bit grey PNG);
- ``intrinsics.yml``: both cameras (OpenCV stereo_calib keys ``M1 D1 M2 D2``);
- ``rig.yaml``: the rig configuration ``stereo-ro calibrate`` runs (``stereo-ro demo``);
- ``truth.json``: the rig's true pose, ``X_right = R @ X_left + t`` (metres), and its length.

Deterministic: re-running it rewrites the same files.

    python scripts/make_sample_data.py [--seed 2] [--out stereo_ro/sample_data]
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

import cv2
import numpy as np

from stereo_ro.io import write_intrinsics
from stereo_ro.render import box_room, default_cameras, look_at, render_views, rig_poses

# Where the left camera stands and what it looks at, per placement (m, room coordinates).
PLACEMENTS = [((0.0, 0.0, 0.0), (0.0, 0.1, 5.0)),
              ((-0.9, 0.25, 0.4), (0.6, 0.0, 6.0)),
              ((0.8, -0.3, -0.6), (-0.7, 0.3, 4.5))]

RIG_YAML = """\
# The sample rig (scripts/make_sample_data.py): `stereo-ro calibrate rig.yaml` or `stereo-ro demo`.
# Relative paths are relative to this file (configs/README.md has every key).
version: 1
rig:
  calibration: intrinsics.yml
  baseline_mm: {baseline_mm:.1f}
images:
  left: left
  right: right
  pairing: same_names
features:
  preset: sift
robust:
  seed: 0
output:
  formats: [opencv, json]
"""


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=2)
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "stereo_ro" / "sample_data")
    args = parser.parse_args(argv)
    out = args.out
    for sub in ("left", "right"):
        shutil.rmtree(out / sub, ignore_errors=True)
        (out / sub).mkdir(parents=True)
    for stale in ("left.png", "right.png"):  # the single pair of earlier versions
        (out / stale).unlink(missing_ok=True)
    (cam_l, cam_r), (pose_l, pose_r) = default_cameras()
    R = pose_r[0] @ pose_l[0].T
    t = pose_r[1] - R @ pose_l[1]
    poses = rig_poses([look_at(c, target) for c, target in PLACEMENTS], R, t)
    scene = render_views(box_room(args.seed), [cam_l, cam_r] * len(PLACEMENTS), poses, seed=args.seed)
    for k in range(len(PLACEMENTS)):
        name = f"pair_{k + 1:02d}.png"
        cv2.imwrite(str(out / "left" / name), scene.views[2 * k].image)
        cv2.imwrite(str(out / "right" / name), scene.views[2 * k + 1].image)
    write_intrinsics(out / "intrinsics.yml", cam_l, cam_r)
    baseline_mm = float(np.linalg.norm(t) * 1000.0)
    (out / "rig.yaml").write_text(RIG_YAML.format(baseline_mm=baseline_mm))
    truth = {"convention": "X_right = R @ X_left + t", "R": R.tolist(), "t_m": t.tolist(),
             "baseline_mm": baseline_mm, "seed": args.seed, "pairs": len(PLACEMENTS),
             "left_poses": {"convention": "X_left = R @ X_world + t (m), per pair: the left camera is one camera "
                                          "moving, so left/ is also a sequence",
                            "R": [poses[2 * k][0].tolist() for k in range(len(PLACEMENTS))],
                            "t_m": [poses[2 * k][1].tolist() for k in range(len(PLACEMENTS))]}}
    (out / "truth.json").write_text(json.dumps(truth, indent=2) + "\n")
    print(f"wrote {out}: {len(PLACEMENTS)} pairs in left/ and right/, intrinsics.yml, rig.yaml, truth.json")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
