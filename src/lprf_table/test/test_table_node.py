"""The table node in its own process, over DDS, against the MARS 8 simulator on a pty."""

import math
import time

import pytest
from lprf_interfaces.action import RotateTable
from lprf_interfaces.msg import TableState
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from lprf.client import Actions, Watch, call
from lprf.testing import SimProcess


@pytest.fixture
def rig(tmp_path, processes, ros_node):
    sim = SimProcess(processes, tmp_path / "ttyMARS8")
    node_proc = processes.start(
        "-m",
        "lprf_table.node",
        "--ros-args",
        "-p",
        f"port:={sim.link}",
        "-p",
        "speed_deg_s:=180.0",
        "-p",
        "acceleration_deg_s2:=720.0",
        "-p",
        "max_angle_deg:=720.0",
    )
    state = Watch(ros_node, TableState, "/lprf/table/state")
    joints = Watch(ros_node, JointState, "/lprf/table/joint_states")
    assert state.wait_for(lambda s: s.fault_code == 0, 30), "the table node did not connect"
    yield sim, node_proc, state, joints, ros_node
    node_proc.terminate()
    node_proc.wait(10)
    sim.close()


def test_home_move_90_and_state(rig):
    sim, proc, state, joints, node = rig
    home = call(node, Trigger, "/lprf/table/home", Trigger.Request())
    assert home.success, home.message
    assert state.wait_for(lambda s: s.homed and abs(s.angle) < 1e-9, 5)
    actions = Actions(node, RotateTable, "/lprf/table/rotate")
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
    actions = Actions(node, RotateTable, "/lprf/table/rotate")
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
    actions = Actions(node, RotateTable, "/lprf/table/rotate")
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


def test_unplug_during_a_move_at_its_own_speed_keeps_the_reason_and_the_last_angle(rig, processes):
    """A goal with an explicit speed restores the configured one after its motion: on a port that is gone
    that raised out of the execute callback, and the client got an empty message and a final angle of 0."""
    sim, proc, state, joints, node = rig
    actions = Actions(node, RotateTable, "/lprf/table/rotate")
    handle = actions.send(RotateTable.Goal(mode=RotateTable.Goal.RELATIVE, angle=4 * math.pi, speed=math.pi))
    moved = state.wait_for(lambda s: s.moving and s.angle > 0.3, 10)
    assert moved is not None
    sim.inject("unplug")
    res = actions.result(handle)
    last = state.wait_for(lambda s: s.fault_code == TableState.FAULT_DISCONNECTED, 5)
    assert not res.success and "disconnected" in res.message, res.message
    assert res.final_angle >= moved.angle and abs(res.final_angle - last.angle) < 0.2, (res.final_angle, last.angle)
    log = processes.log(proc)
    assert "Traceback" not in log and "Goal state not set" not in log, log


def test_a_lasting_unplug_is_logged_once_not_at_every_retry(rig, processes):
    """The loss is logged once and the retries (four a second) are not; the return is logged once."""
    sim, proc, state, joints, node = rig
    sim.inject("unplug")
    assert state.wait_for(lambda s: s.fault_code == TableState.FAULT_DISCONNECTED, 5)
    time.sleep(2.0)  # eight reconnection attempts at the default 0.25 s; nothing to await but time itself
    sim.inject("replug")
    assert state.wait_for(lambda s: s.fault_code == 0, 10), "no reconnection"
    log = processes.log(proc)
    errors = [line for line in log.splitlines() if "[ERROR]" in line]
    assert len(errors) == 1, "\n".join(errors)
    assert sum("the table is back" in line for line in log.splitlines()) == 1, log


def test_target_out_of_range_is_refused_with_the_range(rig):
    sim, proc, state, joints, node = rig
    actions = Actions(node, RotateTable, "/lprf/table/rotate")
    handle = actions.send(RotateTable.Goal(mode=RotateTable.Goal.ABSOLUTE, angle=math.radians(1000)))
    res = actions.result(handle)
    assert not res.success and "outside the allowed range" in res.message and "720.0" in res.message
    assert proc.poll() is None


def test_node_stays_up_on_a_port_that_is_not_a_mars8(processes, ros_node, tmp_path):
    import os

    master, slave = os.openpty()
    proc = processes.start(
        "-m", "lprf_table.node", "--ros-args", "-p", f"port:={os.ttyname(slave)}", "-p", "command_timeout_s:=0.2"
    )
    state = Watch(ros_node, TableState, "/lprf/table/state")
    s = state.wait_for(lambda s: s.fault_code == TableState.FAULT_PROTOCOL, 30)
    assert s is not None and "does not answer like a PiKRON MARS 8" in s.fault_text
    assert proc.poll() is None
    os.close(master)
    os.close(slave)


def test_unknown_backend_exits_with_a_clear_message(processes):
    proc = processes.start("-m", "lprf_table.node", "--ros-args", "-p", "backend:=nope")
    assert proc.wait(30) == 2
    out = processes.log(proc)
    assert "unknown backend 'nope'" in out and "mars8" in out and not proc.stdout.read()
