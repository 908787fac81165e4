"""stereo_ro: relative orientation of two cameras with Horn's unit-quaternion method.

Convention: ``X_right = R @ X_left + t`` (``cv2.stereoCalibrate``, ``cv2.recoverPose``);
quaternions ``(w, x, y, z)``; Horn's baseline ``b = -t / |t|``.
"""

from .errors import InputError
from .solver import Minimum, RelativeOrientation, relative_orientation

__version__ = "0.1.0"

__all__ = ["relative_orientation", "RelativeOrientation", "Minimum", "InputError", "__version__"]
