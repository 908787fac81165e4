# stereo_ro rig configuration (configs/README.md). Relative paths are relative to this file.
version: 1

rig:
  # Any file stereo_ro.io.read_calibration reads: OpenCV intrinsics.yml (M1 D1 M2 D2),
  # K1 D1 K2 D2, OpenCV single-camera output, ROS camera_info, Kalibr camchain, stereo_ro JSON.
  calibration: ../../shared/data/chessboard_rig/reference_calibration.yml
  image_size: [640, 512]      # only for OpenCV files that carry no size
  baseline_mm: 92.7           # optional: the metric length of T (else |T| = 1, T_units "unit")

images:
  left: images/left           # a folder or a glob
  right: images/right
  pairing: same_names         # same_names | subfolders | frame_number | suffix

features:
  preset: sift                # sift | orb | akaze (configs/presets/<name>.yaml); keys below override it
  max_features: 8000
  ratio: 0.8

robust:
  threshold_px: 3.0           # search threshold; the final inliers come from the estimated sigma
  confidence: 0.9999
  max_samples: 5000
  seed: 0

output:
  extrinsics: out/extrinsics.yml
  header: "1.0"               # "1.0": %YAML:1.0 (every OpenCV); "1.2": %YAML 1.2 (OpenCV 5)
  formats: [opencv, json]     # opencv, ros, kalibr, json
