"""The one output policy: what a command may write where, and how it writes it.

* :func:`check_outputs` runs before any work: it refuses (:class:`InputError`, one line) an output
  that exists (unless ``overwrite``), one equal to or inside an input (or holding one), two
  outputs on one path, a file where a folder is meant or the other way round, and a place we
  cannot write to.
* :func:`atomic_path` writes everything to a temporary name of our own beside the target and
  renames it into place when complete; a folder is replaced only with ``overwrite`` and only once
  the new one is whole (``renameat2(RENAME_EXCHANGE)`` where the file system has it).
* Temporary names carry the writer's pid (``.NAME.sl<pid>-<token>.tmp<suffix>``), so the next
  run on a target removes what a killed one left (:func:`clean_stale`) and never touches a live
  writer's files.
* :func:`write_json` is strict JSON (non-finite numbers become ``null``); :func:`write_png`
  encodes in memory and writes through Python, so no native library is handed a path.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import json
import math
import os
import re
import secrets
import shutil
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path

import numpy as np

from superlidar.errors import InputError

KINDS = ("file", "dir", "resume", "native")
"""Output kinds for :func:`check_outputs`: a file, a folder written whole, a folder a rerun
continues in (an existing one is resumed, not replaced), or a file a native library writes by
name (a Rerun recording): its path must be UTF-8."""

_TMP_RE = re.compile(r"^\.(?P<stem>.*)\.sl(?P<pid>\d+)-(?P<token>[0-9a-f]{8})\.(?P<kind>tmp|old)")
_STEM_BYTES = 180       # leaves room for our tag within NAME_MAX (255 bytes)


# --------------------------------------------------------------------------- temporary names

def _stem(name: str) -> str:
    """The target's name as it appears in its temporaries (cut to fit NAME_MAX)."""
    raw = os.fsencode(name)
    return name if len(raw) <= _STEM_BYTES else os.fsdecode(raw[:_STEM_BYTES])


def tmp_name(path: str | os.PathLike, kind: str = "tmp", suffix: str = "") -> Path:
    """A fresh temporary path of our naming beside ``path`` (nothing is created)."""
    path = Path(path)
    return path.with_name(f".{_stem(path.name)}.sl{os.getpid()}-{secrets.token_hex(4)}."
                          f"{kind}{suffix}")


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:  # a killed child not yet reaped is a zombie: it will never finish its write
        with open(f"/proc/{pid}/stat", "rb") as fh:
            return fh.read().rsplit(b")", 1)[-1].split()[0] != b"Z"
    except OSError:
        return True


def _remove(p: Path) -> None:
    if p.is_dir() and not p.is_symlink():
        shutil.rmtree(p, ignore_errors=True)
    else:
        with contextlib.suppress(FileNotFoundError):
            p.unlink()


def _stale(entry: Path) -> re.Match | None:
    m = _TMP_RE.match(entry.name)
    return m if m and not _pid_alive(int(m["pid"])) else None


def clean_stale(path: str | os.PathLike) -> int:
    """Remove the temporaries a dead run of ours left beside ``path``; returns their number.

    A ``.old`` one (a folder set aside while being replaced) goes back into place if ``path``
    is missing, so a run killed between two renames loses nothing.
    """
    path = Path(path)
    stem, n = _stem(path.name), 0
    try:
        entries = list(path.parent.iterdir())
    except OSError:
        return 0
    for entry in entries:
        m = _stale(entry)
        if m is None or m["stem"] != stem:
            continue
        if m["kind"] == "old" and not os.path.lexists(path):
            os.rename(entry, path)
        else:
            _remove(entry)
        n += 1
    return n


def clean_stale_tree(folder: str | os.PathLike) -> int:
    """Remove every temporary of a dead run of ours anywhere under ``folder`` (a resumable
    output: a dataset, a training run); returns their number."""
    folder, n = Path(folder), 0
    if not folder.is_dir():
        return 0
    for dirpath, dirnames, filenames in os.walk(folder):
        for name in list(dirnames) + filenames:
            entry = Path(dirpath) / name
            if _stale(entry) is not None:
                _remove(entry)
                n += 1
                if name in dirnames:
                    dirnames.remove(name)
    return n


# --------------------------------------------------------------------------- the checks

def _shown(path: Path) -> str:
    """A path for a message: undecodable bytes as escapes, never a crash."""
    return os.fsencode(path).decode("utf-8", "backslashreplace")


def _resolved(path: Path) -> Path:
    return Path(os.path.realpath(os.path.abspath(path)))


def _nearest_dir(path: Path, option: str) -> Path:
    """The nearest existing ancestor of ``path`` (the parent folders we would create)."""
    parent = path.parent
    while not parent.exists() and parent != parent.parent:
        if os.path.lexists(parent):   # a dangling symlink
            raise InputError(f"{option} {_shown(path)}: {_shown(parent)} is a broken link")
        parent = parent.parent
    if not parent.is_dir():
        raise InputError(f"{option} {_shown(path)}: {_shown(parent)} is not a folder")
    return parent


