"""Which kind of calibration file is this? One registry of readers, chosen from the content.

Each format family registers its kinds (:func:`register`) with a ``match`` test on the parsed
file, a ``parse`` function giving a :class:`stereo_ro.io.model.Parsed`, and a signature of keys
used to name the nearest miss when no kind matches. A file is parsed once according to its syntax
(:class:`Document`): JSON, a Python literal (mrcal), OpenCV FileStorage (``%YAML:1.0``,
``!!opencv-matrix``, XML; read by ``cv2.FileStorage``), plain YAML (``yaml`` with a safe loader),
COLMAP's text or binary camera list. The file name plays no part.

:func:`read_calibration_files` reads one file (both cameras, or one camera for both views) or two
(left, right: one camera each), takes image sizes from the caller (the images, ``--image-size``)
where the file has none, checks them where it has, and combines two files' poses where their
format defines a common frame (ROS rectification, EuRoC ``T_BS``, VINS ``body_T_cam``, mrcal
extrinsics).
"""

from __future__ import annotations

import ast
import difflib
import json
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from .model import Parsed, PoseSpec, relative_pose

__all__ = ["Document", "Kind", "register", "KINDS", "detect_kind", "parse_file", "read_calibration_files",
           "unknown_message"]


class Document:
    """A file's content, parsed once according to its syntax.

    Attributes
    ----------
    path : Path
    raw : bytes
    text : str or None
        None for a binary file.
    syntax : str
        ``"json"``, ``"python"``, ``"filestorage"``, ``"yaml"``, ``"colmap_text"``, ``"binary"``.
    fields : dict or None
        The top-level mapping (None for COLMAP and binary files).
    """

    def __init__(self, path):
        from .bounded_yaml import read_bounded_bytes

        p = Path(path)
        self.path = p
        self.data = None
        self.raw = read_bounded_bytes(p, what="calibration file")
        try:
            self.text = self.raw.decode("utf-8")
        except UnicodeDecodeError:
            self.text = None
        self.syntax, self.fields = self._parse()

    def _parse(self):
        if self.text is None:
            return "binary", None
        text = self.text
        if not text.strip():
            raise InputError(f"{self.path}: file is empty")
        body = "\n".join(line for line in text.splitlines() if not line.lstrip().startswith("#")).lstrip()
        first = text.lstrip().splitlines()[0] if text.strip() else ""
        if body.startswith("{") and '"opencv-matrix"' in text:
            return "filestorage", self._filestorage()
        if body.startswith("{"):
            try:
                data = json.loads(text)
            except RecursionError:
                raise InputError(f"{self.path}: JSON nested too deeply") from None
            except json.JSONDecodeError as exc:
                json_error = f"line {exc.lineno}: malformed JSON ({exc.msg})"
                try:
                    data = ast.literal_eval(body)  # mrcal's .cameramodel: a Python literal, never eval()
                except (ValueError, SyntaxError, TypeError, MemoryError, RecursionError):
                    raise InputError(f"{self.path}: {json_error}; not a Python-literal dict either "
                                     "(mrcal .cameramodel)") from None
                if not isinstance(data, dict):
                    raise InputError(f"{self.path}: expected a dict at the top level, got {type(data).__name__}")
                return "python", data
            if not isinstance(data, dict):
                raise InputError(f"{self.path}: expected a JSON object at the top level, got {type(data).__name__}")
            return "json", data
        if body.startswith("["):  # a JSON list: COLMAP's rig configuration
            try:
                data = json.loads(text)
            except RecursionError:
                raise InputError(f"{self.path}: JSON nested too deeply") from None
            except json.JSONDecodeError as exc:
                raise InputError(f"{self.path}: line {exc.lineno}: malformed JSON ({exc.msg})") from None
            self.data = data
            return "json_list", None
        if body.startswith("<?xml") or body.startswith("<opencv_storage"):
            return "filestorage", self._filestorage()
        if _looks_like_colmap_text(text):
            return "colmap_text", None
        if "!!opencv-matrix" in text or first.startswith("%YAML:"):
            try:
                return "filestorage", self._filestorage()
            except InputError:
                if "!!opencv-matrix" in text:
                    raise
        from .formats import _yaml_load

        return "yaml", _yaml_load(self.path, text)

    def _filestorage(self):
        from .opencv_yaml import read_filestorage_text

        return read_filestorage_text(self.path, self.text)

    def keys(self):
        """Top-level keys and ``key.sub`` keys one level down (for the nearest miss)."""
        out = set()
        for k, v in (self.fields or {}).items():
            out.add(str(k))
            if isinstance(v, dict):
                out.update(f"{k}.{s}" for s in v)
            elif isinstance(v, list) and v and isinstance(v[0], dict):
                out.update(f"{k}.{s}" for s in v[0])
        return out


