"""Helpers shared by the node tests (they talk to nodes in other processes over DDS); calling
services and actions and watching topics is in lprf.client."""

from __future__ import annotations

import json
import subprocess


def stop_processes(procs, timeout=10):
    """SIGTERM to each process still running, then each waited for (killed after `timeout` s)."""
    for proc in procs:
        if proc.poll() is None:
            proc.terminate()
    for proc in procs:
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


class SimProcess:
    """The MARS 8 simulator in a process of its own, as the device would be."""

    def __init__(self, processes, link):
        self.link = link
        self.proc = processes.start("-m", "lprf_table.mars8_sim", "--link", str(link), stdin=subprocess.PIPE)
        assert "MARS 8 simulator on" in self.proc.stdout.readline()

    def inject(self, fault):
        self.proc.stdin.write(fault + "\n")
        self.proc.stdin.flush()
        assert self.proc.stdout.readline().strip() == f"ok {fault}"

    @property
    def received(self):
        self.proc.stdin.write("received\n")
        self.proc.stdin.flush()
        return json.loads(self.proc.stdout.readline())

    def close(self):
        self.proc.stdin.close()
        self.proc.wait(10)
