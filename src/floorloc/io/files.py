"""The one place floorloc writes a user's files: checks before a command starts, and writes that leave
either the whole new file or what was there; and the one reader of a user's text files (``read_text``).

What a target path is decides how it is written:

regular file, or a new path
    Written to a temporary file in the same folder (``.NAME.PID.RANDOM.tmp``), flushed and fsynced, then
    ``os.replace``\\ d into place: a reader never sees half a file, and a failed write leaves the old one.
    An existing file keeps its permission bits.
symbolic link
    Written *through*: the file it points to is replaced as above; the link itself stays a link.
FIFO, character device (``/dev/null``, a terminal), or a link through ``/proc`` (``/dev/stdout``, ``/dev/fd/N``)
    Streamed to: opened for appending and written, never renamed over.  (Renaming over ``/dev/stdout`` once
    replaced the link with a regular file.)
anything else (a directory, a block device, a socket), or a read-only file
    Refused, with one line naming the path.

Folders.  A command that fills a folder (``--out DIR``) creates it, missing parents included; a command that
writes one file (``--out FILE``) needs the file's folder to exist, as a shell redirection does: a missing
folder there is usually a typing mistake, and is reported before any work starts.

Inputs.  A text input (a config, a recording, a TUM file) must be a regular file or a FIFO: a directory, a
character device (``/dev/zero``, ``/dev/urandom``, a terminal), a block device or a socket is refused before it
is opened, and content that is not UTF-8 text (a NUL byte, a byte UTF-8 has no use for) is refused at the
first chunk that holds it, so a stream of binary bytes is never read until memory runs out.

A file filled over a run (an MCAP file written as the frames come: ``open_staged``) follows the same rules: it is
staged beside a regular target and renamed into place only when the run has finished it, streamed to a FIFO or
device, and a write that fails (a full disk) is reported with the file's name, never half put in place.

Every failure is a ``FloorlocError`` (or the subclass the caller passes as ``error``) with one line that names
the path; no ``OSError`` leaves this module.

One module of about 950 lines: the checks before a command starts, the writes and the reads share one
reading of what a path is (``_plan``, ``_not_readable``) and one wording of why it cannot be used (``_why``);
split in two, each half would import the other's internals.
"""

from __future__ import annotations

import codecs
import contextlib
import errno
import logging
import os
import re
import secrets
import shutil
import stat
import sys
import time
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import BinaryIO

from floorloc.errors import FloorlocError

__all__ = [
    "AppendLog",
    "StagedFile",
    "check_input_file",
    "check_output_dir",
    "check_output_file",
    "open_append",
    "open_staged",
    "read_text",
    "write_files",
    "write_text",
    "write_tree",
    "write_with",
]

log = logging.getLogger(__name__)

_REPLACE, _STREAM, _FD = "replace", "stream", "fd"
#: A process's descriptor folder, as realpath gives it (``/proc/self/fd`` -> ``/proc/<pid>/fd``).
_FD_DIR = re.compile(r"/proc/(\d+)(?:/task/\d+)?/fd")
#: Symbolic links followed before a path is refused as a loop (Linux's own limit).
_MAX_LINKS = 40
#: Bytes of an input read (and checked to be text) at a time [B].
_READ_CHUNK = 1 << 20
#: Bytes read back from a log's end at a time, looking for the end of its last whole line [B].
_TAIL_CHUNK = 1 << 16


# ----------------------------------------------------------------------------- checks before work


def check_output_file(
    path: str | os.PathLike | None,
    option: str | None = None,
    inputs: Iterable[str | os.PathLike | None] = (),
    outputs: Mapping[str, str | os.PathLike | None] | None = None,
) -> Path | None:
    """Refuse, before any work, a file a command could not write.  ``None`` (an option not given) passes.

    path: the file a command will write with ``write_text``/``write_with``/``open_append``/``open_staged``;
    option: the option that named it, for the message (``--out``).
    Raises FloorlocError with one line, e.g. ``--out /ro/x.tum: folder /ro is not writable``, when the
    folder does not exist, is not a folder or is not writable, or the target is a directory, a read-only
    file, a block device or a socket, or is one of the command's ``inputs`` (writing it would destroy what
    the command reads), or is the same file as another of its outputs (``outputs``: option -> path, e.g.
    ``{"--out": out}``; one would be written over the other; a character device such as ``/dev/null`` may
    take both).  Returns the path.
    """
    if path is None:
        return None
    label = _label(path, option)
    _check_not_an_input(Path(path), label, inputs)
    _check_not_another_output(Path(path), label, outputs or {})
    _check_file(Path(path), label, subject=None)
    return Path(path)


