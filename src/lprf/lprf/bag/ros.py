"""Recording and playing bags on a live ROS 2 graph (rclpy). Messages stay serialised end to end:
recording takes raw CDR bytes from DDS and playing publishes them as they are, so nothing is decoded."""

from __future__ import annotations

import importlib
import os
import subprocess
import time
from pathlib import Path

import rclpy
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from lprf.errors import LprfError
from lprf.node_main import quiet_after_shutdown

from .msgdef import fields_of, schema_text, split_type
from .storage import BagReader, BagWriter, TopicInfo


def message_class(type_name: str) -> type:
    package, name = split_type(type_name)
    try:
        return getattr(importlib.import_module(f"{package}.msg"), name)
    except (ImportError, AttributeError):
        raise LprfError(
            f"message type {type_name} is not installed here; install its package "
            "(or build the workspace) and source tools/env.sh"
        ) from None


def _qos_dict(qos: QoSProfile) -> dict:
    return {
        "history": int(qos.history),
        "depth": int(qos.depth),
        "reliability": int(qos.reliability),
        "durability": int(qos.durability),
    }


class Recorder(Node):
    """Subscribes to the wanted topics as their publishers appear, matching their QoS, and writes every
    message with its receive time (log time) and source time (publish time)."""

    def __init__(self, writer: BagWriter, topics: list[str] | None = None, depth: int = 100) -> None:
        super().__init__("lprf_bag_recorder")
        self.writer = writer
        self.wanted = set(topics) if topics else None
        self.depth = depth
        self._subs = {}
        self._announced, self._types = set(), {}
        self.create_timer(0.1, self.discover)
        self.discover()

    def discover(self) -> None:
        # "recording TOPIC" once the subscription has matched a publisher, not when it is made. That is this
        # side's match only: the publisher may learn of the recorder a moment later, and what it sends
        # before reaches no one (a test that must lose nothing awaits the publisher's side too).
        for name, sub in self._subs.items():
            if name not in self._announced and sub.get_publisher_count() > 0:
                self._announced.add(name)
                self.get_logger().info(f"recording {name} ({self._types[name]})")
        for name, types in self.get_topic_names_and_types():
            if name in self._subs or (self.wanted is not None and name not in self.wanted):
                continue
            if self.wanted is None and name in ("/rosout", "/parameter_events"):
                continue
            publishers = self.get_publishers_info_by_topic(name)
            if not publishers:
                continue
            # Best effort if any publisher is, so that every publisher matches; transient local only if all are.
            best_effort = any(p.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for p in publishers)
            latched = all(p.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in publishers)
            qos = QoSProfile(
                history=HistoryPolicy.KEEP_LAST,
                depth=self.depth,
                reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE,
                durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
            )
            self.writer.add_topic(name, types[0], _qos_dict(publishers[0].qos_profile))
            self._subs[name] = self.create_subscription(
                message_class(types[0]),
                name,
                lambda data, info, topic=name: self._on_message(topic, data, info),
                qos,
                raw=True,
            )
            self._types[name] = types[0]

    def _on_message(self, topic, data, info):
        self.writer.write(topic, data, int(info["received_timestamp"]), int(info["source_timestamp"]))


def check_definition(topic: TopicInfo) -> None:
    """Refuses a topic whose messages the bag holds in another definition of their type than this
    workspace's: its bytes would not read as this type (a bag recorded before a field was added)."""
    if not topic.schema:
        return
    if fields_of(topic.schema) != fields_of(schema_text(topic.type)):
        raise LprfError(
            f"the bag's {topic.name} holds {topic.type} in another definition than this workspace's (its fields "
            "differ: recorded with another version of the interfaces), so its messages cannot be played as "
            "this type; record it again, or play it where the definitions match"
        )


