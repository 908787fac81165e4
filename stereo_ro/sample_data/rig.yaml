# The sample rig (scripts/make_sample_data.py): `stereo-ro calibrate rig.yaml` or `stereo-ro demo`.
# Relative paths are relative to this file (configs/README.md has every key).
version: 1
rig:
  calibration: intrinsics.yml
  baseline_mm: 403.6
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
