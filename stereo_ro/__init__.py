"""stereo_ro: relative orientation of two cameras with Horn's unit-quaternion method.

Convention: ``X_right = R @ X_left + t`` (``cv2.stereoCalibrate``, ``cv2.recoverPose``);
quaternions ``(w, x, y, z)``; Horn's baseline ``b = -t / |t|``.

The math core (``quaternion``, ``horn``, ``solver``, ``minimal``, ``robust``, ``geometry``,
``scene``) is pure NumPy; ``camera``, ``features``, ``opencv_ref`` and ``render`` are the
OpenCV front end.
"""

import importlib

# Where each public name lives. They are imported on first use (PEP 562), so ``import
# stereo_ro.cli`` or a math-core module does not pay for OpenCV and SciPy it may not need:
# ``stereo-ro --help`` starts at once, and Ctrl-C at start-up meets click, not a half import.
_EXPORTS = {
    "Camera": "camera", "estimate_from_pixels": "camera",
    "InputError": "errors",
    "Matches": "features", "detect_and_match": "features", "load_matches": "features",
    "Comparison": "opencv_ref", "OpenCVPose": "opencv_ref", "compare": "opencv_ref",
    "opencv_relative_pose": "opencv_ref",
    "FivePairBatch": "minimal", "FivePairSolutions": "minimal", "essential_candidates": "minimal",
    "five_pair_solutions": "minimal",
    "RobustResult": "robust", "estimate_relative_orientation": "robust",
    "Minimum": "solver", "RelativeOrientation": "solver", "relative_orientation": "solver",
}


def __getattr__(name):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'stereo_ro' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value  # once imported, a plain attribute
    return value


def __dir__():
    return sorted(set(globals()) | set(_EXPORTS))


__version__ = "0.1.0"

__all__ = [
    "relative_orientation",
    "RelativeOrientation",
    "Minimum",
    "estimate_relative_orientation",
    "five_pair_solutions",
    "essential_candidates",
    "FivePairSolutions",
    "FivePairBatch",
    "RobustResult",
    "InputError",
    "Camera",
    "estimate_from_pixels",
    "Matches",
    "detect_and_match",
    "load_matches",
    "opencv_relative_pose",
    "compare",
    "OpenCVPose",
    "Comparison",
    "__version__",
]
