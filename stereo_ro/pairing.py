"""Image folders to image pairs (a stereo rig) and to frame pairs (one moving camera).

Four rules pair the images of a rig (:data:`PAIRINGS`):

``same_names``
    Two folders holding the same file names: ``left/0001.png`` with ``right/0001.png``.
``subfolders``
    One folder with ``left/`` and ``right/`` subfolders (also ``cam0/``, ``cam1/``),
    paired by the same names.
``frame_number``
    Two folders or globs whose names carry a frame number: ``images/left07.jpg`` with
    ``images/right07.jpg`` (the last run of digits in the file name; ``7`` and ``007``
    are the same frame).
``suffix``
    One folder with ``<name>_left.<ext>`` and ``<name>_right.<ext>`` (also ``-left``,
    ``_l``/``_r``, any case).

``auto`` picks the rule from what is there. Only files with an image suffix
(:data:`IMAGE_SUFFIXES`) count; symbolic links are followed; files that find no partner are
reported (:attr:`Pairing.unpaired_left`, :attr:`Pairing.unpaired_right`), not silently
dropped. Order is the natural order of the names (``2`` before ``10``).
"""

from __future__ import annotations

import glob
import re
from dataclasses import dataclass, field
from pathlib import Path

from .errors import InputError
from .urls import as_path, glob_files, is_url

__all__ = ["IMAGE_SUFFIXES", "PAIRINGS", "ImagePair", "Pairing", "pair_images", "sequence_frames"]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".pgm", ".ppm", ".pnm", ".webp",
                  ".jp2", ".exr", ".hdr")
PAIRINGS = ("auto", "same_names", "subfolders", "frame_number", "suffix")
_SUBFOLDERS = (("left", "right"), ("cam0", "cam1"), ("l", "r"))
_SUFFIX = re.compile(r"^(?P<stem>.*?)[_-](?P<side>left|right|l|r)$", re.IGNORECASE)
_DIGITS = re.compile(r"\d+")


@dataclass(frozen=True)
class ImagePair:
    """One image pair.

    Attributes
    ----------
    name : str
        A short name, unique within its :class:`Pairing`, safe as a folder name.
    left, right : Path
    """

    name: str
    left: Path
    right: Path


@dataclass
class Pairing:
    """The pairs found and what was left over.

    Attributes
    ----------
    pairs : list of ImagePair
        In natural order of their names.
    rule : str
        The rule used (one of :data:`PAIRINGS` other than ``auto``).
    unpaired_left, unpaired_right : list of Path
        Images that found no partner.
    """

    pairs: list
    rule: str
    unpaired_left: list = field(default_factory=list)
    unpaired_right: list = field(default_factory=list)

    def __len__(self):
        return len(self.pairs)

    def describe(self):
        """One line: how many pairs by which rule, and the unpaired files."""
        text = f"{len(self.pairs)} pairs ({self.rule})"
        extra = [f"{len(files)} {side} image{'s' if len(files) != 1 else ''} without a partner "
                 f"({', '.join(p.name for p in files[:3])}{', ...' if len(files) > 3 else ''})"
                 for side, files in (("left", self.unpaired_left), ("right", self.unpaired_right)) if files]
        return text + ("; " + "; ".join(extra) if extra else "")


def _natural_key(text):
    return [(0, int(s), s) if s.isdigit() else (1, 0, s.lower()) for s in re.split(r"(\d+)", text) if s]


def _images(spec, what):
    """Image files of a folder or a glob, in natural order; InputError when there are none."""
    text = str(spec)
    if glob.has_magic(text):
        files = glob_files(text) if is_url(text) else [Path(p) for p in glob.glob(text)]
        where = f"{text}: no image files match"
    else:
        folder = as_path(text)
        if not folder.exists():
            raise InputError(f"{folder}: no such folder ({what})")
        if not folder.is_dir():
            raise InputError(f"{folder}: not a folder ({what})")
        try:
            files = list(folder.iterdir())
        except OSError as exc:
            raise InputError(f"{folder}: cannot list the folder ({exc.strerror or exc})") from None
        where = f"{folder}: no image files ({', '.join(IMAGE_SUFFIXES[:4])}, ...) in the folder"
    files = [p for p in files if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file()]
    if not files:
        raise InputError(where)
    return sorted(files, key=lambda p: _natural_key(p.name))


def _safe_name(text):
    name = re.sub(r"[^\w.+-]+", "_", text, flags=re.UNICODE).strip("._")
    return name or "pair"


def _unique(names):
    """Make names unique by appending ``-2``, ``-3``, ...; keeps the first as it is."""
    seen, out = {}, []
    for n in names:
        k = seen.get(n, 0)
        seen[n] = k + 1
        out.append(n if k == 0 else f"{n}-{k + 1}")
    return out


def _match(left, right, key, rule, what):
    """Pairs of files with equal ``key(file)``; InputError on a repeated key."""
    def index(files, side):
        table = {}
        for p in files:
            k = key(p)
            if k is None:
                continue
            if k in table:
                raise InputError(f"{p}: {side} images {table[k].name} and {p.name} are the same {what} ({k})")
            table[k] = p
        return table

    a, b = index(left, "left"), index(right, "right")
    common = sorted(set(a) & set(b), key=lambda k: _natural_key(str(k)))
    names = _unique([_safe_name(_key_name(k, a[k])) for k in common])
    pairs = [ImagePair(n, a[k], b[k]) for n, k in zip(names, common)]
    unpaired_l = [p for p in left if key(p) not in b]
    unpaired_r = [p for p in right if key(p) not in a]
    return Pairing(pairs, rule, unpaired_l, unpaired_r)