def _check_not_another_output(path: Path, label: str, outputs: Mapping) -> None:
    """FloorlocError when path names the same file as another output (existing or not)."""
    for other_option, other in outputs.items():
        if other is None:
            continue
        try:
            same = os.path.samefile(path, other)
            device = same and stat.S_ISCHR(os.stat(path).st_mode)
        except OSError:  # one does not exist yet: the same file if the same path once links are followed
            same = os.path.realpath(path) == os.path.realpath(other)
            device = False
        if same and not device:
            raise FloorlocError(f"{label}: is also {other_option}; give each output its own file")


def _check_not_an_input(path: Path, label: str, inputs) -> None:
    """FloorlocError when path is (a link to) one of inputs: the output would overwrite what is read."""
    for given in inputs:
        if given is None:
            continue
        try:
            same = os.path.samefile(path, given)
        except OSError:  # one of them does not exist (yet): not the same file
            same = False
        if same:
            raise FloorlocError(f"{label}: is {os.fspath(given)}, which this command reads; give another file")


def check_output_dir(
    path: str | os.PathLike | None, option: str | None = None, files: Iterable[str] = ()
) -> Path | None:
    """Refuse, before any work, a folder a command could not fill.  ``None`` (an option not given) passes.

    path: the folder, created later (missing parents too) if it does not exist;
    option: the option that named it (``--out``);
    files: the names the command will write in it, relative (``"run/frames.csv"``): each existing one is
    checked as ``check_output_file`` checks, and each existing folder on the way must be a writable folder.
    Nothing is created.  Raises FloorlocError with one line (``--out d: d/run/frames.csv is a directory,
    expected a file``).  Returns the path.
    """
    if path is None:
        return None
    label = _label(path, option)
    folder = Path(path)
    if os.path.lexists(folder) and not folder.exists():
        raise FloorlocError(f"{label}: is a broken symbolic link")
    if not folder.exists():
        _check_ancestor(folder, label)
        return folder
    if not folder.is_dir():
        raise FloorlocError(f"{label}: is a file, expected a folder")
    if not _dir_writable(folder):
        raise FloorlocError(f"{label}: folder is not writable")
    for name in files:
        target = folder / name
        parent = target.parent
        if not parent.exists():  # made later: its nearest existing folder must take it
            _check_ancestor(parent, label)
            continue
        _check_file(target, label, subject=str(target))
    return folder


def _check_file(target: Path, label: str, subject: str | None) -> None:
    who = f"{label}: {subject} " if subject else f"{label}: "
    try:
        kind, where = _plan(target)
    except _Refused as why:
        raise FloorlocError(f"{who}{why}") from None
    if kind != _REPLACE:
        if not os.access(target, os.W_OK):
            raise FloorlocError(f"{who}is not writable")
        return
    folder = Path(os.path.dirname(where) or ".")
    if not folder.exists():
        raise FloorlocError(f"{label}: folder {folder} does not exist")
    if not folder.is_dir():
        raise FloorlocError(f"{label}: {folder} is not a folder")
    if not _dir_writable(folder):
        raise FloorlocError(f"{label}: folder {folder} is not writable")


def _check_ancestor(path: Path, label: str) -> None:
    """A folder to be made: its nearest existing ancestor must be a writable folder."""
    anc = path.parent
    while not anc.exists() and anc != anc.parent:
        if os.path.lexists(anc):
            raise FloorlocError(f"{label}: {anc} is a broken symbolic link")
        anc = anc.parent
    if not anc.is_dir():
        raise FloorlocError(f"{label}: {anc} is not a folder")
    if not _dir_writable(anc):
        raise FloorlocError(f"{label}: folder {anc} is not writable")


def _dir_writable(folder: Path) -> bool:
    """Whether a file can be made in ``folder``: the permission bits, then a real try.

    The try is needed because root passes every permission check yet cannot make a file in ``/proc``,
    and a read-only bind mount is not always reported by ``os.access``.  The probe is removed at once.
    """
    if not os.access(folder, os.W_OK | os.X_OK):
        return False
    probe = folder / f".floorloc-probe.{os.getpid()}.{secrets.token_hex(4)}"
    try:
        fd = os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except OSError:
        return False
    os.close(fd)
    with contextlib.suppress(OSError):
        os.unlink(probe)
    return True


def _label(path, option) -> str:
    return f"{option} {path}" if option else str(path)


# ----------------------------------------------------------------------------- reading


