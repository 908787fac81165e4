"""Long sequences as a stream (stereo_ro.stream): the same table, a summary instead of every row."""

import json

from stereo_ro.calibrate import solve_sequence
from stereo_ro.demo import sample_data_dir
from stereo_ro.executors import LocalExecutor
from stereo_ro.stream import SequenceOptions, iter_sequence_pairs

SAMPLE = sample_data_dir()


def test_pairs_are_made_lazily_with_the_batch_names(tmp_path):
    from pathlib import Path

    from stereo_ro.pairing import sequence_frames

    frames = sorted(Path(SAMPLE / "left").iterdir())
    assert [(p.name, p.left, p.right) for p in iter_sequence_pairs(frames, 1)] == \
        [(p.name, p.left, p.right) for p in sequence_frames(SAMPLE / "left", 1)]


def test_a_streamed_sequence_writes_the_same_table(tmp_path):
    whole = solve_sequence(SAMPLE / "left", SAMPLE / "intrinsics.yml", tmp_path / "whole")
    # Streaming from the first pair on, two processes with a window of one pair: rows come in
    # any order and are written in frame order.
    with LocalExecutor(2) as ex:
        streamed = solve_sequence(SAMPLE / "left", SAMPLE / "intrinsics.yml", tmp_path / "stream", executor=ex,
                                  options=SequenceOptions(embed_max=0, window=1))
    a, b = tmp_path / "whole", tmp_path / "stream"
    assert (a / "sequence.csv").read_text() == (b / "sequence.csv").read_text()
    assert json.loads((a / "sequence.json").read_text()) == json.loads((b / "sequence.json").read_text())
    assert streamed["streamed"] and "rows" not in streamed and streamed["status"] == whole["status"]
    s = streamed["summary"]
    assert s["pairs"] == 2 and sum(s["by_status"].values()) == 2 and len(s["worst"]) == 2
    assert abs(s["rotation_deg"]["max"] - max(r["rotation_deg"] for r in whole["rows"])) < 1e-4  # float32 series
    page = (b / "report.html").read_text()
    assert "<svg" in page and "worst pairs" in page
    assert sorted(p.name for p in b.iterdir()) == ["pairs", "report.html", "result.json", "sequence.csv",
                                                   "sequence.json"]
    # resumed as a stream: nothing solved again, the same table
    again = solve_sequence(SAMPLE / "left", SAMPLE / "intrinsics.yml", b, resume=True,
                           options=SequenceOptions(embed_max=0))
    assert again["summary"]["by_status"] == s["by_status"]
    assert (a / "sequence.csv").read_text() == (b / "sequence.csv").read_text()


STREAM = SequenceOptions(embed_max=0)  # the sample's two frame pairs, streamed


def _intrinsics(d, left_size):
    """The sample's intrinsics with the left camera's size lines replaced (None: removed)."""
    text = (SAMPLE / "intrinsics.yml").read_text()
    assert "image_width1: 640\nimage_height1: 480\n" in text
    size = "" if left_size is None else f"image_width1: {left_size[0]}\nimage_height1: {left_size[1]}\n"
    (d / "intrinsics.yml").write_text(text.replace("image_width1: 640\nimage_height1: 480\n", size))
    return d / "intrinsics.yml"


def test_a_streamed_sequence_takes_the_image_size_from_the_frames(tmp_path):
    import pytest

    from stereo_ro.errors import InputError

    calib = _intrinsics(tmp_path, None)  # the camera's size: the frames'
    whole = solve_sequence(SAMPLE / "left", calib, tmp_path / "whole")
    streamed = solve_sequence(SAMPLE / "left", calib, tmp_path / "stream", options=STREAM)
    assert streamed["streamed"] and streamed["status"] == whole["status"]
    assert (tmp_path / "whole" / "sequence.csv").read_text() == (tmp_path / "stream" / "sequence.csv").read_text()
    calib = _intrinsics(tmp_path, (800, 600))  # checked against the frames, as embedded
    for options, out in ((None, "a"), (STREAM, "b")):
        with pytest.raises(InputError, match="calibrated for 800x600 images, but the images are 640x480"):
            solve_sequence(SAMPLE / "left", calib, tmp_path / out, options=options)
        assert not (tmp_path / out).exists()


def test_a_streamed_sequence_refuses_a_folder_in_use(tmp_path):
    import pytest

    from stereo_ro.errors import InputError
    from stereo_ro.runstate import OutputLock

    out = tmp_path / "seq"
    with OutputLock(out, what="another sequence"):
        with pytest.raises(InputError, match="in use by another run .*another sequence"):
            solve_sequence(SAMPLE / "left", SAMPLE / "intrinsics.yml", out, options=STREAM)
    assert not out.exists()


def test_a_streamed_resume_checks_the_fingerprints_as_the_batch_does(tmp_path):
    import pytest

    from stereo_ro.errors import InputError

    out = tmp_path / "seq"
    first = solve_sequence(SAMPLE / "left", SAMPLE / "intrinsics.yml", out, options=STREAM)
    assert first["fingerprint"]["options"]["seed"] == 0
    pair = json.loads((out / "pairs" / first["summary"]["worst"][0]["pair"] / "result.json").read_text())
    assert pair["fingerprint"]["command"] == "sequence"
    # A finished run of other options: refused at the top, redone with --overwrite.
    with pytest.raises(InputError, match=r"--resume refused: .*options\.seed"):
        solve_sequence(SAMPLE / "left", SAMPLE / "intrinsics.yml", out, resume=True, seed=1, options=STREAM)
    # An interrupted run (no result.json): its pairs of other options are refused one by one.
    (out / "result.json").unlink()
    with pytest.raises(InputError, match=r"--resume refused: 2 finished pair\(s\) .*options\.seed"):
        solve_sequence(SAMPLE / "left", SAMPLE / "intrinsics.yml", out, resume=True, seed=1, options=STREAM)
    (out / "pairs" / "not_a_frame_pair").mkdir()
    with pytest.raises(InputError, match=r"not pairs of this run \(not_a_frame_pair"):
        solve_sequence(SAMPLE / "left", SAMPLE / "intrinsics.yml", out, resume=True, options=STREAM)
    again = solve_sequence(SAMPLE / "left", SAMPLE / "intrinsics.yml", out, resume=True, overwrite=True, seed=1,
                           options=STREAM)
    assert again["fingerprint"]["options"]["seed"] == 1 and not (out / "pairs" / "not_a_frame_pair").exists()
    for p in (out / "pairs").iterdir():
        assert json.loads((p / "result.json").read_text())["fingerprint"]["options"]["seed"] == 1
