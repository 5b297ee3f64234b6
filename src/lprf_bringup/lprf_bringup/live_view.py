"""`lprf live-view` (`python -m lprf_bringup.live_view`, `ros2 run lprf_bringup lprf_live_view`): the graph's clouds,
images,
laser lines and table state, live in the Foxglove app over a Foxglove WebSocket server (foxglove-sdk).

Messages stay serialised: each topic is taken from DDS as raw CDR bytes and sent on a channel with message
encoding `cdr` and a `ros2msg` schema holding the type's full definition (the text the project's MCAP bags
carry), as Foxglove's own ROS 2 bridge does, so the app decodes them natively. A topic is subscribed on the
ROS side only while a Foxglove client subscribes to its channel, so the camera still converts no image
while nobody looks (it publishes lazily). Images are forwarded at most `max_image_rate` times a second
each; the other frames are dropped."""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, replace

from lprf import names
from lprf.errors import LprfError

NODE_NAME = "lprf_live_view"
DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765
DEFAULT_MAX_IMAGE_RATE = 5.0
# Messages buffered per slow client before the oldest is dropped: the SDK's default (1024) could hold
# gigabytes of 5 MP images.
BACKLOG_MESSAGES = 256


@dataclass(frozen=True)
class Forward:
    topic: str  # relative: resolved in the live view node's namespace
    type_name: str
    qos: str  # a key of _qos_profiles()
    image: bool = False  # rate-limited to max_image_rate


FORWARDS = (
    Forward(names.CLOUD, "sensor_msgs/msg/PointCloud2", "sensor_data"),
    Forward(names.SCAN_CLOUD, "sensor_msgs/msg/PointCloud2", "latched"),
    Forward(names.IMAGE_RAW, "sensor_msgs/msg/Image", "sensor_data", image=True),
    Forward(names.IMAGE_LASER_OFF, "sensor_msgs/msg/Image", "sensor_data", image=True),
    Forward(names.LASER_LINE, "lprf_interfaces/msg/LaserLine", "lines"),
    Forward(names.TABLE_STATE, "lprf_interfaces/msg/TableState", "state"),
)


def _qos_profiles() -> dict:
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data

    return {
        "sensor_data": qos_profile_sensor_data,
        # The reconstruction node latches the last accumulated scan (reliable, transient local, depth 1).
        "latched": QoSProfile(
            depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL, reliability=ReliabilityPolicy.RELIABLE
        ),
        "lines": QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE),
        "state": QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE),
    }


def check_settings(host: str, port: int, max_image_rate: float):
    if not host:
        raise LprfError("host: give an address to listen on, e.g. 127.0.0.1 (this machine) or 0.0.0.0 (all)")
    if not 0 <= port <= 65535:
        raise LprfError(f"port {port}: give a TCP port from 1 to 65535 (0: any free port)")
    if not (math.isfinite(max_image_rate) and max_image_rate > 0):
        raise LprfError(f"max image rate {max_image_rate}: give a positive number of images per second")


def exposure_warning(host: str) -> str:
    """What binding to `host` exposes, when it reaches beyond this machine ('' for a loopback address):
    foxglove-sdk's WebSocket server has no client authentication (its TLS option encrypts, it does not
    tell who connects), so whoever reaches the port sees every forwarded topic."""
    import ipaddress

    try:
        local = host == "localhost" or ipaddress.ip_address(host).is_loopback
    except ValueError:  # a host name: it may resolve to any interface
        local = False
    if local:
        return ""
    return (
        f"serving on {host}, beyond this machine: the Foxglove WebSocket server has no authentication, so "
        "anyone who can reach the port sees every forwarded topic (clouds, camera images, laser lines). "
        "Keep the default 127.0.0.1 and reach it through an SSH tunnel (ssh -L 8765:127.0.0.1:8765 HOST), or "
        "firewall the port to trusted hosts (docs/security.md)"
    )


