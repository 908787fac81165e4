# Feature preset 'orb': the defaults of features.* when a rig config says preset: orb.
# Mirrors stereo_ro.config.PRESETS (tests/test_config.py checks that they agree).
features:
  detector: orb
  max_features: 5000
  ratio: 0.8
  mutual: true
  matcher: bf
