"""Rig configuration files: the example and presets load, and every mistake is one line naming file, line and key."""

import re
from pathlib import Path

import pytest
import yaml

from stereo_ro import InputError
from stereo_ro.config import PRESETS, SCHEMA, load_rig_config
from stereo_ro.features import available_detectors

CONFIGS = Path(__file__).resolve().parents[1] / "configs"

GOOD = """version: 1
rig:
  calibration: calib/intrinsics.yml
  image_size: [640, 512]
features:
  preset: orb
  ratio: 0.7
robust:
  seed: 3
output:
  extrinsics: out/extrinsics.yml
  header: "1.2"
"""


def _write(tmp_path, text):
    path = tmp_path / "rig.yaml"
    path.write_text(text)
    return path


def test_example_loads():
    c = load_rig_config(CONFIGS / "rig.example.yaml")
    assert c.calibration.name == "reference_calibration.yml" and c.image_size == (640, 512)
    assert c.baseline_mm == 92.7 and c.features == {"detector": "chessboard", "pattern_size": (9, 6)}
    assert c.images["pairing"] == "frame_number" and c.images["left"].endswith("left*.jpg")
    assert c.output["header"] == "1.0" and c.output["formats"] == ["opencv", "json"]
    assert c.robust["rng"] == 0


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_preset_files_mirror_the_presets(name):
    data = yaml.safe_load((CONFIGS / "presets" / f"{name}.yaml").read_text())
    assert data == {"features": PRESETS[name]}
    for key, value in PRESETS[name].items():
        assert SCHEMA["features"][key][0](value) is None
    assert PRESETS[name]["detector"] in available_detectors()


def test_good_config_with_overrides(tmp_path):
    c = load_rig_config(_write(tmp_path, GOOD))
    assert c.calibration == tmp_path.resolve() / "calib" / "intrinsics.yml"
    assert c.features == dict(PRESETS["orb"], ratio=0.7)
    assert c.robust == {"rng": 3}
    assert c.output["extrinsics"] == tmp_path.resolve() / "out" / "extrinsics.yml"
    assert c.output["header"] == "1.2" and c.baseline_mm is None


@pytest.mark.parametrize("old, new, line, pattern", [
    ("  ratio: 0.7", "  ratio: 1.5", 7, r"features\.ratio: expected a number in \(0\.0, 1\.0\], got 1\.5"),
    ("  ratio: 0.7", "  ratoi: 0.7", 7, r"features\.ratoi: unknown key \(did you mean 'ratio'\?\)"),
    ("robust:", "robusst:", 8, r"robusst: unknown key \(did you mean 'robust'\?\)"),
    ("  header: \"1.2\"", "  header: 1.2", 12, r"output\.header: expected one of '1\.0', '1\.2', got 1\.2"),
    ("  image_size: [640, 512]", "  image_size: [640]", 4, r"rig\.image_size: expected \[width, height\]"),
    ("  calibration: calib/intrinsics.yml\n", "", 2, r"rig\.calibration: required key missing"),
    ("version: 1", "version: 2", 1, r"version: expected 1, got 2"),
    ("  seed: 3", "  seed: 3\n  seed: 4", 10, r"robust\.seed: repeated key \(first on line 9\)"),
    ("  preset: orb", "  preset: surf3", 6, r"features\.preset: expected one of"),
    ("  preset: orb", "  detector: nosuch", 6, r"features\.detector: expected a detector of this OpenCV"),
    ("  seed: 3", "  seed: three", 9, r"robust\.seed: expected an integer, got 'three'"),
    ("  seed: 3", "  seed: 3\n  noise_components: true", 10,
     r"robust\.noise_components: expected 'auto', 1 or 2, got True"),
    ("  seed: 3", "  seed: 3\n  noise_components: 3", 10, r"robust\.noise_components: expected 'auto', 1 or 2, got 3"),
    ("  extrinsics: out/extrinsics.yml", "  extrinsics: out/extrinsics.txt", 11, r"expected a \.yml or \.yaml path"),
    ("output:\n  extrinsics: out/extrinsics.yml\n  header: \"1.2\"\n", "output: [1]\n", 10,
     r"output: expected a mapping"),
    ("  ratio: 0.7", "  ratio: [0.7", 8, r"malformed YAML"),
])
def test_errors_name_file_line_and_key(tmp_path, old, new, line, pattern):
    assert old in GOOD
    path = _write(tmp_path, GOOD.replace(old, new))
    with pytest.raises(InputError) as info:
        load_rig_config(path)
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith(f"{path}:{line}: "), msg
    assert re.search(pattern, msg), msg