_COLMAP_LINE = re.compile(r"^\s*\d+\s+[A-Z][A-Z_]*\s+\d+\s+\d+(\s+[-+0-9.eE]+)+\s*$")


def _looks_like_colmap_text(text):
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    return bool(lines) and all(_COLMAP_LINE.match(ln) for ln in lines)


@dataclass
class Kind:
    """One kind of calibration file.

    Attributes
    ----------
    name : str
        Short name (``Calibration.kind``).
    label : str
        For messages (``"Kalibr camchain"``).
    family : str
        ``Calibration.format``: ``opencv``, ``ros``, ``kalibr``, ``json``, ``euroc``, ...
    signature : tuple of str
        The keys of the layout (``key`` or ``key.sub``), for the nearest-miss message.
    match : callable
        ``match(document) -> bool``.
    parse : callable
        ``parse(document) -> Parsed``.
    """

    name: str
    label: str
    family: str
    signature: tuple
    match: object
    parse: object


KINDS: list = []
# The "tried" list of the unknown-file message, one entry per family.
FAMILY_LABELS = {"opencv": "OpenCV FileStorage (stereo_calib, K1/K2, camera_matrix, tutorial)",
                 "ros": "ROS camera_info", "kalibr": "Kalibr/OpenVINS camchain", "euroc": "EuRoC sensor.yaml",
                 "camodocal": "camodocal", "vins": "VINS-Fusion config", "orbslam": "ORB-SLAM2/3 settings",
                 "mrcal": "mrcal .cameramodel", "colmap": "COLMAP cameras.txt/.bin", "basalt": "Basalt JSON",
                 "json": "stereo_ro JSON"}


def register(kind):
    """Add a kind (later registrations are tried after earlier ones)."""
    if any(k.name == kind.name for k in KINDS):
        raise ValueError(f"kind {kind.name!r} registered twice")
    KINDS.append(kind)
    return kind


def _load_families():
    # Each family module registers its kinds on import.
    from . import basalt, camodocal, colmap, kalibr, legacy, mrcal, orbslam  # noqa: F401


def detect_kind(path_or_document):
    """The :class:`Kind` of a file (from its content), or InputError with the nearest miss."""
    _load_families()
    doc = path_or_document if isinstance(path_or_document, Document) else Document(path_or_document)
    for kind in KINDS:
        try:
            if kind.match(doc):
                return kind, doc
        except (KeyError, TypeError, AttributeError, ValueError):
            continue
    raise InputError(unknown_message(doc))


def _similar(missing, present):
    best = difflib.get_close_matches(missing, present, n=1, cutoff=0.75)
    return best[0] if best else None


def unknown_message(doc):
    """One line: the kinds tried and the nearest miss (the keys that differ from it)."""
    families = []
    for k in KINDS:
        label = FAMILY_LABELS.get(k.family, k.family)
        if label not in families:
            families.append(label)
    tried = ", ".join(families)
    if doc.syntax == "binary":
        return f"{doc.path}: a binary file that is not a COLMAP cameras.bin (tried: {tried})"
    present = sorted(doc.keys())
    best, best_score, best_diff = None, 0.0, None
    for kind in KINDS:
        sig = kind.signature
        if not sig:
            continue
        score, diff, used = 0.0, [], set()
        for key in sig:
            if key in present:
                score += 1.0
                used.add(key.split(".")[0])
                continue
            near = _similar(key, [p for p in present if p not in sig])
            if near is not None:
                score += 0.75
                used.add(near.split(".")[0])
                diff.append(f"{near} instead of {key}")
            else:
                diff.append(f"no {key}")
        # Like a Jaccard index: the file's top-level keys the layout does not explain count against it.
        unexplained = [p for p in present if "." not in p and p not in used]
        score /= len(sig) + len(unexplained)
        if score > best_score:
            best, best_score, best_diff = kind, score, diff
    keys = ", ".join([p for p in present if "." not in p][:8]) or "none"
    nearest = ""
    if best is not None and best_score >= 0.25:
        nearest = f"; nearest: {best.label} ({', '.join(best_diff[:2])})"
    return (f"{doc.path}: not a calibration file stereo_ro knows (tried: {tried}){nearest}; "
            f"top-level keys: {keys}")