def check_input_file(
    path: str | os.PathLike, error: Callable[[str], Exception] = FloorlocError, what: str = "a text file"
) -> Path:
    """Refuse, without opening it, an input that is not a file text can be read from.

    path: the input (a symbolic link is followed); what: what it should be, for the message (``a TOML file``);
    error: the FloorlocError class (or any callable message -> exception) raised with one line naming the path:
    ``x.toml: no such file``, ``/dev/zero: is a character device, expected a TOML file``.  A regular file or a
    FIFO (``<(...)`` of a shell) passes; a character device is never opened (opening a serial port can reset
    a board).  Returns the path.
    """
    why = _input_problem(path, what)
    if why:
        raise error(f"{os.fspath(path)}: {why}")
    return Path(path)


def _input_problem(path, what: str) -> str | None:
    try:
        st = os.stat(path)
    except (FileNotFoundError, NotADirectoryError):
        return "no such file"
    except OSError as exc:
        return f"cannot read ({exc.strerror or exc})"
    return _not_readable(st.st_mode, what)


def _not_readable(mode: int, what: str) -> str | None:
    """Why a file of this mode is not an input, or None for a regular file or a FIFO."""
    if stat.S_ISREG(mode) or stat.S_ISFIFO(mode):
        return None
    if stat.S_ISDIR(mode):
        return f"is a directory, expected {what}"
    kind = (
        "a character device"
        if stat.S_ISCHR(mode)
        else "a block device"
        if stat.S_ISBLK(mode)
        else "a socket"
        if stat.S_ISSOCK(mode)
        else "not a regular file"
    )
    return f"is {kind}, expected {what}"


def read_text(
    path: str | os.PathLike,
    error: Callable[[str], Exception] = FloorlocError,
    what: str = "a text file",
    limit: int | None = None,
) -> str:
    """A text input's contents (UTF-8; a byte-order mark, as Excel and Windows editors write, is dropped).

    What ``check_input_file`` refuses is refused first; the content is read in chunks of ``_READ_CHUNK`` bytes
    and refused at the first chunk that is not text: a NUL byte (``/dev/zero``, an image, a compressed file)
    or bytes that are not UTF-8 (``/dev/urandom``), naming the byte's offset.  Every failure is ``error`` with
    one line naming the path.
    limit: read only the first ``limit`` bytes [B] (a header to check before a file that may be huge is read
    whole); a character cut at the limit is left out.
    """
    src = os.fspath(path)
    check_input_file(path, error, what)
    decoder = codecs.getincrementaldecoder("utf-8-sig")()
    parts: list[str] = []
    offset = 0
    try:
        with open(path, "rb") as fh:
            why = _not_readable(os.fstat(fh.fileno()).st_mode, what)  # replaced since the check
            if why:
                raise error(f"{src}: {why}")
            while chunk := fh.read(_READ_CHUNK if limit is None else min(_READ_CHUNK, limit - offset)):
                nul = chunk.find(b"\0")
                if nul >= 0:
                    raise error(f"{src}: not text (a NUL byte at byte {offset + nul:,}), expected {what}")
                try:
                    parts.append(decoder.decode(chunk))
                except UnicodeDecodeError as exc:
                    raise error(f"{src}: not UTF-8 text ({_bad_byte(chunk, exc, offset)}), expected {what}") from None
                offset += len(chunk)
            if limit is not None and offset >= limit:
                return "".join(parts)
            try:
                parts.append(decoder.decode(b"", final=True))
            except UnicodeDecodeError:
                raise error(f"{src}: not UTF-8 text (it ends inside a character), expected {what}") from None
    except IsADirectoryError:
        raise error(f"{src}: is a directory, expected {what}") from None
    except FileNotFoundError:
        raise error(f"{src}: no such file") from None
    except OSError as exc:
        raise error(f"{src}: cannot read ({exc.strerror or exc})") from None
    return "".join(parts)


def _bad_byte(chunk: bytes, exc: UnicodeDecodeError, offset: int) -> str:
    """'byte 1,234 is 0xff': the first byte a UTF-8 decoder refused in ``chunk``, read from ``offset``.

    The decoder's bytes (``exc.object``) may begin with an unfinished character kept from the chunk before."""
    data = exc.object
    at = offset - (len(data) - len(chunk)) + exc.start
    return f"byte {at:,} is 0x{data[exc.start]:02x}"


# ----------------------------------------------------------------------------- what a path is


class _Refused(Exception):
    """A target that cannot be written; the text completes ``<path> ...``."""


