"""The graph on two hosts: the virtual camera and the tracker in one network namespace, the reconstruction
node and a bag recorder in another, a veth pair the only link between them and DDS on UDPv4 alone. The
clouds recorded on the far host lie on the simulator's true cube; no node maps Fast DDS shared memory, and
the LaserLine each cloud was made from is found in the UDP datagrams captured on the far end of the veth."""

import json
import os
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import PointCloud2

from lprf.bag import BagReader
from lprf.testing import stop_processes
from lprf_calibration.calibration_file import Calibration
from lprf_reconstruction.core import CLOUD_DTYPE
from lprf_sim import Renderer, Rig, scene as scenes

ROOT = Path(__file__).resolve().parents[3]
CAMERA_FRAME = "lprf_camera_optical_frame"  # the camera's images and lines; the reconstruction's clouds too
CUBE = scenes.cube_scene()  # what the sim camera's default `cube` scene shows
CLOUDS = 5

# src/lprf/lprf/fastdds_profiles.xml without its shared-memory transport: both namespaces see the same
# /dev/shm, so shared memory would carry the data past the veth. The 2 ms heartbeats are kept.
UDP_ONLY_PROFILE = """<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>lprf_udp_only</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="lprf_udp_only_participant" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>lprf_udp_only</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
  <data_writer profile_name="lprf_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod><sec>0</sec><nanosec>2000000</nanosec></heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
"""


# Captures the UDP datagrams that arrive on a veth (reassembled from their IP fragments) until SIGTERM, then
# writes their payloads to a file, each after its length (4 bytes, little-endian). It runs inside the far
# namespace; the test process stays outside both.
UDP_CAPTURE = r"""
import signal, socket, struct, sys
signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
sock = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(0x0800))
sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 23)
sock.bind((sys.argv[1], 0x0800))
whole, fragments = [], {}
print("capturing", flush=True)
try:
    while True:
        frame, (_, _, kind, _, _) = sock.recvfrom(1 << 16)
        ip = frame[14:]
        if kind == socket.PACKET_OUTGOING or ip[9] != 17:
            continue
        header, total = (ip[0] & 15) * 4, struct.unpack("!H", ip[2:4])[0]
        flags = struct.unpack("!H", ip[6:8])[0]
        offset, more = (flags & 0x1FFF) * 8, bool(flags & 0x2000)
        if offset == 0 and not more:      # not fragmented: its IP id may be 0 for every such datagram
            whole.append({0: ip[header:total]})
        else:
            fragments.setdefault((ip[12:20], ip[4:6]), {})[offset] = ip[header:total]   # addresses, IP id
finally:
    with open(sys.argv[2], "wb") as out:
        for parts in whole + list(fragments.values()):
            datagram = b"".join(parts[o] for o in sorted(parts))[8:]    # without the UDP header
            out.write(struct.pack("<I", len(datagram)) + datagram)
"""


def run(*args):
    done = subprocess.run(args, capture_output=True, text=True)
    assert done.returncode == 0, f"{' '.join(args)}: {done.stderr.strip()}"
    return done.stdout


class Host:
    """A network namespace with one end of the veth pair."""

    def __init__(self, netns, veth, address):
        self.netns, self.veth, self.address = netns, veth, address

    def ip(self, *args):
        return run("ip", "-n", self.netns, *args)

    def veth_stats(self):
        (link,) = json.loads(self.ip("-j", "-s", "link", "show", "dev", self.veth))
        return link["stats64"]


@pytest.fixture
def two_hosts():
    if os.geteuid() != 0:
        pytest.skip("network namespaces need root")
    if shutil.which("ip") is None:
        pytest.skip("iproute2's `ip` is not installed")
    tag = os.getpid()  # unique per run; interface names stay within 15 characters
    near = Host(f"lprf_near{tag}", f"lprfn{tag}", "10.231.0.1")
    far = Host(f"lprf_far{tag}", f"lprff{tag}", "10.231.0.2")
    made = []
    try:
        for host in (near, far):
            run("ip", "netns", "add", host.netns)
            made.append(host.netns)
        run("ip", "link", "add", near.veth, "type", "veth", "peer", "name", far.veth)
        for host in (near, far):
            run("ip", "link", "set", host.veth, "netns", host.netns)
            host.ip("link", "set", "lo", "up")
            host.ip("addr", "add", f"{host.address}/24", "dev", host.veth)
            host.ip("link", "set", host.veth, "multicast", "on", "up")
            # DDS discovery is multicast, and a namespace with no default route has no route for it.
            host.ip("route", "add", "224.0.0.0/4", "dev", host.veth)
        yield near, far
    finally:
        for netns in made:
            subprocess.run(["ip", "netns", "delete", netns], capture_output=True)
        # The veth goes with its namespace; one that was never moved is still here.
        subprocess.run(["ip", "link", "delete", near.veth], capture_output=True)


