"""The one YAML reader of configs and calibration files: safe, bounded, strict about keys.

Every YAML document stereo_ro reads (rig configurations, ROS camera_info, Kalibr camchains)
goes through here:

- the file is a regular file of at most :data:`MAX_FILE_BYTES` (1 MiB; calibration files and
  configs are a few KiB), read as UTF-8;
- ``yaml.SafeLoader`` only (no tag is evaluated);
- the document, with its aliases expanded, has at most :data:`MAX_NODES` nodes (10^4): a
  small ``right: *cam`` stays legal, a "billion laughs" document that would expand to
  millions of nodes is refused in milliseconds, before anything is constructed or printed;
  a recursive alias (``&a [*a]``) is refused too;
- a key repeated in a mapping is an error (PyYAML keeps the last silently);
- OpenCV's ``%YAML:1.0`` directive line (YAML 1.0 syntax, which PyYAML rejects) is dropped.

No message quotes an unbounded value: :func:`short` cuts every value put into one.
"""

from __future__ import annotations

from pathlib import Path

import yaml

from ..errors import InputError
from ._common import check_readable
from .strict import short

__all__ = ["MAX_FILE_BYTES", "MAX_NODES", "compose", "load", "load_mapping", "read_bounded_bytes", "read_bounded_text", "short"]

MAX_FILE_BYTES = 1 << 20
MAX_NODES = 10_000
# Flow collections ([ ], { }) nested deeper than this are refused before parsing: PyYAML's
# scanner slows down with the depth (5000 levels: 6 s) and its composer recurses.
MAX_FLOW_DEPTH = 100


def read_bounded_bytes(path, max_bytes=MAX_FILE_BYTES, what="file"):
    """The bytes of a regular file of at most ``max_bytes``; InputError naming it otherwise.

    The size is checked before reading and the read stops at ``max_bytes + 1`` (a file that
    grows meanwhile is refused the same way). ``what`` names the kind of file in the message.
    """
    p = check_readable(path)
    size = p.stat().st_size
    if size > max_bytes:
        raise InputError(f"{p}: {size} bytes; a {what} may have at most {max_bytes} bytes (refused unread)")
    try:
        with open(p, "rb") as f:
            data = f.read(max_bytes + 1)
    except OSError as exc:
        raise InputError(f"{p}: cannot read the file ({exc.strerror or exc})") from None
    if len(data) > max_bytes:
        raise InputError(f"{p}: more than {max_bytes} bytes; a {what} may have at most {max_bytes} bytes")
    return data


def read_bounded_text(path, max_bytes=MAX_FILE_BYTES, what="file"):
    """The UTF-8 text of a regular file of at most ``max_bytes`` (:func:`read_bounded_bytes`)."""
    data = read_bounded_bytes(path, max_bytes, what)
    p = Path(path)
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise InputError(f"{p}: not a UTF-8 text file") from None
    if not text.strip():
        raise InputError(f"{p}: file is empty")
    return text


