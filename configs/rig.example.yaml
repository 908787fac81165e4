# stereo_ro rig configuration (configs/README.md has every key). Relative paths are relative
# to this file. This one calibrates the chessboard rig of ../shared/data (25 pairs):
#     stereo-ro calibrate configs/rig.example.yaml --out chessboard_calib --jobs 2
# A self-contained example that ships with the package: stereo_ro/sample_data/rig.yaml
# (what `stereo-ro demo` runs).
version: 1

rig:
  # Any file stereo_ro.io.read_calibration reads: OpenCV intrinsics.yml (M1 D1 M2 D2),
  # K1 D1 K2 D2, OpenCV single-camera output, ROS camera_info, Kalibr camchain, stereo_ro JSON.
  calibration: ../../shared/data/chessboard_rig/reference_calibration.yml
  image_size: [640, 512]      # only for OpenCV files that carry no size
  baseline_mm: 92.7           # optional: the metric length of T (else |T| = 1, T_units "unit")

images:
  left: ../../shared/data/chessboard_rig/images/left*.jpg     # a folder or a glob
  right: ../../shared/data/chessboard_rig/images/right*.jpg
  pairing: frame_number       # auto | same_names | subfolders | frame_number | suffix

features:
  # The board's inner corners, matched by index: target-free calibration works on any
  # texture (preset: sift), but this board's repetitive squares give SIFT ~38 % inliers.
  detector: chessboard
  pattern_size: [9, 6]        # inner corners (columns, rows)

robust:
  threshold_px: 3.0           # search threshold; the final inliers come from the estimated sigma
  confidence: 0.9999
  max_samples: 5000
  seed: 0

solver:                       # the pooled solve over every pair's inliers
  starts: 16
  weighting: exact

output:
  extrinsics: chessboard_calib/extrinsics.yml   # also sets the default output folder
  header: "1.0"               # "1.0": %YAML:1.0 (every OpenCV); "1.2": %YAML 1.2 (OpenCV 5)
  formats: [opencv, json]     # opencv, ros, kalibr, json, orbslam3, mrcal, colmap, basalt
