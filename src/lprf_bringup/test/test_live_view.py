"""The Foxglove live view (`lprf live-view`) as the Foxglove app sees it: a WebSocket client speaking the
Foxglove WebSocket protocol to the real process, fed over DDS; its bad input; the RViz config against the
topics the nodes publish; and the committed bags holding what the Foxglove app needs to open them."""

import contextlib
import json
import re
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from lprf.process_output import OutputLines

ROOT = Path(__file__).resolve().parents[3]
SUBPROTOCOL = "foxglove.sdk.v1"  # the one foxglove-sdk's server accepts
MESSAGE_DATA = 0x01  # binary opcode: subscription id (u32), log time (u64), payload


class FoxgloveClient:
    """The Foxglove app's side of the Foxglove WebSocket protocol: advertisements, subscribe, message data."""

    def __init__(self, ws):
        self.ws = ws
        self.channels = {}  # topic -> the advertised channel (id, encoding, schema...)
        self.subscriptions = {}  # subscription id -> topic

    def wait_for_channels(self, topics, timeout=10):
        deadline = time.monotonic() + timeout
        while not set(topics) <= set(self.channels):
            frame = self.ws.recv(timeout=max(0.0, deadline - time.monotonic()))
            if isinstance(frame, str):
                op = json.loads(frame)
                if op["op"] == "advertise":
                    self.channels.update({c["topic"]: c for c in op["channels"]})
        return self.channels

    def subscribe(self, topic):
        sub_id = len(self.subscriptions) + 1
        self.subscriptions[sub_id] = topic
        self.ws.send(
            json.dumps({"op": "subscribe", "subscriptions": [{"id": sub_id, "channelId": self.channels[topic]["id"]}]})
        )

    def receive(self, topic, timeout=20):
        """The next message on `topic`: (log time ns, payload)."""
        deadline = time.monotonic() + timeout
        while True:
            frame = self.ws.recv(timeout=max(0.0, deadline - time.monotonic()))
            if isinstance(frame, bytes) and frame[0] == MESSAGE_DATA:
                sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
                if self.subscriptions.get(sub_id) == topic:
                    return log_time, frame[13:]


@contextlib.contextmanager
def foxglove_client(url):
    from websockets.sync.client import connect

    with connect(url, subprotocols=[SUBPROTOCOL], max_size=None, open_timeout=10) as ws:
        yield FoxgloveClient(ws)


class Matches:
    """A publisher's matched events: how many subscriptions it has, awaited without polling."""

    def __init__(self):
        self.count, self.changed = 0, threading.Condition()

    def __call__(self, info):
        with self.changed:
            self.count = info.current_count
            self.changed.notify_all()

    def wait_for(self, predicate, timeout=30):
        with self.changed:
            return self.changed.wait_for(lambda: predicate(self.count), timeout)


def matched_publisher(node, msg_type, topic, qos):
    from rclpy.event_handler import PublisherEventCallbacks

    matches = Matches()
    return node.create_publisher(
        msg_type, topic, qos, event_callbacks=PublisherEventCallbacks(matched=matches)
    ), matches


def start_view(processes, *args):
    proc = processes.lprf("live-view", "--port", "0", *args, stderr=subprocess.PIPE)
    out = OutputLines(proc.stdout, proc.stderr)
    url = out.expect(
        r"on (ws://127\.0\.0\.1:\d+) \(open in Foxglove: Open connection → Foxglove WebSocket", 30, seen_too=True
    ).group(1)
    return out, url


def cloud(n=7):
    import numpy as np
    from sensor_msgs.msg import PointCloud2, PointField

    points = np.arange(n * 3, dtype="<f4").reshape(n, 3) / 1000.0
    msg = PointCloud2(
        height=1,
        width=n,
        is_bigendian=False,
        is_dense=True,
        point_step=12,
        row_step=12 * n,
        fields=[PointField(name=a, offset=4 * i, datatype=PointField.FLOAT32, count=1) for i, a in enumerate("xyz")],
        data=points.tobytes(),
    )
    msg.header.frame_id = "lprf_table"
    msg.header.stamp.sec, msg.header.stamp.nanosec = 1234, 567
    return msg


