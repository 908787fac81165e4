"""Pairing rules for image folders (stereo_ro.pairing)."""

import os

import pytest

from stereo_ro.errors import InputError
from stereo_ro.pairing import pair_images, sequence_frames


def touch(folder, *names):
    folder.mkdir(parents=True, exist_ok=True)
    for n in names:
        (folder / n).write_bytes(b"x")


def test_same_names_pairs_and_reports_unpaired(tmp_path):
    touch(tmp_path / "L", "0001.png", "0002.png", "0010.png", "extra.png", "notes.txt")
    touch(tmp_path / "R", "0001.png", "0002.png", "0010.png", "other.png")
    p = pair_images(tmp_path / "L", tmp_path / "R", "same_names")
    assert [x.name for x in p.pairs] == ["0001", "0002", "0010"]
    assert [x.left.name for x in p.pairs] == [x.right.name for x in p.pairs]
    assert [f.name for f in p.unpaired_left] == ["extra.png"]  # notes.txt is not an image
    assert [f.name for f in p.unpaired_right] == ["other.png"]
    assert "1 left image without a partner (extra.png)" in p.describe()


def test_natural_order(tmp_path):
    touch(tmp_path / "L", "f2.png", "f10.png", "f1.png")
    touch(tmp_path / "R", "f2.png", "f10.png", "f1.png")
    assert [x.name for x in pair_images(tmp_path / "L", tmp_path / "R").pairs] == ["f1", "f2", "f10"]


def test_subfolders_and_case(tmp_path):
    touch(tmp_path / "rig" / "Left", "a.jpg", "b.jpg")
    touch(tmp_path / "rig" / "Right", "a.jpg", "b.jpg")
    p = pair_images(tmp_path / "rig")
    assert p.rule == "subfolders" and [x.name for x in p.pairs] == ["a", "b"]
    touch(tmp_path / "kalibr" / "cam0", "1.png")
    touch(tmp_path / "kalibr" / "cam1", "1.png")
    assert pair_images(tmp_path / "kalibr", pairing="subfolders").pairs[0].right.parent.name == "cam1"


def test_frame_number_globs(tmp_path):
    touch(tmp_path / "images", "left01.jpg", "left02.jpg", "left3.jpg", "right01.jpg", "right02.jpg", "right03.jpg",
          "right04.jpg")
    p = pair_images(str(tmp_path / "images" / "left*.jpg"), str(tmp_path / "images" / "right*.jpg"))
    assert p.rule == "frame_number"
    assert [x.name for x in p.pairs] == ["01", "02", "3"]  # 3 and 03 are one frame
    assert [f.name for f in p.unpaired_right] == ["right04.jpg"]


def test_frame_number_repeated_is_an_error(tmp_path):
    touch(tmp_path / "L", "a1.png", "b01.png")
    touch(tmp_path / "R", "c1.png")
    with pytest.raises(InputError, match=r"b01.png: left images a1.png and b01.png are the same frame number \(1\)"):
        pair_images(tmp_path / "L", tmp_path / "R", "frame_number")


def test_suffix_rule(tmp_path):
    touch(tmp_path, "scene 1_left.png", "scene 1_right.png", "x-L.PNG", "x-R.PNG", "y_left.png")
    p = pair_images(tmp_path)
    assert p.rule == "suffix"
    assert [x.name for x in p.pairs] == ["scene_1", "x"]  # a folder-safe name
    assert [f.name for f in p.unpaired_left] == ["y_left.png"]


def test_non_ascii_and_symlinks(tmp_path):
    touch(tmp_path / "src", "bild_ä.png")
    (tmp_path / "L").mkdir()
    (tmp_path / "R").mkdir()
    os.symlink(tmp_path / "src" / "bild_ä.png", tmp_path / "L" / "bild_ä.png")
    os.symlink(tmp_path / "src" / "bild_ä.png", tmp_path / "R" / "bild_ä.png")
    os.symlink(tmp_path / "gone.png", tmp_path / "R" / "broken.png")  # dangling: not an image file
    p = pair_images(tmp_path / "L", tmp_path / "R")
    assert [x.name for x in p.pairs] == ["bild_ä"] and p.unpaired_right == []


@pytest.mark.parametrize("make, args, message", [
    (lambda d: None, ("missing", "R"), "missing: no such folder"),
    (lambda d: (d / "L").mkdir(), ("L", None, "same_names"), "pairing same_names needs a right folder"),
    (lambda d: touch(d / "L", "a.txt"), ("L", "L"), "no image files"),
    (lambda d: (touch(d / "L", "a.png"), touch(d / "R", "b.png")), ("L", "R", "same_names"),
     "no image pairs found by rule same_names"),
    (lambda d: touch(d / "F", "a.png"), ("F", None, "suffix"), "no <name>_left / <name>_right"),
    (lambda d: touch(d / "F", "a.png"), ("F", None, "subfolders"), "no left/ and right/"),
    (lambda d: None, ("x", "y", "zip"), "pairing: expected one of"),
])
def test_bad_folders(tmp_path, make, args, message):
    make(tmp_path)
    left, right, *rule = args
    with pytest.raises(InputError, match=message):
        pair_images(tmp_path / left, None if right is None else tmp_path / right, *rule)


def test_sequence_frames(tmp_path):
    touch(tmp_path, "000000.png", "000001.png", "000002.png", "000003.png")
    pairs = sequence_frames(tmp_path, 2)
    assert [(p.left.name, p.right.name) for p in pairs] == [("000000.png", "000002.png"), ("000001.png", "000003.png")]
    assert pairs[0].name == "000000_000002"
    with pytest.raises(InputError, match="4 frames, need at least 5 for step 4"):
        sequence_frames(tmp_path, 4)
    with pytest.raises(InputError, match="step: expected a positive integer"):
        sequence_frames(tmp_path, 0)
