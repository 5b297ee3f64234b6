"""Fast DDS shared-memory files that a killed process left behind.

Each Fast DDS participant keeps a segment (`fastrtps_<16 chars>`) and listening ports
(`fastrtps_port<N>`) in /dev/shm, each with a lock file (`_el` or `_sl`) that its owner holds with flock
while it lives. A SIGKILLed node leaves them, and its restart takes the same participant index, hence the
same port: it may fail to open it ("Failed init_port fastrtps_portN: open_and_lock_file failed") and then
hears nothing, while the other nodes keep writing into the dead port (seen here: a restarted tracker got
no images; Fast-DDS issue #5469). The supervisor removes such files before it restarts a process, by the
rule of Fast DDS's own `fastdds shm clean`: a lock file that nobody holds belongs to a dead owner."""

from __future__ import annotations

import contextlib
import fcntl
import os
import re
import time
from pathlib import Path

SHM_DIR = Path("/dev/shm")
# A lock file younger than this may belong to a participant still starting (it creates, then locks it,
# within milliseconds); a dead node's files are as old as its run.
STARTING_S = 2.0
_LOCK_FILE = re.compile(r"^fastrtps_(port\d{1,5}|[0-9a-z]{16})(_el|_sl)$")


def remove_zombie_files(shm_dir: Path = SHM_DIR, min_age_s: float = STARTING_S) -> int:
    """Removes the segments and ports whose owners are gone (none of their lock files is held); returns how
    many. A participant that is starting creates its port before it locks it, so groups with a lock file
    younger than `min_age_s` are left alone, and a lock file is opened without being created. The locks
    are held while the files go."""
    try:
        names = os.listdir(shm_dir)
    except OSError:
        return 0
    locks = {}
    for name in names:
        match = _LOCK_FILE.match(name)
        if match:
            locks.setdefault(f"fastrtps_{match.group(1)}", []).append(name)
    removed = 0
    now = time.time()
    for base, lock_names in locks.items():
        with contextlib.ExitStack() as held:
            try:
                for name in lock_names:
                    fd = os.open(shm_dir / name, os.O_RDONLY)
                    held.callback(os.close, fd)
                    if now - os.fstat(fd).st_mtime < min_age_s:
                        raise BlockingIOError("starting")
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:  # held by a live owner, just made, gone meanwhile, or not ours to open
                continue
            for leftover in (base, *lock_names, f"sem.{base}_mutex"):
                with contextlib.suppress(OSError):
                    os.unlink(shm_dir / leftover)
            removed += 1
    return removed