class _Loader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that refuses a key repeated in a mapping."""


def _unique_mapping(loader, node, deep=False):
    seen = {}
    for key_node, _ in node.value:
        if key_node.tag == "tag:yaml.org,2002:merge":
            continue
        key = loader.construct_object(key_node, deep=deep)
        try:
            first = seen.get(key)
        except TypeError:  # an unhashable key: the constructor reports it
            continue
        if first is not None:
            raise yaml.constructor.ConstructorError(
                None, None, f"repeated key {short(key, 40)} (first on line {first})", key_node.start_mark)
        seen[key] = key_node.start_mark.line + 1
    return loader.construct_mapping(node, deep=deep)


_Loader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _unique_mapping)


def _drop_opencv_directive(text):
    lines = text.splitlines()
    if lines and lines[0].strip().startswith("%YAML:"):
        # the directive (YAML 1.0 syntax) carries nothing else; an empty line keeps the line numbers
        return "\n".join([""] + lines[1:]) + "\n"
    return text


def expanded_size(node, limit=MAX_NODES):
    """The number of nodes of ``node`` with every alias expanded, or ``limit + 1`` once past ``limit``.

    Linear in the number of distinct nodes: the size of a node shared by aliases is computed
    once (memoised by identity) and counted as often as it is referenced.

    Raises
    ------
    ValueError
        A recursive alias (a node that contains itself).
    """
    sizes, active = {}, set()

    def size(n):
        key = id(n)
        if key in sizes:
            return sizes[key]
        if key in active:
            raise ValueError("recursive alias")
        active.add(key)
        total = 1
        if isinstance(n, yaml.SequenceNode):
            children = n.value
        elif isinstance(n, yaml.MappingNode):
            children = [c for kv in n.value for c in kv]
        else:
            children = ()
        for c in children:
            total += size(c)
            if total > limit:
                total = limit + 1
                break
        active.discard(key)
        sizes[key] = total
        return total

    return size(node)


def _yaml_problem(path, exc):
    mark = getattr(exc, "problem_mark", None)
    line = mark.line + 1 if mark is not None else 1
    problem = " ".join(str(getattr(exc, "problem", None) or str(exc).splitlines()[0]).split())
    return InputError(f"{path}:{line}: malformed YAML ({problem[:160]})")


def _check_size(path, node, max_nodes):
    try:
        n = expanded_size(node, max_nodes)
    except (ValueError, RecursionError):
        raise InputError(f"{path}:{node.start_mark.line + 1}: a recursive YAML alias (a value that contains "
                         "itself): refused") from None
    if n > max_nodes:
        raise InputError(f"{path}: the YAML document expands to more than {max_nodes} values (through its "
                         "aliases): refused, nothing constructed")


def _flow_depth(text):
    """The deepest nesting of ``[ ]`` and ``{ }`` in ``text`` (brackets in strings counted too: an upper bound)."""
    import numpy as np

    b = np.frombuffer(text.encode("utf-8", "replace"), np.uint8)
    step = (b == ord("[")).astype(np.int32) + (b == ord("{")) - (b == ord("]")) - (b == ord("}"))
    return int(np.cumsum(step).max(initial=0))


def compose(path, text, max_nodes=MAX_NODES, opencv_directive=True):
    """The YAML node tree of ``text`` (line numbers kept), checked against ``max_nodes``; None if empty.

    For readers that validate node by node (:mod:`stereo_ro.config`); construct values with
    :func:`construct`. ``opencv_directive``: accept OpenCV's ``%YAML:1.0`` first line (calibration
    files; a rig configuration is plain YAML).
    """
    depth = _flow_depth(text)
    if depth > MAX_FLOW_DEPTH:
        raise InputError(f"{path}: YAML nested too deeply ({depth} levels of [ ] or {{ }}; at most "
                         f"{MAX_FLOW_DEPTH})")
    loader = None
    try:
        loader = _Loader(_drop_opencv_directive(text) if opencv_directive else text)
        node = loader.get_single_node()
    except yaml.YAMLError as exc:
        raise _yaml_problem(path, exc) from None
    except RecursionError:
        raise InputError(f"{path}: YAML nested too deeply") from None
    finally:
        if loader is not None:
            loader.dispose()
    if node is not None:
        _check_size(path, node, max_nodes)
    return node


def construct(path, node, where=""):
    """The Python value of a node from :func:`compose` (safe constructor, repeated keys refused)."""
    loader = _Loader("")
    try:
        return loader.construct_object(node, deep=True)
    except yaml.YAMLError as exc:
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        mark = getattr(exc, "problem_mark", None) or node.start_mark
        raise InputError(f"{path}:{mark.line + 1}: {where}{': ' if where else ''}{problem}") from None
    except RecursionError:
        raise InputError(f"{path}:{node.start_mark.line + 1}: {where}: nested too deeply") from None
    finally:
        loader.dispose()


def load(path, text, max_nodes=MAX_NODES):
    """The Python value of a YAML text, bounded and strict (module notes); None for an empty document."""
    node = compose(path, text, max_nodes)
    return None if node is None else construct(path, node)


def load_mapping(path, text, max_nodes=MAX_NODES):
    """:func:`load` of a document that must be a mapping at the top level."""
    data = load(path, text, max_nodes)
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected a YAML mapping at the top level, got {type(data).__name__}")
    return data