def _key_name(key, path):
    """The pair's name: the frame number, the common stem, or the file's stem."""
    if isinstance(key, int):
        return _DIGITS.findall(path.stem)[-1]  # as the left file writes it: "007", not "7"
    if isinstance(key, tuple):
        return key[0]
    return path.stem


def _frame_number(p):
    found = _DIGITS.findall(p.stem)
    return int(found[-1]) if found else None


def _suffix_split(folder_files):
    left, right = [], []
    for p in folder_files:
        m = _SUFFIX.match(p.stem)
        if m:
            (left if m.group("side").lower() in ("left", "l") else right).append(p)
    return left, right


def _suffix_key(p):
    m = _SUFFIX.match(p.stem)
    return None if m is None else (m.group("stem"), p.suffix.lower())


def _subfolders(folder):
    for a, b in _SUBFOLDERS:
        for la, lb in ((a, b), (a.capitalize(), b.capitalize()), (a.upper(), b.upper())):
            if (folder / la).is_dir() and (folder / lb).is_dir():
                return folder / la, folder / lb
    return None


def pair_images(left, right=None, pairing="auto"):
    """Pair the images of a rig.

    Parameters
    ----------
    left : str or Path
        The left folder or glob; for ``subfolders`` and ``suffix`` the one folder.
    right : str or Path, optional
        The right folder or glob (``same_names``, ``frame_number``).
    pairing : str
        One of :data:`PAIRINGS`.

    Returns
    -------
    Pairing

    Raises
    ------
    InputError
        A missing folder, no images, no pairs at all, a frame number or name used twice
        on one side, an unknown rule, or a rule that needs ``right`` without it.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> for n in ("a_left.png", "a_right.png", "b_left.png", "b_right.png", "c_left.png"):
    ...     _ = (d / n).write_bytes(b"")
    >>> p = pair_images(d)
    >>> [x.name for x in p.pairs], p.rule, [x.name for x in p.unpaired_left]
    (['a', 'b'], 'suffix', ['c_left.png'])
    """
    if pairing not in PAIRINGS:
        raise InputError(f"pairing: expected one of {', '.join(PAIRINGS)}, got {pairing!r}")
    if pairing == "auto":
        pairing = _auto_rule(left, right)
    if pairing in ("same_names", "frame_number") and right is None:
        raise InputError(f"{left}: pairing {pairing} needs a right folder or glob")
    if pairing == "subfolders":
        folder = as_path(left)
        found = _subfolders(folder) if folder.is_dir() else None
        if found is None:
            raise InputError(f"{folder}: no left/ and right/ (or cam0/ and cam1/) subfolders")
        left, right, pairing_used = found[0], found[1], "subfolders"
        result = _match(_images(left, "left"), _images(right, "right"), lambda p: p.name, pairing_used, "name")
    elif pairing == "suffix":
        files = _images(left, "images")
        lf, rf = _suffix_split(files)
        result = _match(lf, rf, _suffix_key, "suffix", "name")
        if not lf or not rf:
            raise InputError(f"{left}: no <name>_left / <name>_right image names")
    elif pairing == "same_names":
        result = _match(_images(left, "left"), _images(right, "right"), lambda p: p.name, "same_names", "name")
    else:
        result = _match(_images(left, "left"), _images(right, "right"), _frame_number, "frame_number",
                        "frame number")
    if not result.pairs:
        raise InputError(f"{left}: no image pairs found by rule {result.rule} "
                         f"({len(result.unpaired_left)} left and {len(result.unpaired_right)} right images)")
    return result


def _auto_rule(left, right):
    if right is None:
        folder = as_path(left)
        if folder.is_dir() and _subfolders(folder) is not None:
            return "subfolders"
        return "suffix"
    try:
        lf, rf = _images(left, "left"), _images(right, "right")
    except InputError:
        return "same_names"  # let the chosen rule report the problem
    if {p.name for p in lf} & {p.name for p in rf}:
        return "same_names"
    return "frame_number"


def sequence_frame_files(folder, step):
    """The frame images of ``folder`` in order; InputError for a bad ``step`` or too few frames."""
    if isinstance(step, bool) or not isinstance(step, int) or step < 1:
        raise InputError(f"step: expected a positive integer, got {step!r}")
    frames = _images(folder, "frames")
    if len(frames) <= step:
        raise InputError(f"{folder}: {len(frames)} frame{'s' if len(frames) != 1 else ''}, "
                         f"need at least {step + 1} for step {step}")
    return frames


def sequence_frames(folder, step=1):
    """Consecutive frame pairs of one camera: image ``i`` with image ``i + step``.

    Parameters
    ----------
    folder : str or Path
        A folder or glob of frames, ordered by natural order of the names.
    step : int
        Frame gap (>= 1).

    Returns
    -------
    list of ImagePair
        Named ``<first>_<second>`` after the two frames' stems.

    Raises
    ------
    InputError
        No images, fewer than ``step + 1`` frames, a bad step.
    """
    frames = sequence_frame_files(folder, step)
    names = _unique([_safe_name(f"{a.stem}_{b.stem}") for a, b in zip(frames, frames[step:])])
    return [ImagePair(n, a, b) for n, a, b in zip(names, frames, frames[step:])]
