"""The table node in its own process, over DDS, against the MARS 8 simulator on a pty."""
import json
import math
import os
import subprocess
import threading
import time

import rclpy

import pytest
from lprf_interfaces.action import RotateTable
from lprf_interfaces.msg import TableState
from rclpy.action import ActionClient
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger


class Watch:
    """Latest messages of a topic, and a way to wait for one that satisfies a condition."""

    def __init__(self, node, msg_type, topic):
        self.latest = None
        self.on_message = None
        self._cond = threading.Condition()
        node.create_subscription(msg_type, topic, self._on, 50)

    def _on(self, msg):
        with self._cond:
            self.latest = msg
            if self.on_message:
                self.on_message(msg)
            self._cond.notify_all()

    def wait_for(self, predicate, timeout):
        deadline = time.monotonic() + timeout
        with self._cond:
            while self.latest is None or not predicate(self.latest):
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                self._cond.wait(remaining)
            return self.latest


def call(client, request, timeout=20):
    assert client.wait_for_service(timeout_sec=20)
    future = client.call_async(request)
    done = threading.Event()
    future.add_done_callback(lambda _: done.set())
    assert done.wait(timeout), "no service reply"
    return future.result()


class Actions:
    """The RotateTable client on a node of its own, driven from the test thread: rclpy's action client is
    not safe to call from one thread while another executor spins it."""

    def __init__(self, ros_node):
        self.node = rclpy.create_node(f"lprf_test_actions_{os.getpid()}", context=ros_node.context)
        self.executor = SingleThreadedExecutor(context=ros_node.context)
        self.executor.add_node(self.node)
        self.client = ActionClient(self.node, RotateTable, "/lprf/table/rotate")
        assert self.client.wait_for_server(timeout_sec=20)

    def _wait(self, future, timeout):
        self.executor.spin_until_future_complete(future, timeout_sec=timeout)
        assert future.done(), "no answer from the action server"
        return future.result()

    def send(self, goal, timeout=20):
        handle = self._wait(self.client.send_goal_async(goal), timeout)
        assert handle.accepted
        return handle

    def result(self, handle, timeout=60):
        return self._wait(handle.get_result_async(), timeout).result

    def cancel(self, handle, timeout=10):
        return self._wait(handle.cancel_goal_async(), timeout)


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


@pytest.fixture
def rig(tmp_path, processes, ros_node):
    sim = SimProcess(processes, tmp_path / "ttyMARS8")
    node_proc = processes.start("-m", "lprf_table.node", "--ros-args", "-p", f"port:={sim.link}",
                                "-p", "speed_deg_s:=180.0", "-p", "acceleration_deg_s2:=720.0",
                                "-p", "max_angle_deg:=720.0")
    state = Watch(ros_node, TableState, "/lprf/table/state")
    joints = Watch(ros_node, JointState, "/lprf/table/joint_states")
    assert state.wait_for(lambda s: s.fault_code == 0, 30), "the table node did not connect"
    yield sim, node_proc, state, joints, ros_node
    node_proc.terminate()
    node_proc.wait(10)
    sim.close()
    print(node_proc.stderr.read())  # shown by pytest when the test failed


def test_home_move_90_and_state(rig):
    sim, proc, state, joints, node = rig
    home = call(node.create_client(Trigger, "/lprf/table/home"), Trigger.Request())
    assert home.success, home.message
    assert state.wait_for(lambda s: s.homed and abs(s.angle) < 1e-9, 5)
    actions = Actions(node)
    handle = actions.send(RotateTable.Goal(mode=RotateTable.Goal.ABSOLUTE, angle=math.pi / 2))
    res = actions.result(handle)
    assert res.success and abs(res.final_angle - math.pi / 2) < 2 * math.pi / 10000
    s = state.wait_for(lambda s: not s.moving and abs(s.angle - math.pi / 2) < 1e-3, 5)
    assert s is not None
    j = joints.wait_for(lambda j: abs(j.position[0] - math.pi / 2) < 1e-3, 5)
    assert j.name == ["lprf_table_joint"]
    # At least 50 Hz of state while moving, by the states' own stamps during a relative move of 90 degrees.
    seen = []
    state.on_message = lambda m: seen.append((m.header.stamp.sec + m.header.stamp.nanosec * 1e-9, m.moving))
    handle = actions.send(RotateTable.Goal(mode=RotateTable.Goal.RELATIVE, angle=math.pi / 2))
    assert actions.result(handle).success
    # States arrive in order: once one after the motion says it has ended, every moving one has been seen.
    assert state.wait_for(lambda s: not s.moving and any(m for _, m in seen), 5)
    moving = [t for t, m in seen if m]
    assert len(moving) > 10
    rate = (len(moving) - 1) / (moving[-1] - moving[0])
    assert rate >= 50, rate