def _probe_writable(folder: Path, path: Path, option: str) -> None:
    """Create and remove one temporary of ours in ``folder``: the true test of writing there."""
    try:
        limit = os.pathconf(folder, "PC_NAME_MAX")
    except OSError:
        limit = 255
    if len(os.fsencode(path.name)) > limit:
        raise InputError(f"{option} {_shown(path)}: the name is longer than this file system "
                         f"allows ({limit} bytes)")
    probe = tmp_name(folder / path.name)
    try:
        fd = os.open(probe, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o600)
    except OSError as exc:
        raise InputError(f"{option} {_shown(path)}: cannot write in {_shown(folder)} "
                         f"({exc.strerror or exc})") from None
    os.close(fd)
    os.unlink(probe)


def check_outputs(outputs: Mapping[str, tuple[str | os.PathLike | None, str]],
                  inputs: Iterable[str | os.PathLike | None] = (), overwrite: bool = False) -> None:
    """Refuse, before any work, every output a command must not write.

    ``outputs`` maps an option name (for the message) to ``(path or None, kind)``, kind one of
    :data:`KINDS`. ``inputs`` are the paths the command reads. Stale temporaries of ours beside
    each output (and inside a resumable one) are removed on the way. InputError on:

    * an output that exists (an empty folder does not count; a ``resume`` folder is resumed),
      unless ``overwrite``;
    * a file where a folder is meant or a folder where a file is meant (even with ``overwrite``);
    * an output equal to or inside an input, or an input inside an output;
    * two outputs on the same path or one inside the other;
    * a parent that is not a folder or where we cannot create a file, or a name too long.
    """
    todo = [(opt, Path(p), kind) for opt, (p, kind) in outputs.items() if p is not None]
    ins = [(Path(p), _resolved(Path(p))) for p in inputs if p is not None]
    seen: list[tuple[str, Path]] = []
    for opt, path, kind in todo:
        if kind not in KINDS:
            raise ValueError(f"output kind must be one of {KINDS}, not {kind!r}")
        if str(path) == "" or path.name in ("", ".", ".."):
            raise InputError(f"{opt} {_shown(path)!r}: name a file or folder to write")
        if kind == "native":
            native_path(path, opt)
        real = _resolved(path)
        for other_opt, other in seen:
            if real == other or real.is_relative_to(other) or other.is_relative_to(real):
                raise InputError(f"{opt} {_shown(path)} and {other_opt} are the same path or "
                                 "one is inside the other; give each output its own path")
        seen.append((opt, real))
        for given, inp in ins:
            if real == inp or real.is_relative_to(inp):
                raise InputError(f"{opt} {_shown(path)} is {'the input' if real == inp else 'inside the input'} "
                                 f"{_shown(given)}; write the output elsewhere")
            if inp.is_relative_to(real):
                raise InputError(f"{opt} {_shown(path)} holds the input {_shown(given)}; "
                                 "write the output elsewhere")
        folder = _nearest_dir(path, opt)
        clean_stale(path)
        if os.path.lexists(path):
            is_dir = path.is_dir()
            if kind in ("file", "native") and is_dir:
                raise InputError(f"{opt} {_shown(path)} is a folder; name a file")
            if kind in ("dir", "resume") and not is_dir:
                raise InputError(f"{opt} {_shown(path)} is a file; name a folder")
            if kind == "resume":
                clean_stale_tree(path)
            elif not overwrite and not (is_dir and not any(path.iterdir())):
                raise InputError(f"{opt} {_shown(path)} exists; pass --overwrite to replace it "
                                 "(it is kept until the new one is complete)")
            _probe_writable(path if kind == "resume" else path.parent, path, opt)
        else:
            _probe_writable(folder, path, opt)


def native_path(path: str | os.PathLike, option: str = "output") -> str:
    """``path`` as a str a native library can take (UTF-8), or InputError saying why not."""
    text = os.fspath(path)
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        raise InputError(f"{option} {_shown(Path(path))}: this file is written by a library that "
                         "takes UTF-8 paths only; choose a name without undecodable bytes") from None
    return text


# --------------------------------------------------------------------------- atomic writes

_RENAME_EXCHANGE = 2


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths in one step (Linux ``renameat2``); False where it is not available."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    at_fdcwd = -100
    if fn(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), os.fsdecode(os.fsencode(a)))


def _replace_dir(new: Path, path: Path) -> None:
    """Put folder ``new`` at ``path`` (an existing folder), the old one kept until then."""
    if _exchange(new, path):
        _remove(new)                   # ``new`` now names the old folder
        return
    aside = tmp_name(path, "old")      # a kill between the renames: clean_stale puts it back
    os.rename(path, aside)
    os.rename(new, path)
    _remove(aside)