def parse_file(path):
    """``(Kind, Parsed)`` of one calibration file."""
    kind, doc = detect_kind(path)
    parsed = kind.parse(doc)
    parsed.kind = kind.name
    return kind, parsed


def _sizes(sizes, n):
    if sizes is None:
        return [None] * n
    if len(sizes) == 2 and all(isinstance(v, (int, np.integer)) for v in sizes):
        return [tuple(sizes)] * n
    out = [None if s is None else tuple(s) for s in sizes]
    return (out + [out[-1]] * n)[:n] if out else [None] * n


def _calibration(parsed_list, kinds, cameras, pose, notes):
    from .formats import Calibration

    first = parsed_list[0]
    left = cameras[0]
    right = cameras[1] if len(cameras) > 1 else None
    extra = dict(first.extra)
    if len(parsed_list) > 1:
        extra["right_file"] = dict(parsed_list[1].extra)
    c = Calibration(left, right, None if pose is None else pose.R, None if pose is None else pose.T,
                    None if pose is None else pose.units, kinds[0].family, first.path, extra)
    c.kind = kinds[0].name
    c.paths = [p.path for p in parsed_list]
    c.T_source = None if pose is None else pose.source
    c.notes = list(notes)
    return c


def read_calibration_files(paths, sizes=None):
    """Cameras (and the pose where the input determines it) of one or two calibration files.

    Parameters
    ----------
    paths : path or sequence of one or two paths
        One file with both cameras (or one camera: ``right`` is then None), or two files with
        one camera each: left, then right.
    sizes : (width, height), or a pair of them (left, right), optional
        Image sizes for files that have none; checked against a file that has one.

    Returns
    -------
    stereo_ro.io.Calibration
        With ``kind``, ``paths``, ``T_source`` (what in which file gave the pose, or None) and
        ``notes``.
    """
    if isinstance(paths, (str, Path)):
        paths = [paths]
    paths = list(paths)
    if not 1 <= len(paths) <= 2:
        raise InputError(f"expected one or two calibration files, got {len(paths)}")
    parsed_list, kinds = [], []
    for p in paths:
        kind, parsed = parse_file(p)
        parsed_list.append(parsed)
        kinds.append(kind)
    notes = [n for p in parsed_list for n in p.notes]
    if len(paths) == 1:
        parsed = parsed_list[0]
        want = _sizes(sizes, len(parsed.cameras))
        names = ("the left camera", "the right camera") if len(parsed.cameras) == 2 else ("the camera",)
        cams = [spec.camera(parsed.path, want[i], spec.name or names[i], i) for i, spec in enumerate(parsed.cameras)]
        pose = parsed.pose
        if pose is not None:
            pose = PoseSpec(pose.R, pose.T, pose.units, f"{parsed.path.name}: {pose.source}")
        return _calibration(parsed_list, kinds, cams, pose, notes)
    want = _sizes(sizes, 2)
    cams = []
    for i, (parsed, kind) in enumerate(zip(parsed_list, kinds)):
        if len(parsed.cameras) != 1:
            raise InputError(f"{parsed.path}: holds {len(parsed.cameras)} cameras ({kind.label}); give it once "
                             "(--intrinsics FILE), not as one of two files")
        spec = parsed.cameras[0]
        cams.append(spec.camera(parsed.path, want[i], ("the left camera", "the right camera")[i], i))
    pose = _pair_pose(parsed_list, kinds)
    return _calibration(parsed_list, kinds, cams, pose, notes)


def _pair_pose(parsed_list, kinds):
    a, b = parsed_list
    if kinds[0].name != kinds[1].name:
        return None
    if kinds[0].name == "ros":
        from .formats import _ros_pair_pose

        return _ros_pair_pose(a, b)
    if a.ref_from_cam and b.ref_from_cam and a.ref_from_cam[0] is not None and b.ref_from_cam[0] is not None:
        what = a.extra.get("ref_from_cam_key", "ref_from_cam")
        return relative_pose(b.path, a.ref_from_cam[0], b.ref_from_cam[0],
                             f"{what} of {a.path.name} and {b.path.name}")
    return None


def as_parsed(kind_name, path, cameras, pose=None, **kw):
    """Shorthand for the families."""
    return Parsed(kind_name, Path(path), list(cameras), pose, **kw)