def test_cancel_stops_the_table(rig):
    sim, proc, state, joints, node = rig
    actions = Actions(node)
    handle = actions.send(RotateTable.Goal(mode=RotateTable.Goal.RELATIVE, angle=4 * math.pi))
    assert state.wait_for(lambda s: s.moving and s.angle > 0.3, 10)
    actions.cancel(handle)
    res = actions.result(handle)
    assert not res.success and "cancel" in res.message
    assert "STOP:" in sim.received
    stopped = state.wait_for(lambda s: not s.moving, 5)
    angle = stopped.angle
    assert angle < 4 * math.pi - 0.5
    time.sleep(0.3)  # the table must stay where it stopped; nothing to await but time itself
    assert abs(state.latest.angle - angle) < 1e-3


def test_unplug_mid_move_aborts_and_reconnects(rig):
    sim, proc, state, joints, node = rig
    actions = Actions(node)
    handle = actions.send(RotateTable.Goal(mode=RotateTable.Goal.RELATIVE, angle=4 * math.pi))
    assert state.wait_for(lambda s: s.moving, 10)
    t0 = time.monotonic()
    sim.inject("unplug")
    s = state.wait_for(lambda s: s.fault_code == TableState.FAULT_DISCONNECTED, 2)
    assert s is not None and time.monotonic() - t0 < 0.5, "the fault took longer than 0.5 s to show"
    res = actions.result(handle)
    assert not res.success and "disconnected" in res.message
    sim.inject("replug")
    assert state.wait_for(lambda s: s.fault_code == 0, 10), "no reconnection"
    assert proc.poll() is None  # same process: no restart
    handle = actions.send(RotateTable.Goal(mode=RotateTable.Goal.ABSOLUTE, angle=0.5))
    assert actions.result(handle).success


def test_target_out_of_range_is_refused_with_the_range(rig):
    sim, proc, state, joints, node = rig
    actions = Actions(node)
    handle = actions.send(RotateTable.Goal(mode=RotateTable.Goal.ABSOLUTE, angle=math.radians(1000)))
    res = actions.result(handle)
    assert not res.success and "outside the allowed range" in res.message and "720.0" in res.message
    assert proc.poll() is None


def test_node_stays_up_on_a_port_that_is_not_a_mars8(processes, ros_node, tmp_path):
    import os
    master, slave = os.openpty()
    proc = processes.start("-m", "lprf_table.node", "--ros-args", "-p", f"port:={os.ttyname(slave)}",
                           "-p", "command_timeout_s:=0.2")
    state = Watch(ros_node, TableState, "/lprf/table/state")
    s = state.wait_for(lambda s: s.fault_code == TableState.FAULT_PROTOCOL, 30)
    assert s is not None and "does not answer like a PiKRON MARS 8" in s.fault_text
    assert proc.poll() is None
    os.close(master)
    os.close(slave)


def test_unknown_backend_exits_with_a_clear_message(processes):
    proc = processes.start("-m", "lprf_table.node", "--ros-args", "-p", "backend:=nope")
    assert proc.wait(30) == 2
    out = proc.stdout.read()
    assert "unknown backend 'nope'" in out and "mars8" in out
