"""A USB-serial adapter, emulated: one pseudo-terminal and, optionally, a stable name.

A real adapter appears as /dev/ttyUSBn and, through udev, under a stable name
(/dev/serial/by-id/...) that goes away when it is unplugged. `open_pty` makes
the pty (raw, so no echo or line discipline before a client opens it; master
non-blocking, as the emulators never block) and points `link` at it
atomically; `close_pty` closes both sides and removes `link`, so a host that
reopens the name cannot get whatever pty takes the old number meanwhile.
"""

from __future__ import annotations

import os
import select
import time
import tty


def open_pty(link: str | None = None) -> tuple[int, int, str]:
    """(master fd, slave fd, slave path) of a new pty; `link` becomes a symlink to it."""
    master, slave = os.openpty()
    tty.setraw(slave)
    os.set_blocking(master, False)
    path = os.ttyname(slave)
    if link is not None:
        tmp = f"{link}.tmp"
        if os.path.lexists(tmp):
            os.unlink(tmp)
        os.symlink(path, tmp)
        os.replace(tmp, link)
    return master, slave, path


def close_pty(master: int | None, slave: int | None, link: str | None = None) -> None:
    """Unplug: remove the stable name, close both sides (either may be closed already)."""
    remove_link(link)
    for fd in (master, slave):
        if fd is not None:
            try:
                os.close(fd)
            except OSError:
                pass


def remove_link(link: str | None) -> None:
    if link is not None and os.path.islink(link):
        os.unlink(link)


def wait_readable(fds: list[int], wait: float) -> None:
    """Sleep up to `wait` s, waking early when one of the ptys has bytes (a command)."""
    if not fds:
        time.sleep(wait)
        return
    try:
        select.select(fds, [], [], wait)
    except (OSError, ValueError):  # unplugged meanwhile
        pass
