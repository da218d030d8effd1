"""Reading a user's input file (a scene, a sweep, a mesh) without trusting it: a regular file
of bounded size, opened with O_NONBLOCK and checked with fstat on the open descriptor, so that
a FIFO or a device is refused without blocking and is never read, and a file replaced between
a check and the read cannot slip through. Each caller words the refusal for its own file."""
from __future__ import annotations

import os
import stat
from dataclasses import dataclass


@dataclass
class Refused(Exception):
    """Why a file was not read: ``kind`` is "unreadable" (``detail``: the OS's reason),
    "folder", "special" (a device, pipe or socket), "too-large" (``size``: its bytes) or
    "grew" (it passed the size check and was longer when read)."""
    kind: str
    detail: str = ""
    size: int = 0


def read_bounded(path, max_bytes: int) -> bytes:
    """The bytes of the regular file ``path`` if it has at most ``max_bytes``; else Refused."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    except OSError as e:
        if os.path.isdir(path):
            raise Refused("folder") from None
        raise Refused("unreadable", e.strerror or str(e)) from None
    st = os.fstat(fd)
    if not stat.S_ISREG(st.st_mode):
        os.close(fd)
        raise Refused("folder" if stat.S_ISDIR(st.st_mode) else "special")
    with os.fdopen(fd, "rb") as fh:
        if st.st_size > max_bytes:
            raise Refused("too-large", size=st.st_size)
        try:
            os.set_blocking(fd, True)
            raw = fh.read(max_bytes + 1)
        except OSError as e:
            raise Refused("unreadable", e.strerror or str(e)) from None
    if len(raw) > max_bytes:
        raise Refused("grew")
    return raw
