"""A child process that ends with its supervisor, even one killed by SIGKILL, which cannot stop its children:

    python -m lprf.lifetime PARENT_PID -m MODULE [ARGS ...]
    python -m lprf.lifetime PARENT_PID SCRIPT [ARGS ...]

runs MODULE (or SCRIPT) as __main__, as `python -m MODULE ARGS` would, in a process that is sent SIGTERM (a node's clean
stop) once PARENT_PID is gone, and is killed STOP_GRACE_S later if it has not ended by then. On Linux the
kernel sends the SIGTERM (PR_SET_PDEATHSIG, set after exec, then the parent checked once, in case it died
before); elsewhere, and for the kill, a thread watches for the process being handed to another parent,
which POSIX does when the parent dies."""

from __future__ import annotations

import ctypes
import os
import runpy
import signal
import sys
import threading
import time

PR_SET_PDEATHSIG = 1  # <linux/prctl.h>
PARENT_POLL_S = 0.2
# A node stops cleanly in a fraction of this; one stuck in its stop is killed. The supervisor itself gives
# its nodes longer (STOP_TIMEOUT_S): an orphan has no one to wait for it, and must not outlive the set by
# more than a second or two. What it loses is what SIGKILL would lose, which its writes survive (atomic
# files, scan journals).
STOP_GRACE_S = 1.0


def die_with_parent(parent_pid: int) -> None:
    """SIGTERM to this process once `parent_pid`, its parent, is gone; SIGKILL STOP_GRACE_S later."""
    kernel_signals = sys.platform.startswith("linux") and _kernel_signals_parent_death()
    watch = threading.Thread(target=_watch_parent, args=(parent_pid, not kernel_signals), daemon=True)
    watch.start()
    if os.getppid() != parent_pid:  # gone already
        os.kill(os.getpid(), signal.SIGTERM)


def _kernel_signals_parent_death() -> bool:
    libc = ctypes.CDLL(None, use_errno=True)
    return libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0) == 0


def _watch_parent(parent_pid: int, send_term: bool) -> None:
    while os.getppid() == parent_pid:
        time.sleep(PARENT_POLL_S)  # no event tells a process its parent died; polling is the POSIX way
    if send_term:
        os.kill(os.getpid(), signal.SIGTERM)
    time.sleep(STOP_GRACE_S)
    os.kill(os.getpid(), signal.SIGKILL)


USAGE = "usage: python -m lprf.lifetime PARENT_PID (-m MODULE | SCRIPT) [ARGS ...]"


def main(argv: list[str]) -> None:
    if len(argv) < 2 or not argv[0].isdecimal() or (argv[1] == "-m" and len(argv) < 3) or argv[1] == "-":
        raise SystemExit(USAGE)
    if argv[1].startswith("-") and argv[1] != "-m":
        raise SystemExit(f"{USAGE}\n(the interpreter's other options, such as {argv[1]}, are not taken)")
    die_with_parent(int(argv[0]))
    if argv[1] == "-m":
        sys.argv = [argv[2], *argv[3:]]
        runpy.run_module(argv[2], run_name="__main__", alter_sys=True)
    else:
        sys.argv = argv[1:]
        # `python -m` put the working folder first; `python SCRIPT` puts the script's own (symlinks resolved).
        sys.path[0] = os.path.dirname(os.path.realpath(argv[1]))
        runpy.run_path(argv[1], run_name="__main__")


if __name__ == "__main__":
    main(sys.argv[1:])
