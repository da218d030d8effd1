"""The processes a run started and must not leave behind: the C compiler that FFCx/CFFI
spawns for a form (``x86_64-linux-gnu-gcc`` -> ``cc1``, minutes for the curved surfaces'
kernels) keeps running after a signal ends the set-up, and holds the run's stdout and stderr
open, so that a scheduler, a pipe or ``subprocess.communicate`` waits for it.

``stop_children`` ends them: the descendants of this process (found through /proc, the
compiler's parent is this process or a shell below it) that are in this process's process
group -- not the group itself, which can hold the caller (a shell pipeline's ``tee``, the
test that started the run), and not the watchdog (run.process.watchdog), which lives in its
own session. SIGTERM first, SIGKILL after ``grace`` seconds. They are not reaped here: the
``subprocess.Popen`` that started one waits for it (and would read a stolen exit status as 0).
"""
from __future__ import annotations

import os
import signal
import time
from pathlib import Path


def _table() -> dict[int, tuple[int, int]]:
    """{pid: (ppid, pgid)} of every process, from /proc/<pid>/stat ({} without /proc)."""
    out = {}
    try:
        entries = os.listdir("/proc")
    except OSError:
        return out
    for name in entries:
        if not name.isdigit():
            continue
        try:
            stat = Path(f"/proc/{name}/stat").read_text()
        except OSError:
            continue
        # "pid (comm) state ppid pgrp ...": comm may hold spaces and parentheses
        fields = stat[stat.rfind(")") + 2:].split()
        try:
            out[int(name)] = (int(fields[1]), int(fields[2]))
        except (IndexError, ValueError):
            continue
    return out


def our_children(pid: int | None = None) -> list[int]:
    """The descendants of ``pid`` (this process) in its process group."""
    pid = os.getpid() if pid is None else pid
    table = _table()
    try:
        group = os.getpgid(pid)
    except OSError:
        return []
    found, front = [], [pid]
    while front:
        parent = front.pop()
        for p, (ppid, pgid) in table.items():
            if ppid == parent and p not in found:
                front.append(p)
                if pgid == group:
                    found.append(p)
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return state[state.rfind(")") + 2:][:1] != "Z"


def stop_children(grace: float = 1.0) -> list[int]:
    """End this process's children in its process group (the compiler of a form); returns
    their pids."""
    kids = our_children()
    for sig in (signal.SIGTERM, signal.SIGKILL):
        for pid in [p for p in kids if _alive(p)]:
            try:
                os.kill(pid, sig)
            except OSError:
                pass
        end = time.monotonic() + (grace if sig == signal.SIGTERM else 0.5)
        while time.monotonic() < end:
            if not any(_alive(p) for p in kids):
                return kids
            time.sleep(0.01)
    return kids