def _plan(path: Path) -> tuple[str, str | int]:
    """How to write ``path``: (``"replace"``, the real file to replace), (``"stream"``, the path to open)
    or (``"fd"``, one of this process's descriptors to write to).

    Follows the last component's symbolic links by hand, so that a link is written through (its target
    replaced), and a link that lives in /proc (``/dev/stdout -> /proc/self/fd/1``) is recognized as a
    descriptor, not a file to replace.  This process's own descriptor is written to directly, not
    reopened: a stdout redirected to a file then keeps one file offset for the command's messages and
    the data.  Raises _Refused.
    """
    cur = os.fspath(path)
    for _ in range(_MAX_LINKS):
        where = os.path.realpath(os.path.dirname(cur) or ".")
        if _FD_DIR.fullmatch(where):  # /proc/<pid>/fd/N, open or not
            return _descriptor(path, where, os.path.basename(cur))
        if not os.path.islink(cur):
            break
        if where.startswith("/proc/"):  # another "magic" link: its text need not be a path
            return _descriptor(path, where, os.path.basename(cur))
        cur = os.path.join(os.path.dirname(cur), os.readlink(cur))  # not normalized: ".." after a linked folder
    else:
        raise _Refused("is a loop of symbolic links")
    try:
        st = os.stat(cur)
    except (FileNotFoundError, NotADirectoryError):  # a new file (whose folder the writer reports on)
        return _REPLACE, cur
    except OSError as exc:
        raise _Refused(f"cannot be examined ({exc.strerror or exc})") from None
    mode = st.st_mode
    if stat.S_ISREG(mode):
        if not os.access(cur, os.W_OK):
            raise _Refused("is read-only")
        return _REPLACE, cur
    if stat.S_ISFIFO(mode) or stat.S_ISCHR(mode):
        return _STREAM, cur
    raise _Refused(_not_writable(mode))


def _planned(path, error) -> tuple[str, str, str | int]:
    """(the path as shown, ``_plan``'s kind and where) of an output, or ``error`` naming it when refused."""
    shown = os.fspath(path)
    try:
        kind, where = _plan(Path(path))
    except _Refused as why:
        raise error(f"{shown}: {why}") from None
    return shown, kind, where


def _descriptor(path: Path, link_dir: str, name: str) -> tuple[str, str | int]:
    """A link in /proc: this process's descriptor (``/proc/<pid>/fd/N``) or another path to stream to."""
    own = _FD_DIR.fullmatch(link_dir)
    try:
        if own and int(own.group(1)) == os.getpid() and name.isdigit():
            fd = int(name)
            st = os.fstat(fd)
        else:
            fd = None
            st = os.stat(path)
    except (FileNotFoundError, OSError) as exc:
        if isinstance(exc, FileNotFoundError) or exc.errno == errno.EBADF:
            raise _Refused("is a link to a descriptor that is not open") from None
        raise _Refused(f"cannot be examined ({exc.strerror or exc})") from None
    if not (stat.S_ISREG(st.st_mode) or stat.S_ISFIFO(st.st_mode) or stat.S_ISCHR(st.st_mode)):
        raise _Refused(_not_writable(st.st_mode))
    return (_FD, fd) if fd is not None else (_STREAM, os.fspath(path))


def _not_writable(mode: int) -> str:
    if stat.S_ISDIR(mode):
        return "is a directory, expected a file"
    kind = "a block device" if stat.S_ISBLK(mode) else "a socket" if stat.S_ISSOCK(mode) else "not a regular file"
    return f"is {kind}; cannot write a file there"


def _open_stream(kind: str, where: str | int, mode: str, **kw):
    """A file object on a stream target; for one of our descriptors a duplicate (closing it keeps ours)."""
    if kind == _FD:
        _flush_std(where)
        return os.fdopen(os.dup(where), mode.replace("a", "w"), **kw)  # fdopen neither truncates nor seeks
    return open(where, mode, **kw)


def _flush_std(fd: int) -> None:
    """What Python buffered for stdout or stderr, when that is descriptor ``fd``, goes first, in order."""
    for std in (sys.stdout, sys.stderr):
        with contextlib.suppress(AttributeError, OSError, ValueError):
            if std is not None and std.fileno() == fd:
                std.flush()


# ----------------------------------------------------------------------------- writing


def write_text(path: str | os.PathLike, text: str, error: type[FloorlocError] = FloorlocError) -> None:
    """Write ``text`` (UTF-8, ``\\n`` line ends) to ``path``: atomically for a file, streamed to a FIFO or device.

    error: the FloorlocError subclass raised (one line naming the path) if it cannot be written.
    """
    data = text.encode("utf-8")
    write_with(path, lambda fh: fh.write(data), error)


