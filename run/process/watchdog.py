"""A run's watchdog: marks summary.json as stopped when the run's process dies without
finishing its output.

Signals that can be caught end a run cleanly (run.process.signals). Some cannot: SIGKILL, the
out-of-memory killer, ``mpirun`` killing its ranks a second after forwarding SIGTERM while
a rank is inside a long factorization, a crash in compiled code. Rank 0 of every run starts
this small process (standard library only, so it starts in milliseconds) with a pipe on its
standard input; the run writes ``done`` into the pipe when its output is complete. If the
pipe closes without it, the run's process is gone: a summary.json that still says
``running`` is rewritten (atomically) as ``stopped`` with kind ``killed``, the time of the
last row of energy.csv, and what happened. The watchdog ignores the signals that stop the
run, lives in its own session, and exits as soon as the pipe closes.

    python3 run/process/watchdog.py OUT_DIR
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

DONE = b"done\n"


def _last_time(csv_path: Path):
    try:
        with open(csv_path, "rb") as fh:
            fh.seek(0, os.SEEK_END)
            size = fh.tell()
            fh.seek(max(0, size - 65536))
            lines = fh.read().decode(errors="replace").strip().splitlines()
    except OSError:
        return None, 0
    rows = [line for line in lines if line and not line.startswith("t,")]
    try:
        return float(rows[-1].split(",")[0]), len(rows)
    except (IndexError, ValueError):
        return None, 0


def mark_killed(out: Path):
    summary = out / "summary.json"
    try:
        s = json.loads(summary.read_text())
    except (OSError, ValueError):
        return False
    if s.get("status") != "running":
        return False
    t, _ = _last_time(out / "energy.csv")
    s["status"] = "stopped"
    s["stop"] = {
        "kind": "killed",
        "t": t,
        "message": ("the run's process ended abruptly"
                    + (f" after t={t:.6g}" if t is not None else " during set-up")
                    + " without finishing its output (SIGKILL, the out-of-memory killer, "
                    "mpirun killing its ranks after a signal, or a crash in compiled code); "
                    + ("energy.csv holds every accepted step up to then" if t is not None
                       else "nothing had been computed yet")),
    }
    tmp = out / f".summary.json.{os.getpid()}.watchdog.tmp"
    try:
        tmp.write_text(json.dumps(s, indent=2) + "\n")
        os.replace(tmp, summary)
    except OSError:
        try:
            tmp.unlink()
        except OSError:
            pass
        return False
    return True


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(s, signal.SIG_IGN)
    data = sys.stdin.buffer.read()
    if data.startswith(DONE):
        return 0
    mark_killed(Path(argv[0]))
    return 0


class Watchdog:
    """The run's side: start the watchdog, tell it when the output is complete."""

    def __init__(self, out: Path):
        self.proc = None
        try:
            self.proc = subprocess.Popen(
                [sys.executable, "-S", "-E", str(Path(__file__).resolve()), str(out)],
                stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                start_new_session=True, close_fds=True)
        except OSError:
            self.proc = None   # no watchdog: the run works as before, only less protected

    def done(self):
        if self.proc is None:
            return
        try:
            self.proc.stdin.write(DONE)
            self.proc.stdin.close()
        except OSError:
            pass
        try:
            self.proc.wait(timeout=5)
        except Exception:
            pass
        self.proc = None


if __name__ == "__main__":
    sys.exit(main())
