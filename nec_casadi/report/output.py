"""Output files of every command: standard JSON, atomic writes and output paths checked first.

- :func:`json_text`: standard JSON only (RFC 8259): a NaN or infinite number is written
  as ``null`` ("undefined", e.g. a translation error when the true translation is zero),
  the same in every command; numpy scalars and arrays become plain numbers and lists.
- :func:`write_text_atomic` / :func:`write_json_atomic`: a temporary file in the same
  folder, then ``os.replace``; the temporary file is removed on any error (Ctrl-C
  included), so a failure never leaves a partial or a ``.tmp`` file behind.
- :func:`check_output_file` / :func:`check_output_dir`: an unusable output path (missing
  parent folder, parent is a file, not writable, a pseudo file system such as /proc) is
  an :class:`~nec_casadi.errors.InputError` raised *before* the work starts.

References: none (file handling; the paper's quantities are written unchanged).
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

from nec_casadi.errors import InputError

PSEUDO_FILE_SYSTEMS = ("/proc", "/sys", "/dev")
PRETTY_MAX_CHARS = 10**6  # compact length above which json_text indents only the top level


def standard(obj):
    """``obj`` with every non-finite float replaced by None and numpy values made plain."""
    if isinstance(obj, dict):
        return {str(k): standard(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [standard(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return standard(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        return v if math.isfinite(v) else None
    return obj


def json_text(obj, indent: int | None = None) -> str:
    """Standard JSON text of ``obj`` (no NaN or Infinity literals: those become null); a value JSON cannot
    hold (a set, an object, a cycle, an integer of more than 4300 digits) is an InputError naming its type.

    With ``indent``, a text of at most :data:`PRETTY_MAX_CHARS` is indented throughout (json's pure-Python
    encoder); a longer one (a tracks file of 10^5 points) only at the top level, each value compact (json's
    C encoder: 4 s for 10^6 points, was 18 s). Numbers are the same ``float.__repr__`` either way.
    """
    return "".join(json_chunks(obj, indent))


def json_chunks(obj, indent: int | None = None) -> list[str]:
    """:func:`json_text` in pieces (a large value is written without copying it into one string)."""
    parts = _top_level_parts(obj)
    if parts is None:
        text = _compact(obj)
        pretty = indent is not None and len(text) <= PRETTY_MAX_CHARS
        return [_encode(obj, indent) if pretty else text]
    if indent is not None and sum(len(k) + len(v) for k, v in parts) <= PRETTY_MAX_CHARS:
        return [_encode(obj, indent)]
    pad = "\n" + " " * indent if indent is not None else ""
    chunks = ["{"]
    for k, v in parts:
        chunks += [pad, k, ": ", v, "," if pad else ", "]
    chunks[-1] = "\n}" if pad else "}"
    return chunks


def _top_level_parts(obj) -> list[tuple[str, str]] | None:
    """(JSON key, compact JSON value) of a non-empty dict with string keys; None for any other value."""
    if not (isinstance(obj, dict) and obj and all(isinstance(k, str) for k in obj)):
        return None
    return [(json.dumps(k), _compact(v)) for k, v in obj.items()]


def _compact(obj) -> str:
    """Compact standard JSON of ``obj``: json's C encoder on ``obj`` as it is, or, when that refuses it (a NaN,
    a set, a cycle, a huge integer), on :func:`standard` (``obj``), whose failure is the InputError."""
    try:
        return _FAST.encode(obj)
    except (TypeError, ValueError, RecursionError):
        return _encode(obj, None)


def _numpy_value(o):
    """The ``default`` of :data:`_FAST`: a numpy array or scalar made plain; anything else refused."""
    if isinstance(o, (np.ndarray, np.generic)):
        return standard(o)
    raise TypeError(f"Object of type {type(o).__name__} is not JSON serializable")


def _encode(obj, indent: int | None) -> str:
    """json.dumps of :func:`standard` (``obj``), its failures as InputError."""
    try:
        return json.dumps(standard(obj), indent=indent, allow_nan=False)
    except RecursionError:
        raise InputError("cannot write as JSON: a value that contains itself or is nested too deep") from None
    except (TypeError, ValueError) as exc:  # json's own messages: "Object of type set is not JSON serializable"
        raise InputError(f"cannot write as JSON: {str(exc).split(';')[0]}") from None


_FAST = json.JSONEncoder(allow_nan=False, default=_numpy_value)  # no indent: json's C encoder


def write_text_atomic(path: str | Path, text: str | None = None, writer: Callable[[Path], None] | None = None) -> None:
    """Write ``text`` (or call ``writer(temporary_path)``) then rename onto ``path``.

    The temporary file lives in the destination folder (same file system, so the
    rename is atomic) and is removed on any error, KeyboardInterrupt included.
    """
    path = Path(path)
    try:
        fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent or ".")
    except OSError as exc:
        raise InputError(f"cannot write {path}: {exc.strerror or exc}") from None
    tmp = Path(name)
    try:
        os.chmod(tmp, 0o666 & ~current_umask())  # mkstemp makes 0600: give the usual mode
        with os.fdopen(fd, "w") as fh:
            if text is not None:
                fh.write(text)
        if writer is not None:
            writer(tmp)
        os.replace(tmp, path)
    except BaseException as exc:
        tmp.unlink(missing_ok=True)
        if isinstance(exc, OSError):
            raise InputError(f"cannot write {path}: {exc.strerror or exc}") from None
        raise


def current_umask() -> int:
    """The process umask (read by setting and restoring it)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def write_json_atomic(path: str | Path, obj, indent: int = 1) -> None:
    """Standard JSON (see :func:`json_text`) written atomically; the text is made before any file is touched,
    so a value JSON cannot hold is an InputError that leaves no file and an existing ``path`` as it was."""
    chunks = json_chunks(obj, indent=indent) + ["\n"]

    def write(tmp: Path) -> None:
        with open(tmp, "w") as fh:
            fh.writelines(chunks)

    write_text_atomic(path, writer=write)


