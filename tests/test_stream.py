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
