"""Bags: rosbag2-compatible on disk (checked with the independent rosbags reader), recorded from and
played into a live graph of separate processes over DDS, with nothing lost."""

import json
from pathlib import Path

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import Image
from std_msgs.msg import String

from lprf.bag import BagError, BagReader, BagWriter
from lprf.bag.ros import message_class

ROOT = Path(__file__).resolve().parents[3]
COMMITTED_BAG = ROOT / "bags" / "sim_cube_scan"


def make_bag(path, frames=5, width=64, height=48, period_ns=50_000_000):
    with BagWriter(path, compression="zstd") as bag:
        bag.add_topic("/cam/image", "sensor_msgs/msg/Image")
        bag.add_topic("/note", "std_msgs/msg/String")
        for i in range(frames):
            img = Image(width=width, height=height, encoding="mono8", step=width)
            img.header.stamp.sec = 100 + i
            img.data = ((np.arange(width * height) + i * 7) % 256).astype(np.uint8).tobytes()
            t = 1_000_000_000 + i * period_ns
            bag.write("/cam/image", serialize_message(img), t)
            bag.write("/note", serialize_message(String(data=f"frame {i}")), t + 1)
    return path


def test_round_trip_and_rosbags_reads_it(tmp_path):
    path = make_bag(tmp_path / "bag")
    assert not (tmp_path / "bag.part").exists()
    reader = BagReader(path)
    assert {t: i.message_count for t, i in reader.topics.items()} == {"/cam/image": 5, "/note": 5}
    msgs = list(reader.messages(["/cam/image"]))
    img = deserialize_message(msgs[3].data, Image)
    assert img.header.stamp.sec == 103 and img.data[0] == 21
    store = get_typestore(Stores.ROS2_JAZZY)
    with RosbagsReader(path) as rb:
        counts = {c.topic: c.msgcount for c in rb.connections}
        assert counts == {"/cam/image": 5, "/note": 5}
        types = {c.topic: c.msgtype for c in rb.connections}
        assert types["/cam/image"] == "sensor_msgs/msg/Image"
        notes = [store.deserialize_cdr(raw, c.msgtype).data for c, _, raw in rb.messages() if c.topic == "/note"]
        assert notes == [f"frame {i}" for i in range(5)]


def test_committed_bag_is_standard():
    """The committed bag reads with rosbags, and its images agree with its ground truth."""
    store = get_typestore(Stores.ROS2_JAZZY)
    with RosbagsReader(COMMITTED_BAG) as rb:
        counts = {c.topic: c.msgcount for c in rb.connections}
        assert counts["/lprf/image_raw"] >= 10
        assert counts["/lprf/image_raw"] == counts["/lprf/camera_info"] == counts["/lprf/sim/truth"]
        images, truths = [], []
        for c, _, raw in rb.messages():
            msg = store.deserialize_cdr(raw, c.msgtype)
            if c.topic == "/lprf/image_raw":
                images.append(np.frombuffer(msg.data, np.uint8).reshape(msg.height, msg.width))
            elif c.topic == "/lprf/sim/truth":
                truths.append(json.loads(msg.data))
    for image, truth in zip(images, truths):
        line = truth["line"]
        # The brightest pixel of each truth row lies on the true line.
        rows = np.array(line["v"], int)
        cols = np.argmax(image[rows].astype(int), axis=1)
        assert np.median(np.abs(cols - np.array(line["u"]))) <= 1.0