class NamespacedProcesses:
    """Python processes started inside a host's namespace, each with its output in a log file."""

    def __init__(self, env, log_dir):
        self.env, self.log_dir, self.running = env, log_dir, {}

    def start(self, host, name, *args, pipe=False):
        """`pipe`: stdout to a pipe of the test's, stderr alone to the log."""
        with open(self.log_dir / f"{name}.log", "w") as log:
            proc = subprocess.Popen(
                ["ip", "netns", "exec", host.netns, sys.executable, *args],
                env=self.env,
                stdout=subprocess.PIPE if pipe else log,
                stderr=log if pipe else subprocess.STDOUT,
                cwd=ROOT,
                text=True,
            )
        self.running[name] = proc
        return proc

    def tails(self, lines=15):
        out = []
        for name in self.running:
            text = (self.log_dir / f"{name}.log").read_text(errors="replace").splitlines()
            out.append(f"--- {name} (exit {self.running[name].poll()}):\n" + "\n".join(text[-lines:]))
        return "\n".join(out)

    def stop_all(self):
        stop_processes(self.running.values())


@pytest.fixture
def graph(two_hosts, ros_env, tmp_path):
    """The processes stop before the namespaces go (the fixture order says so)."""
    profile = tmp_path / "fastdds_udp_only.xml"
    profile.write_text(UDP_ONLY_PROFILE)
    env = dict(ros_env, FASTRTPS_DEFAULT_PROFILES_FILE=str(profile), ROS_AUTOMATIC_DISCOVERY_RANGE="SUBNET")
    env.pop("ROS_LOCALHOST_ONLY", None)
    env.pop("ROS_STATIC_PEERS", None)
    logs = tmp_path / "logs"
    logs.mkdir()
    procs = NamespacedProcesses(env, logs)
    yield procs
    procs.stop_all()


def fast_dds_shared_memory(pid):
    """The Fast DDS shared-memory files (transport segments, ports, data sharing) a process has mapped."""
    maps = Path(f"/proc/{pid}/maps").read_text().splitlines()
    paths = {line.split(maxsplit=5)[5] for line in maps if len(line.split(maxsplit=5)) == 6}
    return sorted(path for path in paths if path.startswith("/dev/shm/fast"))


def read_datagrams(path):
    data, datagrams, at = path.read_bytes(), [], 0
    while at < len(data):
        (size,) = struct.unpack_from("<I", data, at)
        datagrams.append(data[at + 4 : at + 4 + size])
        at += 4 + size
    return datagrams


