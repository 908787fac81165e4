"""The math core never imports OpenCV, click or PyYAML (the brief's layering rule)."""

import ast
from pathlib import Path

import pytest

import stereo_ro

CORE = ["statuses", "quaternion", "horn", "solver", "minimal", "robust", "geometry", "scene", "bundle", "rig", "reduction", "pairing",
        "errors", "noise", "_noise_kernels", "_robust_kernels", "_horn_kernels", "_refine_kernels", "_jit", "urls"]
FORBIDDEN = {"cv2", "click", "yaml"}


def imported_modules(path):
    tree = ast.parse(Path(path).read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name.split(".")[0]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.module.split(".")[0]


@pytest.mark.parametrize("name", CORE)
def test_convention_math_core_imports_no_front_end(name):
    path = Path(stereo_ro.__file__).parent / f"{name}.py"
    assert path.is_file(), path
    bad = FORBIDDEN & set(imported_modules(path))
    assert not bad, f"stereo_ro/{name}.py imports {sorted(bad)}"


def test_the_check_sees_an_import():
    # The rule has teeth: camera.py (front end) does import cv2.
    assert "cv2" in set(imported_modules(Path(stereo_ro.__file__).parent / "camera.py"))


def test_the_command_line_starts_without_opencv_or_scipy():
    """``import stereo_ro.cli`` (what the ``stereo-ro`` script does before click runs) loads
    neither OpenCV nor SciPy: the package exports are imported on first use, so ``--help`` is
    quick and a Ctrl-C at start-up lands in click, which exits without a traceback."""
    import subprocess
    import sys

    code = "import sys, stereo_ro.cli; print(sorted(m for m in ('cv2', 'scipy') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_package_exports_resolve():
    import stereo_ro

    for name in stereo_ro.__all__:
        assert getattr(stereo_ro, name) is not None, name
    assert set(stereo_ro.__all__) <= set(dir(stereo_ro))