class RateLimit:
    """At most `rate` messages a second on average. The next slot is one interval after the last slot, not
    after the last message, so a 7.5 fps stream limited to 5 gives 5 a second, not every other frame (3.75)."""

    def __init__(self, rate: float):
        self.interval_ns = int(1e9 / rate)
        self.next_ns = None

    def due(self, now_ns: int) -> bool:
        if self.next_ns is not None and now_ns < self.next_ns:
            return False
        behind = self.next_ns is None or now_ns - self.next_ns >= self.interval_ns
        # Behind by a whole slot (the first message, or a pause): start again from now, no catch-up burst.
        self.next_ns = (now_ns if behind else self.next_ns) + self.interval_ns
        return True


class LiveView:
    """The Foxglove server and the ROS subscriptions that feed it, on `node`."""

    def __init__(self, node):
        import foxglove
        from rclpy.exceptions import InvalidParameterTypeException

        from lprf.bag.msgdef import schema_text
        from lprf.bag.ros import message_class

        self.node = node
        try:
            host = node.declare_parameter("host", DEFAULT_HOST).value
            port = node.declare_parameter("port", DEFAULT_PORT).value
            rate = float(node.declare_parameter("max_image_rate", DEFAULT_MAX_IMAGE_RATE).value)
        except InvalidParameterTypeException as exc:
            raise LprfError(f"{exc} (host: a string, port: an integer, max_image_rate: a number like 5.0)") from None
        check_settings(host, port, rate)
        self.qos = _qos_profiles()
        forwards = [replace(f, topic=node.resolve_topic_name(f.topic)) for f in FORWARDS]
        self.types = {f.topic: message_class(f.type_name) for f in forwards}
        self.lock = threading.Lock()
        self.forwards = {f.topic: f for f in forwards}
        self.viewers = {f.topic: set() for f in forwards}  # Foxglove client ids subscribed to the topic
        self.subscriptions = {}
        self.image_rates = {f.topic: RateLimit(rate) for f in forwards if f.image}
        self.closed = False
        self.channels = {
            f.topic: foxglove.Channel(
                f.topic,
                message_encoding="cdr",
                schema=foxglove.Schema(name=f.type_name, encoding="ros2msg", data=schema_text(f.type_name).encode()),
            )
            for f in forwards
        }
        try:
            self.server = foxglove.start_server(
                name="lprf",
                host=host,
                port=port,
                server_listener=_Listener(self),
                message_backlog_size=BACKLOG_MESSAGES,
            )
        except RuntimeError as exc:
            for channel in self.channels.values():
                channel.close()
            reason = str(exc).removeprefix("FoxgloveError: ")
            raise LprfError(
                f"cannot serve on {host}:{port}: {reason}. Is another live view or program using "
                "it? Choose another port (--port, or -p port:=N)"
            ) from None
        self.url = f"ws://{f'[{host}]' if ':' in host else host}:{self.server.port}"
        # A closure, not a bound method: the context keeps only weak references to methods.
        node.context.on_shutdown(lambda: self.close())
        warning = exposure_warning(host)
        if warning:
            node.get_logger().warn(warning)
        print(
            f"lprf live-view: serving {', '.join(self.forwards)} on {self.url} "
            f"(open in Foxglove: Open connection → Foxglove WebSocket → {self.url})",
            flush=True,
        )

    def viewer_subscribed(self, client_id: int, topic: str):
        with self.lock:
            if self.closed or topic not in self.viewers:
                return
            self.viewers[topic].add(client_id)
            if topic not in self.subscriptions:
                self.subscriptions[topic] = self._subscribe(self.forwards[topic])

    def viewer_unsubscribed(self, client_id: int, topic: str):
        with self.lock:
            if self.closed or topic not in self.viewers:
                return
            self.viewers[topic].discard(client_id)
            if not self.viewers[topic] and topic in self.subscriptions:
                self.node.destroy_subscription(self.subscriptions.pop(topic))
                self.node.get_logger().info(f"{topic}: no viewer left, unsubscribed")

    def _subscribe(self, forward: Forward):
        from rclpy.event_handler import SubscriptionEventCallbacks

        channel, topic = self.channels[forward.topic], forward.topic
        clock, logger = self.node.get_clock(), self.node.get_logger()

        def forward_message(data: bytes):
            if forward.image and not self._image_due(topic):
                return
            channel.log(data, log_time=clock.now().nanoseconds)

        def matched(info):
            logger.info(f"{topic}: forwarding from {info.current_count} publisher(s)")

        return self.node.create_subscription(
            self.types[topic],
            topic,
            forward_message,
            self.qos[forward.qos],
            raw=True,
            event_callbacks=SubscriptionEventCallbacks(matched=matched),
        )

    def _image_due(self, topic: str) -> bool:
        with self.lock:
            return self.image_rates[topic].due(time.monotonic_ns())

    def close(self):
        with self.lock:
            if self.closed:
                return
            self.closed = True
        self.server.stop()
        for channel in self.channels.values():
            channel.close()


