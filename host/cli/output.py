"""Output paths checked before the work starts: ``-o FILE`` and ``-o DIR`` of every command.

A command that would run a simulation, a sweep or a recording and only then
find that it cannot write its result refuses first, with the flag, the path
and the reason (``-o: '/nonexistent/t.csv': the folder '/nonexistent' does not
exist``). ``-o -`` means standard output wherever a command writes one text file.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from hapticbox.common.errors import ParameterError

#: ``-o -``: standard output
STDOUT = "-"


def _refuse(flag: str, path: str | Path, why: str) -> ParameterError:
    return ParameterError([(flag, f"{str(path)!r}: {why}")])


def _writable_folder(flag: str, path: str | Path, folder: Path) -> None:
    if not folder.exists():
        raise _refuse(flag, path, f"the folder '{folder}' does not exist")
    if not folder.is_dir():
        raise _refuse(flag, path, f"'{folder}' is not a folder")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise _refuse(flag, path, f"the folder '{folder}' is not writable")
    # access() says yes to root everywhere (/proc, a read-only mount): making a file is the truth
    try:
        fd, probe = tempfile.mkstemp(prefix=".hbox-probe-", dir=folder)
    except OSError as e:
        why = f"no file can be made in the folder '{folder}' ({e.strerror or e})"
        raise _refuse(flag, path, why) from None
    os.close(fd)
    os.unlink(probe)


def check_file(path: str | Path, flag: str = "-o", *, stdout: bool = False) -> None:
    """Refuse ``path`` as an output file unless it can be created or overwritten
    (``-`` passes when the command writes to standard output: ``stdout=True``)."""
    if str(path) == STDOUT:
        if stdout:
            return
        raise _refuse(flag, path, "this command cannot write to standard output: name a file")
    p = Path(path)
    if str(path) == "" or p.name in ("", ".", ".."):
        raise _refuse(flag, path, "not a file name")
    if p.is_dir():
        raise _refuse(flag, path, "is a folder, not a file")
    if p.exists():  # written in place (a device such as /dev/null too): its folder does not matter
        if os.access(p, os.W_OK):
            return
        try:  # access() answers for the real uid; an open is the truth (non-blocking: a FIFO)
            os.close(os.open(p, os.O_WRONLY | os.O_APPEND | os.O_NONBLOCK))
        except OSError as e:
            raise _refuse(flag, path, f"exists and cannot be written ({e.strerror or e})") from None
        return
    _writable_folder(flag, path, p.parent if str(p.parent) else Path("."))


def check_not_input(output: str | Path, inputs: list[str | Path], flag: str = "-o") -> None:
    """Refuse an output that is one of the command's inputs (it would be truncated before it is read
    again, or removed by a failed write)."""
    out = Path(output)
    if not out.exists():
        return
    for src in inputs:
        s = Path(src)
        if s.exists() and os.path.samefile(out, s):
            raise _refuse(flag, output, f"is the input {str(src)!r}: writing it would destroy it")


def check_folder(path: str | Path, flag: str = "-o") -> None:
    """Refuse ``path`` as an output folder unless it is a writable folder, or can be made as one
    (its parent exists and is writable)."""
    p = Path(path)
    if str(path) == "":
        raise _refuse(flag, path, "not a folder name")
    if p.exists():
        if not p.is_dir():
            raise _refuse(flag, path, "exists and is not a folder")
        if not os.access(p, os.W_OK | os.X_OK):
            raise _refuse(flag, path, "the folder is not writable")
        return
    parent = p.parent
    while not parent.exists() and parent != parent.parent:  # mkdir(parents=True) makes these
        parent = parent.parent
    _writable_folder(flag, path, parent)
