"""The rotary-table node: publishes the table's state, serves the RotateTable action and the home and
stop services, survives faults (reconnects when the device returns). Thin: the protocol lives in the
backend (lprf_table.mars8); this converts messages, declares parameters and supervises."""

from __future__ import annotations

import math
import tempfile
import threading
import time
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from lprf_interfaces.action import RotateTable
from lprf_interfaces.msg import TableState
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.action import CancelResponse
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from lprf import names
from lprf.actions import ReliableActionServer, serve
from lprf.node_main import quiet_after_shutdown, run_node
from lprf.outage import OutageLog

from .backend import FAULT_DISCONNECTED, FAULT_NONE, FAULT_PROTOCOL, FAULT_STALL, FAULT_TIMEOUT, TableError
from .mars8 import Mars8Backend

BACKENDS = {"mars8": Mars8Backend}
OUTAGES = (FAULT_DISCONNECTED, FAULT_TIMEOUT, FAULT_PROTOCOL)  # the link, not the controller, is at fault


def _float(node, name, default, lo, hi, text):
    return node.declare_parameter(
        name,
        default,
        ParameterDescriptor(description=text, floating_point_range=[FloatingPointRange(from_value=lo, to_value=hi)]),
    ).value


class TableNode(Node):
    def __init__(self):
        super().__init__("lprf_table", namespace=names.DEFAULT_NAMESPACE)
        p = self.declare_parameter
        self.port = p(
            "port",
            "sim",
            ParameterDescriptor(
                description="serial device of the controller (e.g. /dev/ttyACM0); 'sim' starts the built-in MARS 8 "
                "simulator"
            ),
        ).value
        self.backend_name = p(
            "backend", "mars8", ParameterDescriptor(description=f"controller: {', '.join(BACKENDS)}")
        ).value
        self.axis = p("axis", "A", ParameterDescriptor(description="controller axis letter")).value
        self.counts_per_rev = p(
            "counts_per_rev",
            10000,
            ParameterDescriptor(
                description="encoder counts per table revolution",
                integer_range=[IntegerRange(from_value=1, to_value=100_000_000, step=1)],
            ),
        ).value
        self.speed = math.radians(_float(self, "speed_deg_s", 30.0, 0.01, 3600.0, "default speed, deg/s"))
        self.accel = math.radians(_float(self, "acceleration_deg_s2", 60.0, 0.01, 36000.0, "acceleration, deg/s^2"))
        self.speed_scale = _float(self, "speed_scale", 1.0, 1e-9, 1e9, "controller REGMS units per count/s")
        self.accel_scale = _float(self, "acceleration_scale", 1.0, 1e-9, 1e9, "controller REGACC units per count/s^2")
        self.min_angle = math.radians(_float(self, "min_angle_deg", -3600.0, -1e6, 1e6, "lowest allowed target, deg"))
        self.max_angle = math.radians(_float(self, "max_angle_deg", 3600.0, -1e6, 1e6, "highest allowed target, deg"))
        self.rate = _float(self, "state_rate_hz", 100.0, 1.0, 500.0, "state publishing (and encoder polling) rate")
        self.reconnect_period = _float(self, "reconnect_period_s", 0.25, 0.05, 60.0, "retry period while disconnected")
        self.motion_timeout = _float(self, "motion_timeout_s", 120.0, 1.0, 3600.0, "longest allowed motion")
        timeout = _float(self, "command_timeout_s", 0.5, 0.05, 10.0, "reply timeout of one command")
        if self.backend_name not in BACKENDS:
            raise TableError(f"unknown backend '{self.backend_name}'; choose one of: {', '.join(BACKENDS)}", 0)
        if self.min_angle >= self.max_angle:
            raise TableError("min_angle_deg must be below max_angle_deg", 0)

        self.simulator = None
        if self.port == "sim":
            from .mars8_sim import Mars8Simulator

            link = Path(tempfile.mkdtemp(prefix="lprf-mars8-")) / "ttyMARS8"
            self.simulator = Mars8Simulator(link, axes=self.axis, counts_per_rev=self.counts_per_rev).start()
            self.port = str(link)
            self.get_logger().info(f"built-in MARS 8 simulator on {self.port}")
        self.backend = BACKENDS[self.backend_name](
            self.port, self.axis, self.counts_per_rev, timeout, self.speed_scale, self.accel_scale
        )
        self.state = TableState()
        self.state.fault_code = FAULT_DISCONNECTED
        self.state.fault_text = "not connected yet"
        self.version = ""
        self.reconnects = 0
        self.version_seen = False  # connected once: a connection from now on is a reconnection
        self.outage = OutageLog(self.get_logger())
        self._last_time = None
        self._last_attempt = 0.0
        self._motion_lock = threading.Lock()
        self._connect_lock = threading.Lock()

        self.state_pub = self.create_publisher(TableState, names.TABLE_STATE, 10)
        self.joint_pub = self.create_publisher(JointState, names.TABLE_JOINT_STATES, 10)
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.create_timer(1.0, self._publish_diagnostics, callback_group=MutuallyExclusiveCallbackGroup())
        work = ReentrantCallbackGroup()
        serve(self, Trigger, names.TABLE_HOME, self._home, callback_group=work)
        serve(self, Trigger, names.TABLE_STOP, self._stop, callback_group=work)
        self.action = ReliableActionServer(
            self,
            RotateTable,
            names.TABLE_ROTATE,
            self._execute,
            cancel_callback=lambda _: CancelResponse.ACCEPT,
            callback_group=work,
        )
        self._try_connect()
        # The state is polled by a thread of its own on a fixed schedule: executor timers drift under load.
        self._stopping = threading.Event()
        self._poller = threading.Thread(target=self._poll_loop, name="table-state", daemon=True)
        self._poller.start()

    # ---- connection and state ---------------------------------------------------------------------
    def _try_connect(self):
        with self._connect_lock:
            if self.backend.connected:
                return
            self._last_attempt = time.monotonic()
            try:
                self.version = self.backend.connect()
                self._set_speed(self.speed)
            except TableError as exc:
                self._set_fault(exc.code, str(exc))
                return
            if self.version_seen:
                self.reconnects += 1
            self.version_seen = True
            self._set_fault(FAULT_NONE, "")
            self.get_logger().info(f"connected to {self.version} on {self.port}")

    def _set_fault(self, code, text):
        """The state's fault. A lost or silent link, or a device that is no MARS 8, is an outage: logged
        once, then as a throttled reminder, and its end once. Another fault (a FAIL!, a stall) on a working
        link is logged when it changes."""
        if code in OUTAGES:
            self.outage.fault(text)
        elif code != FAULT_NONE and (code, text) != (self.state.fault_code, self.state.fault_text):
            self.get_logger().error(text)
        if code not in OUTAGES and self.outage.active:
            self.outage.cleared(f"the table is back on {self.port}")
        self.state.fault_code, self.state.fault_text = code, text

    def _set_speed(self, speed):
        """Speed (rad/s) and the configured acceleration, in encoder counts for the controller."""
        counts_per_rad = self.counts_per_rev / (2 * math.pi)
        self.backend.set_speed(speed * counts_per_rad, self.accel * counts_per_rad)

    def counts_to_angle(self, counts):
        return counts * 2 * math.pi / self.counts_per_rev

    def angle_to_counts(self, angle):
        return int(round(angle * self.counts_per_rev / (2 * math.pi)))

    def _poll_loop(self):
        with quiet_after_shutdown(self.context):
            self._poll_on_schedule()

    def _poll_on_schedule(self):
        period = 1.0 / self.rate
        next_time = time.monotonic()
        while not self._stopping.wait(max(0.0, next_time - time.monotonic())):
            self._poll()
            next_time += period
            if next_time < time.monotonic() - period:  # fell far behind: resume the schedule, no burst
                next_time = time.monotonic()

    def _poll(self):
        now = time.monotonic()
        if not self.backend.connected:
            # The last connection attempt's reason (a missing port, a device that is no MARS 8) stays.
            if self.state.fault_code not in (FAULT_DISCONNECTED, FAULT_PROTOCOL):
                self._set_fault(FAULT_DISCONNECTED, f"{self.port} disconnected; waiting for it to return")
            self.state.moving = False
            if now - self._last_attempt >= self.reconnect_period:
                self._try_connect()
        else:
            try:
                counts = self.backend.position()
                angle = self.counts_to_angle(counts)
                if self._last_time is not None and now > self._last_time:
                    self.state.velocity = (angle - self.state.angle) / (now - self._last_time)
                self._last_time = now
                self.state.angle = angle
                if self.state.fault_code not in (FAULT_NONE, FAULT_STALL):
                    self._set_fault(FAULT_NONE, "")
            except TableError as exc:
                self._set_fault(exc.code, str(exc))
        self._publish_state()

    def _publish_state(self):
        stamp = self.get_clock().now().to_msg()
        self.state.header.stamp = stamp
        self.state.header.frame_id = names.frame_id(names.TABLE_FRAME, self.get_namespace())
        self.state_pub.publish(self.state)
        joint = JointState(name=["lprf_table_joint"], position=[self.state.angle], velocity=[self.state.velocity])
        joint.header.stamp = stamp
        self.joint_pub.publish(joint)

    def _publish_diagnostics(self):
        status = DiagnosticStatus(name=f"{self.get_fully_qualified_name()}: rotary table", hardware_id=self.port)
        if self.state.fault_code == FAULT_NONE:
            status.level, status.message = DiagnosticStatus.OK, "connected"
        else:
            status.level, status.message = DiagnosticStatus.ERROR, self.state.fault_text
        status.values = [
            KeyValue(key=k, value=str(v))
            for k, v in (
                ("controller", self.version),
                ("port", self.port),
                ("homed", self.state.homed),
                ("state rate", f"{self.rate:.0f} Hz"),
                ("reconnects", self.reconnects),
                ("errors", self.backend.errors),
                ("garbage lines", self.backend.garbage_lines),
                ("last error", self.backend.last_error),
            )
        ]
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        self.diag_pub.publish(msg)

    # ---- motion -----------------------------------------------------------------------------------
    def _run_motion(self, start, target, feedback=None, is_cancelled=lambda: False, speed=0.0):
        """Starts a motion (at `speed` rad/s when positive, else the configured speed) and follows it to its
        end; returns (ok, message). A fault on the way, the link lost included, is the message."""
        if not self._motion_lock.acquire(blocking=False):
            return False, "the table is busy with another motion; cancel it or wait"
        try:
            if not self.backend.connected:
                return False, f"the table is disconnected ({self.state.fault_text})"
            self.state.target, self.state.moving = target, True
            if speed > 0:
                self._set_speed(speed)
            start()
            deadline = time.monotonic() + self.motion_timeout
            while True:
                if self.backend.wait_motion(0.05):
                    return True, "done"
                if is_cancelled():
                    self._stop_and_settle()
                    return False, "cancelled: the table was stopped"
                if time.monotonic() > deadline:
                    self._stop_and_settle()
                    return False, f"the motion took longer than motion_timeout_s={self.motion_timeout:.0f}; stopped"
                if feedback:
                    feedback(self.state.angle)
        except TableError as exc:
            self._set_fault(exc.code, str(exc))
            return False, str(exc)
        finally:
            if speed > 0:
                self._restore_speed()
            self.state.moving = False
            self._motion_lock.release()

    def _restore_speed(self):
        """The configured speed again after a motion at its own; a lost link is left to the reconnection,
        which sets it."""
        if self.backend.connected:
            try:
                self._set_speed(self.speed)
            except TableError as exc:
                self._set_fault(exc.code, str(exc))

    def _stop_and_settle(self, timeout=5.0):
        """STOP, then wait until the controller reports the axis at rest (it brakes after STOP)."""
        self.backend.stop()
        try:
            self.backend.wait_motion(0.5)
        except TableError:
            pass  # the stopped motion's wait is answered FAIL!, as the protocol says
        deadline = time.monotonic() + timeout
        while self.backend.status().moving and time.monotonic() < deadline:
            time.sleep(1.0 / self.rate)  # polling the controller is the only way to see it come to rest
        self.backend.recover()

    def _execute(self, handle):
        goal = handle.request
        result = RotateTable.Result()
        target = goal.angle if goal.mode == RotateTable.Goal.ABSOLUTE else self.state.angle + goal.angle
        if goal.mode not in (RotateTable.Goal.ABSOLUTE, RotateTable.Goal.RELATIVE) or not math.isfinite(goal.angle):
            result.message = "mode must be ABSOLUTE (0) or RELATIVE (1) and the angle a finite number of radians"
        elif not (self.min_angle <= target <= self.max_angle):
            result.message = (
                f"target {math.degrees(target):.2f} deg is outside the allowed range "
                f"[{math.degrees(self.min_angle):.1f}, {math.degrees(self.max_angle):.1f}] deg "
                "(parameters min_angle_deg, max_angle_deg)"
            )
        elif goal.speed < 0 or not math.isfinite(goal.speed):
            result.message = "speed must be 0 (the configured speed) or a positive rad/s"
        else:

            def feedback(angle):
                handle.publish_feedback(RotateTable.Feedback(angle=angle, remaining=target - angle))

            counts = self.angle_to_counts(target)
            ok, message = self._run_motion(
                lambda: self.backend.move_to(counts),
                target,
                feedback,
                lambda: handle.is_cancel_requested,
                speed=goal.speed,
            )
            result.success, result.message = ok, message
            result.final_angle = self._final_angle()
            if ok:
                handle.succeed()
            elif handle.is_cancel_requested:
                handle.canceled()
            else:
                handle.abort()
            return result
        self.get_logger().warn(result.message)
        handle.abort()
        return result

    def _final_angle(self) -> float:
        """The controller's position, or the last one known when it cannot tell."""
        if self.backend.connected:
            try:
                return self.counts_to_angle(self.backend.position())
            except TableError as exc:
                self._set_fault(exc.code, str(exc))
        return self.state.angle

    def _home(self, request, response):
        ok, message = self._run_motion(self.backend.home, 0.0)
        if ok:
            self.state.homed = True
            message = "homed: the table is at its index mark, angle 0"
        response.success, response.message = ok, message
        return response

    def _stop(self, request, response):
        try:
            self.backend.stop()
            response.success, response.message = True, "stop sent"
        except TableError as exc:
            response.success, response.message = False, str(exc)
        return response

    def destroy_node(self):
        self._stopping.set()
        self._poller.join(2)
        self.backend.close()
        if self.simulator:
            self.simulator.close()
        super().destroy_node()


def main(args=None):
    return run_node(TableNode, "lprf_table", threads=4, args=args)


if __name__ == "__main__":
    raise SystemExit(main())
