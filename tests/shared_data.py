"""Where the real data of ../shared lives, and skip markers for machines without it.

CI and the developers have ``../shared`` beside the repository; a user's machine may not,
and then the tests that need it skip cleanly. ``STEREO_RO_SHARED`` points elsewhere.
"""

import os
from pathlib import Path

import pytest

SHARED = Path(os.environ.get("STEREO_RO_SHARED", Path(__file__).resolve().parents[2] / "shared"))
CHESSBOARD = SHARED / "data" / "chessboard_rig"
KITTI = SHARED / "data" / "kitti_forward"

needs_chessboard = pytest.mark.skipif(not (CHESSBOARD / "corners.npz").is_file(),
                                      reason="shared chessboard_rig data not available")
needs_kitti = pytest.mark.skipif(not (KITTI / "pairs_gt.json").is_file(),
                                 reason="shared kitti_forward data not available")