class Player(Node):
    """Publishes a bag's messages: with their original timing scaled by `rate`, or (`drain`) each as soon
    as every subscriber has acknowledged the previous one, which loses nothing on reliable subscriptions."""

    def __init__(
        self,
        reader: BagReader,
        topics: list[str] | None = None,
        rate: float = 1.0,
        drain: bool = False,
        loop: bool = False,
        wait_for_subscribers: int = 0,
        subscriber_timeout: float = 10.0,
        remap: dict | None = None,
    ) -> None:
        super().__init__("lprf_bag_player")
        self.reader, self.rate, self.drain, self.loop = reader, rate, drain, loop
        self.topics = list(topics) if topics else sorted(reader.topics)
        unknown = sorted(set(self.topics) - set(reader.topics))
        if unknown:
            raise LprfError(
                f"the bag has no topic {', '.join(unknown)}; its topics: {', '.join(sorted(reader.topics))}"
            )
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_ALL if drain else HistoryPolicy.KEEP_LAST,
            depth=100,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.VOLATILE,
        )
        remap = remap or {}
        unknown = sorted(set(remap) - set(self.topics))
        if unknown:
            raise LprfError(
                f"--remap names {', '.join(unknown)}, which this play does not publish; its topics: "
                f"{', '.join(self.topics)}"
            )
        for t in self.topics:
            check_definition(reader.topics[t])
        self.publishers_ = {
            t: self.create_publisher(message_class(reader.topics[t].type), remap.get(t, t), qos) for t in self.topics
        }
        self.wait_for_subscribers = wait_for_subscribers
        self.subscriber_timeout = subscriber_timeout
        self.published = {t: 0 for t in self.topics}

    def _await_subscribers(self):
        deadline = time.monotonic() + self.subscriber_timeout
        while any(p.get_subscription_count() < self.wait_for_subscribers for p in self.publishers_.values()):
            if time.monotonic() > deadline:
                missing = [
                    t for t, p in self.publishers_.items() if p.get_subscription_count() < self.wait_for_subscribers
                ]
                raise LprfError(
                    f"no {self.wait_for_subscribers} subscriber(s) on {', '.join(missing)} within "
                    f"{self.subscriber_timeout:.0f} s; start them first or drop --wait-for-subscribers"
                )
            rclpy.spin_once(self, timeout_sec=0.05)

    def play(self) -> None:
        with quiet_after_shutdown(self.context):
            self._await_subscribers()
            while self._play_once() and self.loop:
                pass
            # Exiting with samples still in flight would lose them: wait until every subscriber has them.
            for p in self.publishers_.values():
                p.wait_for_all_acked(Duration(seconds=30))

    def _play_once(self) -> bool:
        """Plays the bag once; False when interrupted by a shutdown."""
        start_wall = first = None
        for msg in self.reader.messages(self.topics):
            if not self.context.ok():
                return False
            if self.drain:
                self.publishers_[msg.topic].wait_for_all_acked(Duration(seconds=30))
            elif start_wall is not None:
                due = start_wall + (msg.log_time - first) / 1e9 / self.rate
                delay = due - time.monotonic()
                if delay > 0:
                    time.sleep(delay)  # keeping the recorded timing is the point here
            self.publishers_[msg.topic].publish(msg.data)
            self.published[msg.topic] += 1
            if start_wall is None:
                # The clock starts after the first publish, which pays the transport's one-off set-up.
                start_wall, first = time.monotonic(), msg.log_time
        return True


def record(
    out: str | Path,
    topics: list[str] | None = None,
    duration: float | None = None,
    max_messages: int | None = None,
    compression: str = "none",
) -> BagWriter:
    """Records until SIGINT/SIGTERM, `duration` seconds or `max_messages` messages; returns the writer."""
    rclpy.init()
    writer = BagWriter(out, compression=compression)
    node = Recorder(writer, topics)
    end = None if duration is None else time.monotonic() + duration
    try:
        while rclpy.ok():
            rclpy.spin_once(node, timeout_sec=0.1)
            if end is not None and time.monotonic() >= end:
                break
            if max_messages is not None and writer.message_count >= max_messages:
                break
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        writer.close()
    return writer


def start_recording(
    bag: str | Path, topics: list, env: dict | None = None, timeout: float = 30.0, max_messages: int = 0
) -> subprocess.Popen:
    """`lprf bag record` in a process of its own, returned once its subscription to every topic has matched
    a publisher (it logs "recording TOPIC" then; the publishers' side may match a moment later); stop it
    with SIGINT, or, with `max_messages`, await its end after that many (on a loaded machine the recorder
    may lag a subscriber that has them all, and a SIGINT then would cut its last ones)."""
    import re
    import sys

    from lprf.process_output import OutputLines

    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "lprf.cli",
            "bag",
            "record",
            "-o",
            str(bag),
            *(["--max-messages", str(max_messages)] if max_messages else []),
            *topics,
        ],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    output = OutputLines(proc.stderr)
    try:
        for topic in topics:
            output.expect(rf"recording {re.escape(topic)} \(", timeout, seen_too=True)
    except LprfError as exc:
        proc.kill()
        proc.wait()
        raise LprfError(f"the bag recorder did not subscribe to {topic}: {exc}") from None
    return proc


def play(
    path: str | Path,
    topics: list[str] | None = None,
    rate: float = 1.0,
    drain: bool = False,
    loop: bool = False,
    wait_for_subscribers: int = 0,
    remap: dict | None = None,
) -> tuple[BagReader, dict]:
    reader = BagReader(path)
    if drain and "FASTRTPS_DEFAULT_PROFILES_FILE" not in os.environ:  # set by tools/env.sh; see the file
        os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(Path(__file__).parents[1] / "fastdds_profiles.xml")
    rclpy.init()
    try:
        node = Player(reader, topics, rate, drain, loop, wait_for_subscribers, remap=remap)
        try:
            node.play()
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        published = dict(node.published)
        node.destroy_node()
    finally:
        rclpy.try_shutdown()
    return reader, published


def compare(path_a: str | Path, path_b: str | Path) -> dict:
    """Per topic of bag A: (count in A, count in B, whether B holds the same messages in the same order).
    Messages are compared decoded, since DDS may pad the same message's CDR bytes differently."""
    from rclpy.serialization import deserialize_message

    a, b = BagReader(path_a), BagReader(path_b)
    out = {}
    for topic, info in sorted(a.topics.items()):
        cls = message_class(info.type)
        ma = [deserialize_message(m.data, cls) for m in a.messages([topic])]
        mb = [deserialize_message(m.data, cls) for m in b.messages([topic])] if topic in b.topics else []
        out[topic] = (len(ma), len(mb), ma == mb)
    return out