def test_missing_empty_and_not_a_mapping(tmp_path):
    with pytest.raises(InputError, match="file not found"):
        load_rig_config(tmp_path / "none.yaml")
    with pytest.raises(InputError, match=r"rig\.yaml: file is empty"):
        load_rig_config(_write(tmp_path, ""))
    with pytest.raises(InputError, match=r"rig\.yaml:1: file is empty"):
        load_rig_config(_write(tmp_path, "# only a comment\n"))
    with pytest.raises(InputError, match=r"rig\.yaml:1: expected a mapping of sections"):
        load_rig_config(_write(tmp_path, "- a\n- b\n"))
    with pytest.raises(InputError, match=r"rig\.yaml:1: rig: required section missing"):
        load_rig_config(_write(tmp_path, "version: 1\n"))
    with pytest.raises(InputError, match=r"rig\.yaml:1: version: required key missing"):
        load_rig_config(_write(tmp_path, "rig:\n  calibration: a.yml\n"))
    # No arbitrary objects: a Python tag is refused by the safe loader.
    with pytest.raises(InputError, match=r"rig\.yaml:3: rig\.calibration: could not determine a constructor"):
        load_rig_config(_write(tmp_path, "version: 1\nrig:\n  calibration: !!python/object/apply:os.getcwd []\n"))


def test_inline_cameras_and_images(tmp_path):
    path = _write(tmp_path, """version: 1
rig:
  left:  {K: [[800, 0, 320], [0, 800, 240], [0, 0, 1]], dist: [0.1, -0.05, 0, 0, 0], size: [640, 480]}
  right: {K: [[810, 0, 330], [0, 810, 250], [0, 0, 1]], size: [800, 600], model: pinhole}
images: {left: pairs/left, right: pairs/right, pairing: same_names}
""")
    cfg = load_rig_config(path)
    assert cfg.calibration is None
    cal = cfg.load_calibration()
    assert cal.left.size == (640, 480) and cal.right.size == (800, 600)
    assert cal.left.K[0, 0] == 800 and cal.right.K[0, 2] == 330
    assert cfg.images["pairing"] == "same_names"
    assert cfg.images["left"] == str(tmp_path.resolve() / "pairs/left")


@pytest.mark.parametrize("rig, line, pattern", [
    ("rig:\n  left: {K: [[800, 0, 320], [0, 800, 240], [0, 0, 1]], size: [640, 480]}\n", 2,
     r"rig\.calibration: required key missing"),
    ("rig:\n  left: {K: [[0, 0, 320], [0, 800, 240], [0, 0, 1]], size: [640, 480]}\n"
     "  right: {K: [[800, 0, 320], [0, 800, 240], [0, 0, 1]], size: [640, 480]}\n", 3, r"rig\.left: .*"),
    ("rig:\n  calibration: c.yml\n  left: {K: [[800, 0, 320], [0, 800, 240], [0, 0, 1]], size: [640, 480]}\n"
     "  right: {K: [[800, 0, 320], [0, 800, 240], [0, 0, 1]], size: [640, 480]}\n", 2, r"not both"),
])
def test_inline_camera_errors(tmp_path, rig, line, pattern):
    path = _write(tmp_path, "version: 1\n" + rig)
    with pytest.raises(InputError, match=rf"rig\.yaml:{line}: .*{pattern}"):
        load_rig_config(path)


def test_images_pairing_is_validated(tmp_path):
    path = _write(tmp_path, "version: 1\nrig: {calibration: c.yml}\nimages: {left: l, pairing: zip}\n")
    with pytest.raises(InputError, match=r"rig\.yaml:3: images\.pairing: expected one of"):
        load_rig_config(path)


def test_solver_section(tmp_path):
    path = _write(tmp_path, "version: 1\nrig: {calibration: c.yml}\nsolver: {starts: 24, weighting: paper}\n")
    assert load_rig_config(path).solver == {"starts": 24, "weighting": "paper"}
    bad = _write(tmp_path, "version: 1\nrig: {calibration: c.yml}\nsolver: {weighting: fast}\n")
    with pytest.raises(InputError, match=r"rig\.yaml:3: solver\.weighting: expected one of"):
        load_rig_config(bad)


@pytest.mark.parametrize("value, expected", [("auto", "auto"), ("1", 1), ("2", 2)])
def test_robust_noise_components_is_read(tmp_path, value, expected):
    c = load_rig_config(_write(tmp_path, GOOD.replace("  seed: 3", f"  seed: 3\n  noise_components: {value}")))
    assert c.robust["noise_components"] == expected