def write_with(
    path: str | os.PathLike, write: Callable[[BinaryIO], object], error: type[FloorlocError] = FloorlocError
) -> None:
    """Let ``write(fh)`` fill ``path`` through a binary file object, atomically (see the module docstring).

    For a file, ``write`` fills a temporary file that replaces the target only once ``write`` returned and
    the data is on disk: if ``write`` raises, nothing is left and the exception goes on.  A FIFO or device
    is streamed to directly.  An OSError becomes ``error`` with one line naming the path.
    """
    shown, kind, where = _planned(path, error)
    if kind != _REPLACE:
        _stream(kind, where, write, error, shown)
        return
    staged = _Stage(error)
    try:
        staged.add(where, write, shown)
        staged.commit()
    finally:
        staged.discard()


def write_tree(
    folder: str | os.PathLike, files: Mapping[str, str | bytes], error: type[FloorlocError] = FloorlocError
) -> None:
    """Write several files into ``folder`` as one piece, as far as a file system allows.

    files: relative name (``"run/frames.csv"``) -> text (UTF-8) or bytes.
    A new folder (missing parents too) is filled under a temporary name beside it and renamed into place:
    it appears whole or not at all.  Into an existing folder every file is first written to a temporary
    name beside its target, and only when all are written are they renamed over the old ones (FIFOs and
    devices, which cannot be staged, are streamed to just before the renames); a failure before that leaves
    the folder as it was.  Raises ``error`` with one line naming the path.
    """
    folder = Path(folder)
    blobs = {name: data.encode("utf-8") if isinstance(data, str) else bytes(data) for name, data in files.items()}
    for name in blobs:
        if Path(name).is_absolute() or ".." in Path(name).parts:
            raise ValueError(f"write_tree: {name!r} is not a plain relative name")
    if os.path.lexists(folder) and not folder.exists():
        raise error(f"{folder}: is a broken symbolic link")
    if not folder.exists():
        _write_new_tree(folder, blobs, error)
        return
    if not folder.is_dir():
        raise error(f"{folder}: exists and is not a folder")
    made: list[Path] = []
    staged = _Stage(error)
    try:
        for name, data in blobs.items():
            target = folder / name
            made += _make_parents(target.parent, folder, error)
            try:
                kind, where = _plan(target)
            except _Refused as why:
                raise error(f"{target}: {why}") from None
            if kind != _REPLACE:
                staged.stream(kind, where, _writer(data), str(target))
            else:
                staged.add(where, _writer(data), str(target))
        staged.commit()
    except BaseException:
        staged.discard()
        for d in reversed(made):
            _rmdir_quietly(d)
        raise
    staged.discard()


def write_files(files: Mapping[str | os.PathLike, str | bytes], error: type[FloorlocError] = FloorlocError) -> None:
    """Write several files, each anywhere (a PNG and a JSON beside it), as one piece as far as a file system allows.

    files: path -> text (UTF-8) or bytes.  Each regular file (or new path) is first written to a temporary file
    beside it and fsynced; FIFOs and devices, which cannot be staged, are streamed to next; only then are the
    temporary files renamed into place.  A failure before the renames (a full disk, a device that refuses the
    data) leaves every regular target as it was and no temporary file.  Raises ``error`` naming the path.
    """
    plans = []
    for path, data in files.items():
        try:
            plans.append((os.fspath(path), _plan(Path(path)), data.encode("utf-8") if isinstance(data, str) else data))
        except _Refused as why:
            raise error(f"{os.fspath(path)}: {why}") from None
    staged = _Stage(error)
    try:
        for shown, (kind, where), data in plans:
            if kind != _REPLACE:
                staged.stream(kind, where, _writer(data), shown)
            else:
                staged.add(where, _writer(data), shown)
        staged.commit()
    finally:
        staged.discard()


def _write_new_tree(folder: Path, blobs: Mapping[str, bytes], error) -> None:
    parent = folder.parent
    made = []
    tmp = None
    try:
        made = _make_parents(parent, None, error)
        tmp = parent / f".{folder.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp"
        os.mkdir(tmp)
        for name, data in blobs.items():
            path = tmp / name
            path.parent.mkdir(parents=True, exist_ok=True)
            with open(path, "xb") as fh:
                fh.write(data)
                fh.flush()
                os.fsync(fh.fileno())
        os.rename(tmp, folder)
        tmp = None
        _fsync_dir(parent)
    except OSError as exc:
        raise error(f"{folder}: cannot write ({exc.strerror or exc})") from None
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
            for d in reversed(made):
                _rmdir_quietly(d)