def test_committed_lines_bag_is_standard_and_on_the_true_line():
    """The lines bag (the tracker's LaserLine, a custom type) reads with rosbags from the schema it
    carries, and its points lie on the simulator's true line."""
    from rosbags.highlevel import AnyReader

    with AnyReader([ROOT / "bags" / "sim_cube_lines"]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        assert counts["/lprf/laser_line"] == counts["/lprf/sim/truth"] == 36
        assert counts["/lprf/table/state"] == 3 * 36
        lines, truths = [], []
        for c, _, raw in reader.messages():
            msg = reader.deserialize(raw, c.msgtype)
            if c.topic == "/lprf/laser_line":
                lines.append(msg)
            elif c.topic == "/lprf/sim/truth":
                truths.append(json.loads(msg.data))
    errors = []
    for line, truth in zip(lines, truths):
        assert line.laser_off_subtracted and line.table_angle_valid and not line.undistorted
        true_u = dict(zip(np.round(truth["line"]["v"]).astype(int), truth["line"]["u"]))
        errors += [u - true_u[int(round(v))] for u, v in zip(line.u, line.v) if int(round(v)) in true_u]
    assert len(errors) > 5000 and np.median(np.abs(errors)) < 0.15


def test_truncated_bag_is_reported_with_how_much_was_readable(tmp_path, processes):
    path = make_bag(tmp_path / "bag", frames=40, width=320, height=240)
    mcap = next(path.glob("*.mcap"))
    data = mcap.read_bytes()
    mcap.write_bytes(data[: len(data) // 2])
    result = processes.run_lprf("bag", "info", str(path))
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    assert str(mcap) in result.stderr and "truncated" in result.stderr and "readable" in result.stderr
    assert f"of {len(data) // 2} bytes" in result.stderr


def test_garbage_file_is_reported(tmp_path, processes):
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"this is not an mcap file at all" * 10)
    result = processes.run_lprf("bag", "info", str(bad))
    assert result.returncode == 2 and "Traceback" not in result.stderr and str(bad) in result.stderr


def test_play_unknown_topic_lists_the_bags_topics(tmp_path, processes):
    path = make_bag(tmp_path / "bag")
    result = processes.run_lprf("bag", "play", str(path), "--topics", "/nope")
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert "/nope" in result.stderr and "/cam/image" in result.stderr and "/note" in result.stderr


def test_writer_refuses_to_overwrite(tmp_path):
    make_bag(tmp_path / "bag")
    with pytest.raises(BagError, match="exists already"):
        BagWriter(tmp_path / "bag")


def _same_messages(a, b):
    """Same messages in the same order (compared decoded: DDS may pad the CDR bytes differently)."""
    ra, rb = BagReader(a), BagReader(b)
    for topic, info in ra.topics.items():
        cls = message_class(info.type)
        da = [deserialize_message(m.data, cls) for m in ra.messages([topic])]
        db = [deserialize_message(m.data, cls) for m in rb.messages([topic])]
        assert len(da) == len(db), f"{topic}: {len(da)} played, {len(db)} recorded"
        assert da == db, topic


def test_play_drain_into_recorder_loses_nothing(tmp_path, processes):
    source = make_bag(tmp_path / "source", frames=60, width=640, height=480, period_ns=1_000_000)
    out = tmp_path / "recorded"
    recorder = processes.lprf("bag", "record", "/cam/image", "/note", "-o", str(out), "--max-messages", "120")
    player = processes.lprf("bag", "play", str(source), "--drain", "--wait-for-subscribers", "1")
    assert player.wait(120) == 0, processes.log(player)
    assert recorder.wait(60) == 0, processes.log(recorder)
    assert "recorded 120 message(s)" in recorder.stdout.read()
    _same_messages(source, out)
    with RosbagsReader(out) as rb:
        assert {c.topic: c.msgcount for c in rb.connections} == {"/cam/image": 60, "/note": 60}


def test_record_keeps_up_with_5mp_at_14fps(tmp_path, processes):
    """Original timing, 5 MP mono8 frames at 14 fps (the thesis camera): every frame is recorded."""
    source = make_bag(tmp_path / "source", frames=28, width=2592, height=1944, period_ns=71_428_571)
    out = tmp_path / "recorded"
    recorder = processes.lprf("bag", "record", "/cam/image", "/note", "-o", str(out), "--max-messages", "56")
    player = processes.lprf("bag", "play", str(source), "--wait-for-subscribers", "1")
    assert player.wait(120) == 0, processes.log(player)
    assert recorder.wait(60) == 0, processes.log(recorder)
    _same_messages(source, out)


def test_committed_bag_replays_into_the_graph(tmp_path, processes):
    out = tmp_path / "recorded"
    total = BagReader(COMMITTED_BAG).message_count
    recorder = processes.lprf("bag", "record", "-o", str(out), "--max-messages", str(total))  # every topic
    player = processes.lprf("bag", "play", str(COMMITTED_BAG), "--drain", "--wait-for-subscribers", "1")
    assert player.wait(120) == 0, processes.log(player)
    assert recorder.wait(60) == 0, processes.log(recorder)
    _same_messages(COMMITTED_BAG, out)


def test_topic_filter_and_loop(tmp_path, processes):
    source = make_bag(tmp_path / "source", frames=4)
    out = tmp_path / "recorded"
    recorder = processes.lprf("bag", "record", "/note", "/cam/image", "-o", str(out), "--max-messages", "12")
    player = processes.lprf(
        "bag", "play", str(source), "--topics", "/note", "--loop", "--drain", "--wait-for-subscribers", "1"
    )
    assert recorder.wait(60) == 0, processes.log(recorder)
    player.terminate()
    assert player.wait(30) == 0  # SIGTERM ends a looping player cleanly
    reader = BagReader(out)
    assert set(reader.topics) == {"/note"}  # /cam/image was never published
    notes = [deserialize_message(m.data, String).data for m in reader.messages()]
    assert notes == [f"frame {i % 4}" for i in range(12)]


def test_committed_calibration_bag_is_standard():
    """The calibration session's bag (a custom type nesting sensor_msgs/Image) reads with rosbags from the
    schema it carries: 20 camera views, 4 laser-off/on pairs, 12 table frames at their angles, mono images."""
    from rosbags.highlevel import AnyReader

    with AnyReader([ROOT / "bags" / "sim_calibration"]) as reader:
        frames = [
            reader.deserialize(raw, c.msgtype)
            for c, _, raw in reader.messages()
            if c.topic == "/lprf/calibration/collected"
        ]
    assert [f.step for f in frames] == ["camera"] * 20 + ["laser"] * 4 + ["table"] * 12
    assert all(f.image.encoding == "mono8" and len(f.image.data) == f.image.width * f.image.height for f in frames)
    assert all(
        len(f.laser_off_image.data) == (f.image.width * f.image.height if f.step == "laser" else 0) for f in frames
    )
    table = [f for f in frames if f.step == "table"]
    assert all(f.table_angle_valid for f in table)
    assert np.allclose(np.degrees([f.table_angle for f in table]), np.arange(0, 360, 30))
    assert {(f.board.pattern, f.board.cols, f.board.rows, f.board.square_mm) for f in frames} == {
        ("chessboard", 12, 9, 15.0)
    }


def test_a_topic_recorded_in_another_definition_of_its_type_is_refused_and_comments_do_not_count():
    """A bag recorded before CalibrationFrame carried its board holds bytes the new type cannot read."""
    from lprf.bag.msgdef import SEPARATOR, schema_text
    from lprf.bag.ros import check_definition
    from lprf.bag.storage import TopicInfo
    from lprf.errors import LprfError

    kind = "lprf_interfaces/msg/CalibrationFrame"
    current = schema_text(kind)
    check_definition(TopicInfo("/frames", kind, schema=current.replace("# camera, laser or table", "# steps")))
    check_definition(TopicInfo("/frames", kind))  # a bag without schemas: nothing to compare
    # rosbag2 lists the types used in another order (depth first, sorted): the same definition.
    main, *used = current.split(SEPARATOR + "\n")
    check_definition(TopicInfo("/frames", kind, schema=(SEPARATOR + "\n").join([main, *reversed(used)])))
    older = "\n".join(line for line in current.splitlines() if line != "CalibrationBoard board")
    with pytest.raises(LprfError, match="in another definition than this workspace's"):
        check_definition(TopicInfo("/frames", kind, schema=older))
    assert BagReader(ROOT / "bags" / "sim_calibration").topics["/lprf/calibration/collected"].schema == current


@pytest.mark.parametrize(
    "rule, words",
    [
        ("/a/b", "write FROM:=TO"),
        ("lprf:=/x", "write FROM:=TO"),
        ("/lprf/calibration/collected:=/a b", "write FROM:=TO"),
        ("/lprf/calibration/collected:=/lprf/sim/truth", "two of the bag's topics on one"),
        ("/lprf/nothing:=/x", "which this play does not publish"),
    ],
)
def test_bad_remaps_are_refused_with_the_reason(processes, rule, words):
    result = processes.run_lprf("bag", "play", str(ROOT / "bags" / "sim_calibration"), "--remap", rule, timeout=60)
    assert result.returncode == 2 and words in result.stderr and "Traceback" not in result.stderr, result.stderr
