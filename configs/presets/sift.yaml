# Feature preset 'sift': the defaults of features.* when a rig config says preset: sift.
# Mirrors stereo_ro.config.PRESETS (tests/test_config.py checks that they agree).
features:
  detector: sift
  max_features: 8000
  ratio: 0.8
  mutual: true
  matcher: flann