def _make_parents(folder: Path, root: Path | None, error) -> list[Path]:
    """Make ``folder`` and its missing parents; returns those made, outermost first (to undo a failure)."""
    missing = []
    p = folder
    while not p.exists() and p != root and p != p.parent:
        missing.append(p)
        p = p.parent
    if p.exists() and not p.is_dir():
        raise error(f"{p}: is not a folder")
    made = []
    for d in reversed(missing):
        try:
            os.mkdir(d)
        except OSError as exc:
            for m in reversed(made):
                _rmdir_quietly(m)
            raise error(f"{d}: cannot make the folder ({exc.strerror or exc})") from None
        made.append(d)
    return made


def _writer(data: bytes) -> Callable[[BinaryIO], object]:
    return lambda fh: fh.write(data)


def _temporary_beside(target: str, shown: str, error) -> tuple[str, int]:
    """(path, fd) of a new temporary file beside ``target``, with the target's permission bits where it exists
    (else the umask's): what is written there is renamed over the target once whole."""
    folder, name = os.path.split(target)
    tmp = os.path.join(folder, f".{name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    try:
        mode = stat.S_IMODE(os.stat(target).st_mode)
    except OSError:
        mode = None
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)  # the umask applies
    except OSError as exc:
        raise error(f"{shown}: cannot write ({_why(exc, folder)})") from None
    if mode is not None:
        with contextlib.suppress(OSError):
            os.fchmod(fd, mode)
    return tmp, fd


class _Stage:
    """Temporary files beside their targets, renamed over them in ``commit``; ``discard`` removes leftovers."""

    def __init__(self, error):
        self.error = error
        self.pending: list[tuple[str, str, str]] = []  # (temporary, target, shown)
        self.streams: list[tuple[str, str | int, Callable, str]] = []

    def add(self, target: str, write: Callable[[BinaryIO], object], shown: str) -> None:
        tmp, fd = _temporary_beside(target, shown, self.error)
        self.pending.append((tmp, target, shown))
        try:
            with os.fdopen(fd, "wb") as fh:
                write(fh)
                fh.flush()
                os.fsync(fh.fileno())
        except OSError as exc:
            raise self.error(f"{shown}: cannot write ({exc.strerror or exc})") from None

    def stream(self, kind: str, where: str | int, write: Callable[[BinaryIO], object], shown: str) -> None:
        self.streams.append((kind, where, write, shown))

    def commit(self) -> None:
        """Stream to the FIFOs and devices, then rename every staged file into place.

        Streams first: a device that refuses the data (a full one) leaves the regular targets untouched."""
        for kind, where, write, shown in self.streams:
            _stream(kind, where, write, self.error, shown)
        self.streams = []
        folders = set()
        for tmp, target, shown in self.pending:
            try:
                os.replace(tmp, target)
            except OSError as exc:
                raise self.error(f"{shown}: cannot write ({exc.strerror or exc})") from None
            folders.add(os.path.dirname(target) or ".")
        self.pending = []
        for folder in folders:
            _fsync_dir(folder)

    def discard(self) -> None:
        for tmp, _, _ in self.pending:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
        self.pending = []


def _stream(kind: str, where: str | int, write, error, shown: str) -> None:
    try:
        with _open_stream(kind, where, "ab") as fh:  # appending: a redirected stdout keeps what was before
            write(fh)
            fh.flush()
    except OSError as exc:
        raise error(f"{shown}: cannot write ({exc.strerror or exc})") from None


def _why(exc: OSError, folder: str) -> str:
    """Why a file could not be made in ``folder``, in words."""
    if isinstance(exc, FileNotFoundError):
        return f"folder {folder or '.'} " + ("is not writable" if os.path.isdir(folder or ".") else "does not exist")
    if isinstance(exc, NotADirectoryError):
        return f"{folder} is not a folder"
    if isinstance(exc, PermissionError):
        return f"folder {folder or '.'} is not writable"
    return exc.strerror or str(exc)