@pytest.mark.timeout(120)
def test_a_foxglove_client_gets_the_cloud_and_lines_as_published_with_their_ros2msg_schemas(processes, ros_node):
    from lprf_interfaces.msg import LaserLine
    from mcap.records import Schema
    from mcap_ros2.decoder import DecoderFactory
    from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import PointCloud2

    from lprf.bag.msgdef import schema_text

    out, url = start_view(processes)
    cloud_pub, cloud_matches = matched_publisher(ros_node, PointCloud2, "/lprf/cloud", qos_profile_sensor_data)
    line_pub, line_matches = matched_publisher(
        ros_node, LaserLine, "/lprf/laser_line", QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
    )
    with foxglove_client(url) as client:
        channels = client.wait_for_channels(
            [
                "/lprf/cloud",
                "/lprf/scan",
                "/lprf/image_raw",
                "/lprf/image_laser_off",
                "/lprf/laser_line",
                "/lprf/table/state",
            ]
        )
        for topic, type_name in (
            ("/lprf/cloud", "sensor_msgs/msg/PointCloud2"),
            ("/lprf/laser_line", "lprf_interfaces/msg/LaserLine"),
        ):
            assert channels[topic]["encoding"] == "cdr"
            assert channels[topic]["schemaEncoding"] == "ros2msg"
            assert channels[topic]["schemaName"] == type_name
            # The full definition, dependencies included, exactly as the bags carry it.
            assert channels[topic]["schema"] == schema_text(type_name)
        assert "MSG: std_msgs/Header" in channels["/lprf/laser_line"]["schema"]
        client.subscribe("/lprf/cloud")
        client.subscribe("/lprf/laser_line")
        # Both sides matched (the view subscribes only once a client asks): a best-effort message is not lost.
        for topic, matches in (("/lprf/cloud", cloud_matches), ("/lprf/laser_line", line_matches)):
            out.expect(rf"{topic}: forwarding from 1 publisher", 30, seen_too=True)
            assert matches.wait_for(lambda n: n == 1), f"the view's {topic} subscription never matched"

        sent_cloud = cloud()
        sent_line = LaserLine(
            image_width=648,
            image_height=486,
            u=[10.5, 11.25],
            v=[3.0, 4.0],
            peak_intensity=[200.0, 180.0],
            width=[1.5, 1.6],
            quality=[1.0, 0.9],
            table_angle_valid=True,
            table_angle=0.5,
            frame_sequence=42,
        )
        sent_line.header.frame_id = "lprf_camera_optical_frame"
        before = time.time_ns()
        cloud_pub.publish(sent_cloud)
        line_pub.publish(sent_line)
        cloud_time, cloud_payload = client.receive("/lprf/cloud")
        line_time, line_payload = client.receive("/lprf/laser_line")
        assert deserialize_message(cloud_payload, PointCloud2) == sent_cloud
        assert deserialize_message(line_payload, LaserLine) == sent_line
        assert before - 1e9 < cloud_time < time.time_ns() + 1e9 and before - 1e9 < line_time < time.time_ns() + 1e9
        # The app decodes with the advertised schema alone (it has no lprf_interfaces): so does mcap-ros2.
        schema = Schema(
            id=1,
            name="lprf_interfaces/msg/LaserLine",
            encoding="ros2msg",
            data=channels["/lprf/laser_line"]["schema"].encode(),
        )
        decoded = DecoderFactory().decoder_for("cdr", schema)(line_payload)
        assert list(decoded.u) == [10.5, 11.25] and decoded.frame_sequence == 42
        assert decoded.header.frame_id == "lprf_camera_optical_frame"


@pytest.mark.timeout(120)
def test_images_are_forwarded_at_most_at_the_rate_and_unsubscribed_when_no_viewer_is_left(processes, ros_node):
    from rclpy.qos import qos_profile_sensor_data
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import Image

    out, url = start_view(processes, "--max-image-rate", "1")
    image_pub, matches = matched_publisher(ros_node, Image, "/lprf/image_raw", qos_profile_sensor_data)
    with foxglove_client(url) as client:
        client.wait_for_channels(["/lprf/image_raw"])
        client.subscribe("/lprf/image_raw")
        out.expect(r"/lprf/image_raw: forwarding from 1 publisher", 30, seen_too=True)
        assert matches.wait_for(lambda n: n == 1)

        def image(seq):
            msg = Image(width=4, height=2, encoding="mono8", step=4, data=bytes(range(seq, seq + 8)))
            msg.header.stamp.sec = seq
            return msg

        # A burst well within one second: the view forwards one of it (its reader queue keeps the last 5).
        for seq in range(10):
            image_pub.publish(image(seq))
        time.sleep(1.2)  # the rate's interval passes: no event marks it
        image_pub.publish(image(100))
        stamps = []
        while 100 not in stamps:
            stamps.append(deserialize_message(client.receive("/lprf/image_raw")[1], Image).header.stamp.sec)
        assert len(stamps) == 2 and stamps[0] in range(10), stamps
    # The last viewer gone, the view drops its subscription: the camera converts no image for it.
    out.expect(r"/lprf/image_raw: no viewer left, unsubscribed", 30, seen_too=True)
    assert matches.wait_for(lambda n: n == 0), "the view kept its /lprf/image_raw subscription"


