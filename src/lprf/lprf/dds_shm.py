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
from pathlib import Path

SHM_DIR = Path("/dev/shm")
_LOCK_FILE = re.compile(r"^fastrtps_(port\d{1,5}|[0-9a-z]{16})(_el|_sl)$")


def remove_zombie_files(shm_dir: Path = SHM_DIR) -> int:
    """Removes the segments and ports whose owners are gone (none of their lock files is held); returns how
    many. The locks are held while the files go, so an owner starting then cannot take a half-removed port."""
    try:
        names = os.listdir(shm_dir)
    except FileNotFoundError:
        return 0
    locks = {}
    for name in names:
        match = _LOCK_FILE.match(name)
        if match:
            locks.setdefault(f"fastrtps_{match.group(1)}", []).append(name)
    removed = 0
    for base, lock_names in locks.items():
        with contextlib.ExitStack() as held:
            try:
                for name in lock_names:
                    lock = held.enter_context(open(shm_dir / name, "ab"))
                    fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:     # held by a live owner (BlockingIOError), or not ours to open
                continue
            for leftover in (base, *lock_names, f"sem.{base}_mutex"):
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(shm_dir / leftover)
            removed += 1
    return removed
