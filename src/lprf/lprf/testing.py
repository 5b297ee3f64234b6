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


def start_virtual_lprf(processes, folder, calibration=None, reconstruction=(), camera=(), min_peak=40.0) -> SimProcess:
    """The scanning graph on the virtual LPRF, each node its own process: the MARS 8 simulator on a pty in
    `folder`, the table node (fast moves), the sim camera (the thesis cube at 648x486, 10 fps), the tracker
    and the reconstruction node (scans saved in folder/scans; `calibration` its file). `camera` and
    `reconstruction` add --ros-args to those nodes."""
    sim = SimProcess(processes, folder / "ttyMARS8")
    table = ["-p", f"port:={sim.link}", "-p", "speed_deg_s:=360.0", "-p", "acceleration_deg_s2:=1440.0"]
    processes.start("-m", "lprf_table.node", "--ros-args", *table)
    sim_camera = ["-p", "backend:=sim", "-p", "sim_scene:=cube", "-p", "sim_scale:=0.25", "-p", "frame_rate:=10.0"]
    processes.start("-m", "lprf_camera.node", "--ros-args", *sim_camera, *camera)
    processes.start("-m", "lprf_tracker.node", "--ros-args", "-p", f"min_peak:={min_peak}")
    scans = [
        "-p",
        f"scan.output_dir:={folder / 'scans'}",
        "-p",
        f"allowed_roots:={json.dumps([str(folder)])}",
        "-p",
        "scan.settle_s:=0.2",
    ]
    scans += reconstruction
    if calibration:
        scans += ["-p", f"calibration_file:={calibration}"]
    processes.start("-m", "lprf_reconstruction.node", "--ros-args", *scans)
    return sim


def process_alive(pid: int) -> bool:
    """Whether the process runs, from /proc (Linux): a zombie that no one reaps, once its parent is gone,
    has ended."""
    try:
        with open(f"/proc/{pid}/stat") as stat:
            return stat.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False