@pytest.mark.timeout(120)
def test_bad_port_rate_or_parameter_is_one_clear_line_and_exit_code_2(processes):
    listening = socket.socket()
    listening.bind(("127.0.0.1", 0))
    listening.listen()
    busy = listening.getsockname()[1]
    cases = [
        ([sys.executable, "-m", "lprf.cli", "live-view", "--port", "70000"], "port 70000: give a TCP port"),
        (
            [sys.executable, "-m", "lprf.cli", "live-view", "--max-image-rate", "0"],
            "max image rate 0.0: give a positive",
        ),
        (
            [sys.executable, "-m", "lprf.cli", "live-view", "--port", str(busy)],
            f"cannot serve on 127.0.0.1:{busy}: .*Address already in use",
        ),
        ([sys.executable, "-m", "lprf_bringup.live_view", "--ros-args", "-p", "port:=abc"], "expecting type 'INTEGER'"),
    ]
    try:
        for argv, message in cases:
            result = subprocess.run(argv, env=processes.env, capture_output=True, text=True, timeout=60, cwd=ROOT)
            output = result.stdout + result.stderr
            assert result.returncode == 2, (argv, output)
            assert re.search(message, output), (argv, output)
            assert "Traceback" not in output and len(output.strip().splitlines()) == 1, (argv, output)
    finally:
        listening.close()


@pytest.mark.parametrize(
    "host, local",
    [("127.0.0.1", True), ("127.0.0.2", True), ("::1", True), ("localhost", True), ("0.0.0.0", False)]
    + [("::", False), ("192.168.1.20", False), ("rig-pc.lab", False)],
)
def test_binding_beyond_this_machine_is_warned_of(host, local):
    from lprf_bringup.live_view import exposure_warning

    warning = exposure_warning(host)
    assert (warning == "") == local and (local or ("no authentication" in warning and host in warning))


def test_the_warning_is_logged_when_the_live_view_starts_on_every_interface(processes):
    proc = processes.lprf("live-view", "--port", "0", "--host", "0.0.0.0", stderr=subprocess.PIPE)
    out = OutputLines(proc.stdout, proc.stderr)
    out.expect(r"serving on 0\.0\.0\.0, beyond this machine: the Foxglove WebSocket server has no authentication", 30)


@pytest.mark.parametrize(
    "fps, rate, seconds, expected",
    [
        (7.5, 5.0, 10, 50),  # a little faster than the limit: the limit, not every other frame
        (14.0, 5.0, 10, 50),
        (3.0, 5.0, 10, 30),  # slower: every frame
        (1000.0, 1.0, 0.5, 1),  # a burst: one
    ],
)
def test_the_image_rate_limit_passes_the_rate_on_average(fps, rate, seconds, expected):
    from lprf_bringup.live_view import RateLimit

    limit = RateLimit(rate)
    frames = [round(5e9 + i * 1e9 / fps) for i in range(int(seconds * fps))]
    passed = [t for t in frames if limit.due(t)]
    assert abs(len(passed) - expected) <= 1, len(passed)
    # Never two in one slot's window: any two passed frames one interval apart or more, give or take a frame.
    assert all(b - a >= 1e9 / rate - 1e9 / fps for a, b in zip(passed, passed[1:]))


def test_a_profile_can_add_the_live_view_as_a_node(tmp_path):
    from lprf_bringup.bringup import load_profile, ros_package_and_executable

    (tmp_path / "rig.yaml").write_text(
        "nodes:\n  live_view: {module: lprf_bringup.live_view, executable: lprf_live_view}\n"
    )
    spec = load_profile(str(tmp_path / "rig.yaml"), tmp_path, tmp_path).processes[0]
    assert spec.argv[:2] == ["-m", "lprf_bringup.live_view"]
    package, executable = ros_package_and_executable(spec)
    assert f'"{executable} = lprf_bringup.live_view:main"' in (ROOT / "src" / package / "setup.py").read_text()


def test_committed_bags_hold_what_the_foxglove_app_opens():
    """The ros2 MCAP profile, CDR messages, and ros2msg schemas that decode every message on their own."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    bags = sorted(ROOT.glob("bags/*/*.mcap"))
    assert bags
    for path in bags:
        with open(path, "rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            assert reader.get_header().profile == "ros2", path
            summary = reader.get_summary()
            assert summary.channels, path
            for channel in summary.channels.values():
                schema = summary.schemas[channel.schema_id]
                assert channel.message_encoding == "cdr", (path, channel.topic)
                assert schema.encoding == "ros2msg" and schema.data.strip(), (path, channel.topic)
            decoded = {}
            for _, channel, _, _ in reader.iter_decoded_messages():
                decoded[channel.id] = decoded.get(channel.id, 0) + 1
            assert decoded == {c: n for c, n in summary.statistics.channel_message_counts.items() if n}, path
