"""stereo_ro: relative orientation of two cameras with Horn's unit-quaternion method.

Convention: ``X_right = R @ X_left + t`` (``cv2.stereoCalibrate``, ``cv2.recoverPose``);
quaternions ``(w, x, y, z)``; Horn's baseline ``b = -t / |t|``.

The math core (``quaternion``, ``horn``, ``solver``, ``minimal``, ``robust``, ``geometry``,
``scene``) is pure NumPy; ``camera``, ``features``, ``opencv_ref`` and ``render`` are the
OpenCV front end.
"""

from .camera import Camera, estimate_from_pixels
from .errors import InputError
from .features import Matches, detect_and_match, load_matches
from .opencv_ref import Comparison, OpenCVPose, compare, opencv_relative_pose
from .minimal import FivePairBatch, FivePairSolutions, essential_candidates, five_pair_solutions
from .robust import RobustResult, estimate_relative_orientation
from .solver import Minimum, RelativeOrientation, relative_orientation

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