def carries_line_of(datagram, cloud, width, height):
    """Whether the datagram holds the LaserLine a cloud was made from: the CDR of its header (the image's stamp,
    which the cloud keeps, and the camera's frame) followed by the image size (a PointCloud2 has its height,
    1, there)."""
    frame_id = CAMERA_FRAME.encode() + b"\0"
    header = struct.pack("<iII", cloud.header.stamp.sec, cloud.header.stamp.nanosec, len(frame_id)) + frame_id
    size_at = -(-len(header) // 4) * 4  # CDR aligns the uint32 that follows
    at = datagram.find(header)
    return at >= 0 and datagram[at + size_at : at + size_at + 8] == struct.pack("<II", width, height)


@pytest.mark.timeout(180)
def test_clouds_reach_the_far_host_over_the_veth_alone(two_hosts, graph, tmp_path):
    near, far = two_hosts
    truth = Renderer(Rig().scaled(0.25)).render(CUBE, 0.0, noise=False).truth
    calibration = tmp_path / "calib.yaml"
    Calibration.from_sim_truth(truth).write(calibration)
    rx_before = far.veth_stats()["rx"]["bytes"]
    capture = graph.start(far, "capture", "-c", UDP_CAPTURE, far.veth, str(tmp_path / "far_veth.udp"), pipe=True)
    assert capture.stdout.readline() == "capturing\n", graph.tails()

    graph.start(
        near,
        "camera",
        "-m",
        "lprf_camera.node",
        "--ros-args",
        "-p",
        "backend:=sim",
        "-p",
        "sim_scale:=0.25",
        "-p",
        "frame_rate:=10.0",
    )
    graph.start(near, "tracker", "-m", "lprf_tracker.node", "--ros-args", "-p", "min_peak:=20.0")
    graph.start(
        far, "reconstruction", "-m", "lprf_reconstruction.node", "--ros-args", "-p", f"calibration_file:={calibration}"
    )
    recorder = graph.start(
        far,
        "recorder",
        "-m",
        "lprf.cli",
        "bag",
        "record",
        "/lprf/cloud",
        "-o",
        str(tmp_path / "far"),
        "--max-messages",
        str(CLOUDS),
    )
    try:
        assert recorder.wait(150) == 0, graph.tails()
    except subprocess.TimeoutExpired:
        pytest.fail(f"no {CLOUDS} clouds recorded on the far host in 150 s\n{graph.tails()}")
    nodes = {name: graph.running[name] for name in ("camera", "tracker", "reconstruction")}
    assert all(proc.poll() is None for proc in nodes.values()), graph.tails()
    mapped = {name: fast_dds_shared_memory(proc.pid) for name, proc in nodes.items()}
    capture.terminate()
    assert capture.wait(10) == 0, graph.tails()
    rx = far.veth_stats()["rx"]["bytes"] - rx_before
    datagrams = read_datagrams(tmp_path / "far_veth.udp")

    messages = list(BagReader(tmp_path / "far").messages())
    assert len(messages) == CLOUDS and {m.topic for m in messages} == {"/lprf/cloud"}
    clouds = [deserialize_message(m.data, PointCloud2) for m in messages]
    width, height = truth["camera"]["width"], truth["camera"]["height"]
    assert not carries_line_of(messages[0].data, clouds[0], width, height)  # a cloud is not taken for its line
    carriers = [[d for d in datagrams if carries_line_of(d, cloud, width, height)] for cloud in clouds]
    cloud_bytes = sum(len(c.data) for c in clouds)
    line_bytes = sum(len(found[0]) for found in carriers if found)
    print(
        f"\nfar veth {far.veth}: {rx} bytes received, {len(datagrams)} UDP datagrams "
        f"({sum(map(len, datagrams))} bytes); the {CLOUDS} clouds' lines in {sum(map(bool, carriers))} of them "
        f"({line_bytes} bytes); the clouds: {cloud_bytes} bytes, {[c.width for c in clouds]} points"
    )

    # The data took the veth: no node mapped Fast DDS shared memory, and the LaserLine of every cloud came in
    # a UDP datagram on the far end of the veth, as large as the cloud at least (a line point is five
    # float32, a cloud point's 20 bytes) and counted by the veth.
    assert mapped == {name: [] for name in nodes}, mapped
    assert all(carriers), [len(found) for found in carriers]
    assert all(len(found[0]) >= len(cloud.data) for found, cloud in zip(carriers, clouds))
    assert rx >= line_bytes >= cloud_bytes, (rx, line_bytes, cloud_bytes)

    stamps = [c.header.stamp.sec + c.header.stamp.nanosec * 1e-9 for c in clouds]
    assert np.all(np.diff(stamps) > 0), stamps  # a live stream of frames, not one message again
    camera_from_table = np.array(truth["camera_from_table"])
    for cloud in clouds:
        assert cloud.header.frame_id == CAMERA_FRAME  # the reconstruction node's default frame: camera
        assert [f.name for f in cloud.fields] == list(CLOUD_DTYPE.names) and cloud.point_step == CLOUD_DTYPE.itemsize
        records = np.frombuffer(bytes(cloud.data), CLOUD_DTYPE)
        # Most rows of the true line (the tracker drops some at min_peak 20 in the noise).
        assert len(records) > len(truth["line"]["xyz"]) / 2, (len(records), len(truth["line"]["xyz"]))
        in_camera = np.column_stack([records["x"], records["y"], records["z"], np.ones(len(records))]).astype(float)
        in_table = np.linalg.solve(camera_from_table, in_camera.T).T[:, :3]  # no table node: it stands at 0
        distance = CUBE.surface_distance(in_table) * 1000
        # The exact calibration leaves the tracker's noise: test_scan_action's bound for the cube's cuts.
        assert np.sqrt(np.mean(distance**2)) < 0.1 and np.mean(distance > 0.5) < 0.01, (
            np.sqrt(np.mean(distance**2)),
            np.mean(distance > 0.5),
        )
