"""Rig configuration files: one YAML file naming the calibration, the feature preset and the options.

The file is validated strictly: an unknown or misspelt key, a wrong type or a value out of
range is an :class:`~stereo_ro.errors.InputError` with one line naming the file, the line
and the key (``rig.yaml:7: features.ratio: expected a number in (0, 1], got 1.5``).
Only ``yaml.SafeLoader`` is used (``yaml.compose``, for the line numbers).

Layout (``configs/rig.example.yaml``, ``configs/README.md``)::

    version: 1
    rig:       {calibration: PATH | [LEFT, RIGHT] | left: CAMERA + right: CAMERA, image_size: [W, H], baseline_mm: FLOAT}
    images:    {left: FOLDER|GLOB, right: FOLDER|GLOB, pairing: auto|same_names|subfolders|frame_number|suffix}
    features:  {preset: sift|orb|akaze, detector (or chessboard), max_features, ratio, mutual, matcher,
                pattern_size: [COLUMNS, ROWS] (chessboard)}
    robust:    {threshold_px, confidence, max_samples, noise_components, seed}
    solver:    {starts, max_starts, start_strategy: random|group|hemisphere, weighting: exact|paper|none}
    pooling:   {flag_probability: (0, 1), max_flagged_fraction: [0, 1)}
    output:    {extrinsics: PATH.yml, header: "1.0"|"1.2", formats: [opencv, ros, kalibr, json, orbslam3, mrcal, colmap, basalt]}
    run:       {scheduler: local:N | tcp://HOST:PORT | tls://HOST:PORT}  (stereo_ro.executors)

A CAMERA given inline is ``{K: [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], dist: [k1, k2, p1, p2, ...],
size: [W, H], model: pinhole|fisheye}``; ``rig`` names either ``calibration`` or both cameras.
Relative paths are relative to the folder of the configuration file. Feature options not given
come from the preset (:data:`PRESETS`, mirrored by ``configs/presets/<name>.yaml``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from .errors import InputError
from .io import bounded_yaml
from .io._common import read_text
from .io.strict import image_size, numeric_array, short
from .pairing import PAIRINGS
from .urls import is_url

__all__ = ["RigConfig", "load_rig_config", "PRESETS", "SCHEMA", "PAIRINGS"]

# sift: FLANN, what detect_and_match's matcher="auto" picks for SIFT on images with >= 1500 keypoints
# (stereo_ro.features.MATCHER_AUTO, measured: half the matching time, the same accuracy).
PRESETS = {
    "sift": {"detector": "sift", "max_features": 8000, "ratio": 0.8, "mutual": True, "matcher": "flann"},
    "orb": {"detector": "orb", "max_features": 5000, "ratio": 0.8, "mutual": True, "matcher": "bf"},
    "akaze": {"detector": "akaze", "max_features": 8000, "ratio": 0.8, "mutual": True, "matcher": "bf"},
}
OUTPUT_FORMATS = ("opencv", "ros", "kalibr", "json", "orbslam3", "mrcal", "colmap", "basalt")


def _string(v):
    return None if isinstance(v, str) and v.strip() else "expected a non-empty string"


def _choice(*options):
    def check(v):
        return None if v in options else f"expected one of {', '.join(map(repr, options))}, got {_short(v)}"
    return check


def _number(lo=None, hi=None, lo_open=True, hi_open=False, integer=False):
    def check(v):
        kind = "an integer" if integer else "a number"
        ok_type = isinstance(v, int) if integer else isinstance(v, (int, float))
        try:  # an integer beyond the float range is not a usable number either
            finite = ok_type and math.isfinite(v)
        except OverflowError:
            finite = False
        if isinstance(v, bool) or not finite:
            return f"expected {kind}, got {_short(v)}"
        bad = (lo is not None and (v <= lo if lo_open else v < lo)) or \
              (hi is not None and (v >= hi if hi_open else v > hi))
        if bad:
            if integer and hi is None and lo is not None:
                return f"expected an integer >= {lo + 1 if lo_open else lo}, got {_short(v)}"
            left = "(" if lo_open else "["
            right = ")" if hi_open else "]"
            rng = f"{left}{'-inf' if lo is None else lo}, {'inf' if hi is None else hi}{right}"
            return f"expected {kind} in {rng}, got {_short(v)}"
        return None
    return check


def _short(v, limit=40):
    """``repr(v)``, shortened for one error line (never the whole of a huge value)."""
    return short(v, limit)


def _noise_components(v):
    ok = v == "auto" or (isinstance(v, int) and not isinstance(v, bool) and v in (1, 2))
    return None if ok else f"expected 'auto', 1 or 2, got {_short(v)}"


def _bool(v):
    return None if isinstance(v, bool) else f"expected true or false, got {_short(v)}"


def _size(v):
    if isinstance(v, list) and len(v) == 2 and all(isinstance(x, int) and not isinstance(x, bool) and x > 0
                                                   for x in v):
        return None
    return f"expected [width, height] (two positive integers), got {_short(v)}"


def _detector(v):
    from .features import available_detectors

    names = available_detectors() + ("chessboard",)
    return None if v in names else f"expected a detector of this OpenCV ({', '.join(names)}), got {_short(v)}"


def _pattern(v):
    if isinstance(v, list) and len(v) == 2 and all(isinstance(x, int) and not isinstance(x, bool) and x >= 2
                                                   for x in v):
        return None
    return f"expected [columns, rows] of inner corners (two integers >= 2), got {_short(v)}"


def _formats(v):
    if isinstance(v, list) and v and all(x in OUTPUT_FORMATS for x in v) and len(set(v)) == len(v):
        return None
    return f"expected a list of distinct formats from {', '.join(OUTPUT_FORMATS)}, got {_short(v)}"




def _camera(v):
    """An inline camera: the fields of :class:`stereo_ro.camera.Camera`, checked by it."""
    if not isinstance(v, dict) or not {"K", "size"} <= set(v) or not set(v) <= {"K", "dist", "size", "model"}:
        return "expected {K: 3x3, dist: [...], size: [W, H], model: pinhole|fisheye}"
    from .camera import Camera
    from .errors import InputError as _InputError

    try:  # strings or booleans where numbers belong are refused, naming the field
        K = numeric_array("K", v["K"])  # the shape is checked by Camera
        dist = numeric_array("dist", v.get("dist", [])).ravel()
        size = image_size("size", v["size"])
        Camera(K, dist, size, v.get("model", "pinhole"))
    except (_InputError, TypeError, ValueError, OverflowError) as exc:
        return str(exc)
    return None


def _yml(v):
    if _string(v):
        return _string(v)
    return None if v.endswith((".yml", ".yaml")) else f"expected a .yml or .yaml path, got {_short(v)}"


def _calibration_files(v):
    """A path, or a list of one or two paths (left, right)."""
    if isinstance(v, list):
        if not 1 <= len(v) <= 2:
            return f"expected a path or a list of one or two paths [left, right], got {len(v)} entries"
        for item in v:
            problem = _string(item)
            if problem:
                return problem
        return None
    return _string(v)


def _scheduler(v):
    from .executors import parse_scheduler

    if _string(v):
        return _string(v)
    try:
        parse_scheduler(v, "run.scheduler")
    except InputError:
        return f"expected local:N, tcp://host:port or tls://host:port, got {_short(v)}"
    return None


# section -> key -> (check, required)
SCHEMA = {
    "rig": {"calibration": (_calibration_files, False), "left": (_camera, False), "right": (_camera, False),
            "image_size": (_size, False), "baseline_mm": (_number(0.0), False)},
    "images": {"left": (_string, True), "right": (_string, False), "pairing": (_choice(*PAIRINGS), False)},
    "features": {"preset": (_choice(*PRESETS), False), "detector": (_detector, False),
                 "max_features": (_number(0, integer=True), False), "ratio": (_number(0.0, 1.0), False),
                 "mutual": (_bool, False), "matcher": (_choice("bf", "flann"), False),
                 "pattern_size": (_pattern, False)},
    "robust": {"threshold_px": (_number(0.0), False), "confidence": (_number(0.0, 1.0, hi_open=True), False),
               "max_samples": (_number(0, integer=True), False),
               "noise_components": (_noise_components, False),
               "seed": (_number(0, 2**32 - 1, lo_open=False, integer=True), False)},
    "solver": {"starts": (_number(0, integer=True), False), "max_starts": (_number(0, integer=True), False),
               "start_strategy": (_choice("random", "group", "hemisphere"), False),
               "weighting": (_choice("exact", "paper", "none"), False)},
    "pooling": {"flag_probability": (_number(0.0, 1.0, hi_open=True), False),
                "max_flagged_fraction": (_number(0.0, 1.0, lo_open=False, hi_open=True), False)},
    "output": {"extrinsics": (_yml, False), "header": (_choice("1.0", "1.2"), False),
               "formats": (_formats, False)},
    "run": {"scheduler": (_scheduler, False)},
}
REQUIRED_SECTIONS = ("rig",)


@dataclass
class RigConfig:
    """A validated rig configuration.

    Attributes
    ----------
    path : Path
    calibration : Path, list of Path, or None
        One file, or ``[left, right]``. Absolute (relative paths resolved against the configuration's folder); None when
        the cameras are given inline.
    cameras : dict or None
        ``{"left": {...}, "right": {...}}``, the inline camera fields.
    images : dict or None
        ``left``, ``right`` (absolute folders or globs) and ``pairing``.
    image_size : tuple of int or None
    baseline_mm : float or None
    features : dict
        The preset's options overridden by the file's (keyword arguments of
        :func:`stereo_ro.features.detect_and_match`, plus ``detector``).
    robust : dict
        Keyword arguments of :func:`stereo_ro.robust.estimate_relative_orientation`
        (``seed`` becomes ``rng``).
    solver : dict
        Keyword arguments of :func:`stereo_ro.relative_orientation` (Horn's solve on the inliers).
    pooling : dict
        ``flag_probability`` and ``max_flagged_fraction`` of :func:`stereo_ro.rig.pool_pairs`.
    output : dict
        ``extrinsics`` (absolute Path or None), ``header``, ``formats``.
    run : dict
        ``scheduler`` (:mod:`stereo_ro.executors`: ``local:N``, ``tcp://``, ``tls://``), if given.
    """

    path: Path
    calibration: Path | None
    cameras: dict | None = None
    images: dict | None = None
    image_size: tuple | None = None
    baseline_mm: float | None = None
    features: dict = field(default_factory=dict)
    robust: dict = field(default_factory=dict)
    solver: dict = field(default_factory=dict)
    pooling: dict = field(default_factory=dict)
    output: dict = field(default_factory=dict)
    run: dict = field(default_factory=dict)

    def load_calibration(self, sizes=None):
        """The cameras (and pose, if any) of ``calibration``, through :func:`stereo_ro.io.read_calibration`.

        ``sizes`` (one size, or left and right) completes files without an image size when
        ``rig.image_size`` is not given (the images' sizes).
        """
        from .camera import Camera
        from .io import Calibration, read_calibration

        if self.calibration is not None:
            files = self.calibration if isinstance(self.calibration, list) else [self.calibration]
            return read_calibration(files, size=self.image_size or sizes)
        left, right = (Camera(c["K"], c.get("dist", []), tuple(c["size"]), c.get("model", "pinhole"))
                       for c in (self.cameras["left"], self.cameras["right"]))
        return Calibration(left=left, right=right, format="inline", path=self.path)


def _line(node):
    return node.start_mark.line + 1


def _pairs(path, node, where):
    """(key, key line, value node) of a mapping node; InputError for non-string or repeated keys."""
    seen = {}
    for k, v in node.value:
        if not isinstance(k, yaml.ScalarNode) or not isinstance(k.value, str) or k.tag != "tag:yaml.org,2002:str":
            raise InputError(f"{path}:{_line(k)}: {where}keys must be plain strings")
        if k.value in seen:
            raise InputError(f"{path}:{_line(k)}: {where}{k.value}: repeated key (first on line {seen[k.value]})")
        seen[k.value] = _line(k)
        yield k.value, _line(k), v


def _construct(path, node, where):
    """The Python value of a node, with the safe constructor (InputError for unsafe tags)."""
    return bounded_yaml.construct(path, node, where)


def _unknown(path, line, where, key, known):
    import difflib

    near = difflib.get_close_matches(key, known, n=1)
    hint = f" (did you mean {near[0]!r}?)" if near else ""
    return InputError(f"{path}:{line}: {where}{key}: unknown key{hint}; expected one of {', '.join(known)}")


def _refuse_python_tag(path, node, where):
    """InputError for a ``!!python/...`` tag on a section (or the whole file): nothing is evaluated.

    Values are built by the safe constructor, which refuses such tags itself ("could not
    determine a constructor"); a tag on a section would otherwise read as "expected a mapping".
    """
    tag = node.tag or ""
    if tag.startswith("tag:yaml.org,2002:python/"):
        raise InputError(f"{path}:{_line(node)}: {where}tag !!{tag[len('tag:yaml.org,2002:'):]} refused: "
                         "nothing in a configuration is evaluated")


def load_rig_config(path):
    """Read and validate a rig configuration file.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    RigConfig

    Raises
    ------
    InputError
        One line ``file:line: key: problem``: a missing, empty or malformed file, an unknown
        section or key, a wrong type or range, a missing required key, an unknown version.
    """
    p = Path(path)
    text = read_text(p, what="rig configuration")
    root = bounded_yaml.compose(p, text, opencv_directive=False)  # 1 MiB, 10^4 nodes with aliases expanded
    if root is None:
        raise InputError(f"{p}:1: file is empty")
    _refuse_python_tag(p, root, "")
    if not isinstance(root, yaml.MappingNode):
        raise InputError(f"{p}:{_line(root)}: expected a mapping of sections ({', '.join(SCHEMA)})")
    values = {}
    lines = {}
    version_seen = False
    for section, line, node in _pairs(p, root, ""):
        if section == "version":
            v = _construct(p, node, "version")
            if v != 1 or isinstance(v, bool):
                raise InputError(f"{p}:{line}: version: expected 1, got {_short(v)}")
            version_seen = True
            continue
        if section not in SCHEMA:
            raise _unknown(p, line, "", section, ("version",) + tuple(SCHEMA))
        _refuse_python_tag(p, node, f"{section}: ")
        if not isinstance(node, yaml.MappingNode):
            raise InputError(f"{p}:{line}: {section}: expected a mapping of keys ({', '.join(SCHEMA[section])})")
        got = {}
        for key, kline, vnode in _pairs(p, node, f"{section}."):
            if key not in SCHEMA[section]:
                raise _unknown(p, kline, f"{section}.", key, tuple(SCHEMA[section]))
            value = _construct(p, vnode, f"{section}.{key}")
            problem = SCHEMA[section][key][0](value)
            if problem:
                raise InputError(f"{p}:{_line(vnode)}: {section}.{key}: {problem}")
            got[key] = value
        for key, (_, required) in SCHEMA[section].items():
            if required and key not in got:
                raise InputError(f"{p}:{line}: {section}.{key}: required key missing")
        values[section] = got
        lines[section] = line
    if not version_seen:
        raise InputError(f"{p}:1: version: required key missing (version: 1)")
    for section in REQUIRED_SECTIONS:
        if section not in values:
            raise InputError(f"{p}:1: {section}: required section missing")

    base = p.resolve().parent
    rig = values["rig"]
    inline = [k for k in ("left", "right") if k in rig]
    if "calibration" in rig and inline:
        raise InputError(f"{p}:{lines['rig']}: rig: give either calibration or the cameras inline, not both")
    if "calibration" not in rig and len(inline) != 2:
        raise InputError(f"{p}:{lines['rig']}: rig.calibration: required key missing "
                         "(or give rig.left and rig.right inline)")
    images = values.get("images")
    if images is not None:
        images = {"pairing": "auto", **images}
        # URLs (memory://, s3://...: stereo_ro.urls) are kept as written; local paths are
        # relative to the configuration's folder.
        for side in ("left", "right"):
            if side in images and not is_url(images[side]):
                images[side] = str(base / images[side])
    feats = dict(PRESETS[values.get("features", {}).get("preset", "sift")])
    feats.update({k: v for k, v in values.get("features", {}).items() if k != "preset"})
    if feats.get("detector") == "chessboard":
        feats = {"detector": "chessboard", "pattern_size": tuple(feats.get("pattern_size", (9, 6)))}
    else:
        feats.pop("pattern_size", None)
    robust = dict(values.get("robust", {}))
    if "seed" in robust:
        robust["rng"] = robust.pop("seed")
    out = {"extrinsics": None, "header": "1.0", "formats": ["opencv"]}
    out.update(values.get("output", {}))
    if out["extrinsics"] is not None:
        out["extrinsics"] = base / out["extrinsics"]
    calibration = rig.get("calibration")
    if isinstance(calibration, list):
        calibration = [base / c for c in calibration]
    elif calibration is not None:
        calibration = base / calibration
    return RigConfig(path=p, calibration=calibration,
                     cameras={k: rig[k] for k in inline} or None, images=images,
                     image_size=tuple(rig["image_size"]) if "image_size" in rig else None,
                     baseline_mm=float(rig["baseline_mm"]) if "baseline_mm" in rig else None,
                     features=feats, robust=robust, solver=dict(values.get("solver", {})),
                     pooling=dict(values.get("pooling", {})), output=out, run=dict(values.get("run", {})))