def _fsync_dir(folder: str | os.PathLike) -> None:
    """Make a rename durable; best effort (some file systems cannot open a folder)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _rmdir_quietly(path: Path) -> None:
    with contextlib.suppress(OSError):
        os.rmdir(path)


# ----------------------------------------------------------------------------- files filled over time


class StagedFile:
    """A binary file filled over a run (an MCAP file as its frames come) that takes its target's place whole.

    Made by ``open_staged``.  A regular file (or a new path, or a link's target) is filled under a temporary name
    beside it (``.NAME.PID.RANDOM.tmp``) and ``os.replace``\\ d over it by ``commit``; ``discard`` removes it and
    leaves what was there.  A FIFO or character device is streamed to from the start and never replaced.

    What a streaming writer needs: ``write(data)`` -> len(data), ``tell()`` and ``seek(0, SEEK_CUR)`` (the
    position: bytes written; no other seek), ``flush()``.  ``write`` never raises: a writer in another language
    that calls it (the MCAP writer of ``foxglove-sdk``) cannot carry a Python exception back, so the first OSError
    (a full disk: ENOSPC) is kept, later writes are dropped, and ``check()``, ``commit()`` raise ``error`` with one
    line naming the path.  ``regular``: whether the target is replaced (False: a stream).
    """

    def __init__(self, shown: str, fh, regular: bool, tmp: str | None, target: str | None, error):
        self.path, self._fh, self.regular = shown, fh, regular
        self._tmp, self._target, self._error = tmp, target, error
        self.position = 0
        self.failure: OSError | None = None

    def write(self, data) -> int:
        view = memoryview(data).cast("B")
        if self.failure is None and not self._fh.closed:
            done = 0
            try:
                while done < len(view):
                    done += self._fh.write(view[done:]) or 0
            except OSError as exc:
                self.failure = exc
            self.position += done
        return len(view)

    def tell(self) -> int:
        return self.position

    def seek(self, offset: int, whence: int = os.SEEK_SET) -> int:
        if (offset, whence) == (0, os.SEEK_CUR) or (offset, whence) == (self.position, os.SEEK_SET):
            return self.position
        raise OSError(errno.ESPIPE, f"{self.path}: written as a stream, no seek")

    def flush(self) -> None:
        pass  # unbuffered: each write is the file system's

    def check(self) -> None:
        """``error`` (one line naming the path) if a write has failed."""
        if self.failure is not None:
            raise self._error(f"{self.path}: cannot write ({self.failure.strerror or self.failure})")

    def commit(self) -> None:
        """Make the file what was written: the temporary file fsynced and renamed over the target (a stream is
        closed).  Raises ``error`` (nothing is renamed) if a write failed; the temporary file is then removed."""
        if self._fh.closed:
            return
        try:
            self.check()
            try:
                if self.regular:
                    os.fsync(self._fh.fileno())
                self._fh.close()
                if self.regular:
                    os.replace(self._tmp, self._target)
                    self._tmp = None
                    _fsync_dir(os.path.dirname(self._target) or ".")
            except OSError as exc:
                raise self._error(f"{self.path}: cannot write ({exc.strerror or exc})") from None
        finally:
            self.discard()

    def discard(self) -> None:
        """Stop without a file: the temporary one removed (what was at the path stays); a stream just closed."""
        with contextlib.suppress(OSError):
            self._fh.close()
        if self._tmp is not None:
            with contextlib.suppress(OSError):
                os.unlink(self._tmp)
            self._tmp = None

    def __enter__(self) -> StagedFile:
        return self

    def __exit__(self, kind, exc, tb) -> None:
        if kind is None:
            self.commit()
        else:
            self.discard()


def open_staged(path: str | os.PathLike, error: type[FloorlocError] = FloorlocError) -> StagedFile:
    """Open ``path`` to be filled over time and committed whole (``StagedFile``): a regular file, a new path or
    a link's target through a temporary file beside it; a FIFO or a device streamed to (opening a FIFO waits for
    its reader).  A directory, block device or socket, a read-only file, or an open that fails, raises
    ``error`` with one line naming the path."""
    shown, kind, where = _planned(path, error)
    if kind != _REPLACE:
        try:
            fh = _open_stream(kind, where, "ab", buffering=0)
        except OSError as exc:
            raise error(f"{shown}: cannot open for writing ({exc.strerror or exc})") from None
        return StagedFile(shown, fh, False, None, None, error)
    tmp, fd = _temporary_beside(where, shown, error)
    return StagedFile(shown, os.fdopen(fd, "wb", buffering=0), True, tmp, where, error)


# ----------------------------------------------------------------------------- logs that grow


class AppendLog:
    """A text file that grows a line at a time: each ``write`` goes straight to the file (no buffer), and is
    fsynced about every ``sync_every`` s when it is a regular file (a FIFO or a terminal cannot be fsynced).

    Made by ``open_append``.  ``write(text)``, ``flush()``, ``close()``; a context manager.  An OSError while
    writing becomes ``error`` with one line naming the path; a regular file is then cut back to the end of the
    last write that went through whole (``size``), so a full disk leaves no cut line behind.
    regular: whether the log is a regular file; size: its length [B] after the last whole write (regular only).
    """

    def __init__(self, fd: int, path: str, regular: bool, error, sync_every: float):
        self._fd: int | None = fd
        self.path, self.regular = path, regular
        self._error, self._sync_every = error, sync_every
        self.size = os.fstat(fd).st_size if regular else 0
        self._synced = time.monotonic()

    @property
    def closed(self) -> bool:
        return self._fd is None

    def write(self, text: str) -> None:
        if self._fd is None:
            raise self._error(f"{self.path}: cannot write (the log is closed)")
        data = text.encode("utf-8")
        rest = memoryview(data)
        try:
            while rest:
                rest = rest[os.write(self._fd, rest) :]
        except OSError as exc:
            self._cut_back()
            raise self._error(f"{self.path}: cannot write ({exc.strerror or exc})") from None
        if self.regular:
            self.size += len(data)
            if time.monotonic() - self._synced >= self._sync_every:
                self._sync()
                self._synced = time.monotonic()

    def _cut_back(self) -> None:
        """A regular file back to ``size``: the part of a write that went through before the disk filled."""
        if self.regular and self._fd is not None:
            with contextlib.suppress(OSError):
                os.ftruncate(self._fd, self.size)

    def _sync(self) -> None:
        try:
            os.fsync(self._fd)
        except OSError as exc:
            raise self._error(f"{self.path}: cannot write ({exc.strerror or exc})") from None

    def flush(self) -> None:
        """Nothing is buffered: each write is already the file's.  Kept for the file-object interface."""

    def close(self) -> None:
        if self._fd is None:
            return
        try:
            if self.regular:
                self._sync()
        finally:
            fd, self._fd = self._fd, None
            with contextlib.suppress(OSError):
                os.close(fd)

    def __enter__(self) -> AppendLog:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def open_append(
    path: str | os.PathLike, error: type[FloorlocError] = FloorlocError, sync_every: float = 1.0
) -> AppendLog:
    """Open a log for appending (a recording, a live TUM file): a new file is made, an existing one grows.

    A symbolic link is followed (never replaced); a FIFO or device is written to.  The folder must exist.
    A regular file whose last line was cut short (no newline at its end: a write stopped by a full disk or
    a power loss) is first cut back to the end of its last whole line, with one logged warning naming the
    file and what was dropped: appended to, the cut line would run into the first new one and leave a bad
    line in the middle of the file.  A directory, block device or socket, or an open that fails, raises
    ``error`` with one line.
    """
    shown, kind, where = _planned(path, error)
    try:
        if kind == _REPLACE:
            fd = os.open(where, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o666)  # the umask applies
        elif kind == _FD:
            _flush_std(where)
            fd = os.dup(where)  # closing the log keeps our descriptor
        else:
            fd = os.open(where, os.O_WRONLY | os.O_APPEND)
    except OSError as exc:
        folder = os.path.dirname(where) if isinstance(where, str) else ""
        raise error(f"{shown}: cannot open for writing ({_why(exc, folder)})") from None
    regular = kind == _REPLACE
    if regular:
        try:
            _drop_cut_line(fd, where, shown)
        except OSError as exc:
            os.close(fd)
            raise error(f"{shown}: cannot open for writing ({exc.strerror or exc})") from None
    return AppendLog(fd, shown, regular, error, sync_every)


def _drop_cut_line(fd: int, where: str, shown: str) -> int:
    """Cut the log ``fd`` (the file ``where``) back to the end of its last whole line; -> bytes dropped.

    The file is read through a descriptor of its own (the log's is write-only); one that cannot be read (a
    write-only file) is appended to as it is."""
    end = os.fstat(fd).st_size
    try:
        rd = os.open(where, os.O_RDONLY)
    except OSError:
        return 0
    try:
        pos = end
        while pos > 0:
            start = max(0, pos - _TAIL_CHUNK)
            chunk = os.pread(rd, pos - start, start)
            newline = chunk.rfind(b"\n")
            if newline >= 0:
                pos = start + newline + 1
                break
            pos = start
    finally:
        os.close(rd)
    dropped = end - pos
    if dropped:
        os.ftruncate(fd, pos)
        log.warning(
            "%s: its last line was cut short (%s bytes with no newline after them: a write that did not finish): "
            "dropped before appending",
            shown,
            f"{dropped:,}",
        )
    return dropped