class _Listener:
    """foxglove-sdk's ServerListener: which topics the Foxglove clients want."""

    def __init__(self, view: LiveView):
        self.view = view

    def on_subscribe(self, client, channel):
        self.view.viewer_subscribed(client.id, channel.topic)

    def on_unsubscribe(self, client, channel):
        self.view.viewer_unsubscribed(client.id, channel.topic)


def make_node(overrides: dict | None = None):
    """The node with its live view (kept alive by the node's context), once rclpy is initialised."""
    import rclpy
    from rclpy.parameter import Parameter

    overrides = [Parameter(name, value=value) for name, value in (overrides or {}).items()]
    node = rclpy.create_node(NODE_NAME, namespace=names.DEFAULT_NAMESPACE, parameter_overrides=overrides)
    try:
        LiveView(node)
    except LprfError:
        node.destroy_node()
        raise
    return node


def main(args=None) -> int:
    from lprf.node_main import run_nodes

    # One thread: no callback waits on another (see lprf.node_main; the images come at the frame rate).
    return run_nodes(lambda: [make_node()], NODE_NAME, threads=1, args=args)


def run_live_view(args) -> int:
    check_settings(args.host, args.port, args.max_image_rate)  # before ROS starts: a clear `lprf: error:`
    from lprf.node_main import run_nodes
    from lprf_bringup.bringup import checked_namespace

    overrides = {"host": args.host, "port": args.port, "max_image_rate": float(args.max_image_rate)}
    ros_args = ["--ros-args", "-r", f"__ns:={checked_namespace(args.namespace)}"]
    return run_nodes(lambda: [make_node(overrides)], "lprf live-view", threads=1, args=ros_args)


def register(sub):
    view = sub.add_parser(
        "live-view",
        help="stream the live graph to the Foxglove app (Foxglove WebSocket server)",
        description=__doc__.split("\n\n")[0],
    )
    view.add_argument(
        "--host",
        default=DEFAULT_HOST,
        help=f"address to listen on (default {DEFAULT_HOST}: this machine only; 0.0.0.0: every interface, "
        "with no authentication: a warning says so)",
    )
    view.add_argument(
        "--port",
        type=int,
        default=DEFAULT_PORT,
        help=f"TCP port (default {DEFAULT_PORT}, Foxglove's; 0: any free port, printed)",
    )
    view.add_argument(
        "--max-image-rate",
        type=float,
        default=DEFAULT_MAX_IMAGE_RATE,
        metavar="HZ",
        help=f"images forwarded per second and topic, the rest dropped (default {DEFAULT_MAX_IMAGE_RATE:g})",
    )
    view.add_argument(
        "--namespace",
        default=names.DEFAULT_NAMESPACE,
        help=f"the node set's namespace (default {names.DEFAULT_NAMESPACE}; see lprf up --namespace)",
    )
    view.set_defaults(handler=run_live_view)


if __name__ == "__main__":
    raise SystemExit(main())