def _pseudo(path: Path) -> bool:
    s = str(path)
    return any(s == p or s.startswith(p + "/") for p in PSEUDO_FILE_SYSTEMS)


def _writable_folder(folder: Path, option: str, target: Path) -> None:
    if not folder.exists():
        raise InputError(f"{option} {target}: folder {folder} does not exist")
    if not folder.is_dir():
        raise InputError(f"{option} {target}: {folder} is not a folder")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise InputError(f"{option} {target}: folder {folder} is not writable")


def check_output_file(path: str | Path | None, option: str = "--out") -> Path | None:
    """Check that a file can be written at ``path`` (before any work); None passes."""
    if path is None:
        return None
    target = Path(path)
    full = Path(os.path.abspath(target))
    if _pseudo(full):
        raise InputError(f"{option} {target}: cannot write under /{full.parts[1]}")
    if full.is_dir():
        raise InputError(f"{option} {target} is a folder, not a file")
    if str(path).endswith(("/", os.sep)):  # Path drops the slash: "out/" would be written as the file "out"
        raise InputError(f"{option} {path} names a folder (it ends in a slash), not a file")
    if full.exists() and not os.access(full, os.W_OK):
        raise InputError(f"{option} {target} exists and is not writable")
    _writable_folder(full.parent, option, target)
    return target


def check_output_dir(path: str | Path, option: str = "--out", create_parents: bool = True) -> Path:
    """Check that ``path`` is, or can be created as, a writable folder (before any work).

    With ``create_parents`` the closest existing ancestor must be a writable folder
    (``mkdir -p`` semantics); without it the parent itself must exist.
    """
    target = Path(path)
    full = Path(os.path.abspath(target))
    if _pseudo(full):
        raise InputError(f"{option} {target}: cannot write under /{full.parts[1]}")
    if full.exists():
        if not full.is_dir():
            raise InputError(f"{option} {target} exists and is not a folder")
        if not os.access(full, os.W_OK | os.X_OK):
            raise InputError(f"{option} {target}: folder is not writable")
        return target
    parent = full.parent
    if create_parents:
        while not parent.exists() and parent != parent.parent:
            parent = parent.parent
    _writable_folder(parent, option, target)
    return target