def _commit(tmp: Path, path: Path, overwrite: bool) -> None:
    new_dir, old_dir = tmp.is_dir(), path.is_dir() and not path.is_symlink()
    if not os.path.lexists(path):
        os.replace(tmp, path)
        return
    if new_dir != path.is_dir():
        raise InputError(f"{_shown(path)} is a {'file' if new_dir else 'folder'}; "
                         f"not replaced by a {'folder' if new_dir else 'file'}")
    if not new_dir:
        os.replace(tmp, path)          # a file: one atomic rename
        return
    if old_dir and not any(path.iterdir()):
        os.rmdir(path)                 # an empty folder holds nothing to lose
        os.replace(tmp, path)
        return
    if not overwrite:
        raise InputError(f"{_shown(path)} exists; pass --overwrite to replace it")
    _replace_dir(tmp, path)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str | None = None, overwrite: bool = False):
    """Yield a temporary path beside ``path``; rename it to ``path`` if the block succeeds.

    Works for files and for folders (a bag directory). A file replaces an existing file (one
    atomic rename; :func:`check_outputs` decides up front whether the user's may be replaced).
    A folder replaces an existing non-empty folder only with ``overwrite``, and only when
    complete. A file never replaces a folder nor a folder a file. The temporary is removed if
    the block raises; a killed run's is removed by the next one (:func:`clean_stale`).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    clean_stale(path)
    tmp = tmp_name(path, suffix=path.suffix if suffix is None else suffix)
    try:
        yield tmp
        _commit(tmp, path, overwrite)
    finally:
        if os.path.lexists(tmp):
            _remove(tmp)


def has_progress(path: Path) -> bool:
    """Does a build folder hold a completed piece (a ``.progress/*.json`` record besides the
    build's ``config.json``)?"""
    return any(p.name != "config.json" for p in (path / ".progress").glob("*.json"))


@contextlib.contextmanager
def resumable_dir(path: str | os.PathLike, has_work: Callable[[Path], bool] = has_progress):
    """A folder a build fills piece by piece and a rerun resumes: if the block fails while
    ``has_work(path)`` is False (nothing complete in it) and the folder did not exist before,
    it is removed again, so a refused or failed first build leaves nothing behind."""
    path = Path(path)
    fresh = not os.path.lexists(path)
    try:
        yield path
    except BaseException:
        if fresh and path.is_dir() and not path.is_symlink() and not has_work(path):
            shutil.rmtree(path, ignore_errors=True)
        raise


def resumable_build(arg: str = "out", has_work: Callable[[Path], bool] = has_progress):
    """Decorator: run a builder inside :func:`resumable_dir` of its argument ``arg``."""
    import functools
    import inspect

    def wrap(fn):
        sig = inspect.signature(fn)

        @functools.wraps(fn)
        def build(*args, **kwargs):
            with resumable_dir(sig.bind(*args, **kwargs).arguments[arg], has_work):
                return fn(*args, **kwargs)
        return build
    return wrap


def write_bytes(path: str | os.PathLike, data: bytes) -> None:
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(data)


def save_npz(path: str | os.PathLike, compressed: bool = True, **arrays: np.ndarray) -> None:
    """``np.savez(_compressed)`` through a temporary file and a rename."""
    with atomic_path(path, suffix=".npz") as tmp, open(tmp, "wb") as fh:
        (np.savez_compressed if compressed else np.savez)(fh, **arrays)


def write_text(path: str | os.PathLike, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8", errors="surrogateescape")


def png_bytes(image: np.ndarray) -> bytes:
    """PNG encoding of a uint8/uint16 (H, W) or (H, W, 3) BGR image, in memory."""
    import cv2

    ok, buf = cv2.imencode(".png", np.ascontiguousarray(image))
    if not ok:
        raise ValueError(f"cannot encode a {image.dtype} {image.shape} image as PNG")
    return buf.tobytes()


def write_png(path: str | os.PathLike, image: np.ndarray) -> None:
    """A PNG written through Python (any path the OS takes), atomically."""
    write_bytes(path, png_bytes(image))


def json_ready(obj):
    """``obj`` with numpy scalars and arrays as Python values and non-finite floats as None."""
    if isinstance(obj, dict):
        return {(k if isinstance(k, str) else str(json_ready(k))): json_ready(v)
                for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_ready(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_ready(obj.tolist())
    if isinstance(obj, np.generic):
        return json_ready(obj.item())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, os.PathLike):
        return _shown(Path(obj))
    return obj


def dumps_json(obj, **kwargs) -> str:
    """Strict JSON (``null`` for NaN/inf, never a bare ``NaN``) of ``obj``."""
    return json.dumps(json_ready(obj), allow_nan=False, **kwargs)


def write_json(path: str | os.PathLike, obj, indent: int = 2) -> None:
    write_text(path, dumps_json(obj, indent=indent, sort_keys=False) + "\n")
