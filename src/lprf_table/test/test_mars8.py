"""The MARS 8 driver against the pty simulator (a real serial line), and the simulator's protocol."""

import os
import time

import pytest

from lprf_table.backend import FAULT_CONTROLLER, FAULT_DISCONNECTED, FAULT_PROTOCOL, TableError
from lprf_table.mars8 import Mars8Backend
from lprf_table.mars8_sim import Mars8Simulator


@pytest.fixture
def sim(tmp_path):
    s = Mars8Simulator(tmp_path / "ttyMARS8").start()
    yield s
    s.close()


@pytest.fixture
def table(sim):
    b = Mars8Backend(str(sim.link))
    b.connect()
    b.set_speed(8000, 20000)
    yield b
    b.close()


@pytest.mark.slow
def test_transcript_home_move_90_query(sim):
    """The bytes the driver sends are exactly the protocol's: connect, home, move 90 degrees, query."""
    b = Mars8Backend(str(sim.link))
    assert b.connect() == "MARS8 lprf-sim 1.0"
    b.home()
    assert b.wait_motion(10)
    b.move_to(2500)  # 90 degrees of 10,000 counts per revolution
    assert b.wait_motion(10)
    assert b.position() == 2500
    assert list(sim.received) == ["ECHO:0", "STAMP:1", "VER?", "HHA:", "RA:", "GA:2500", "RA:", "APA?"]
    b.close()


def test_motion_dynamics_and_quantisation(sim, table):
    table.move_to(5000)
    samples = []
    while not table.wait_motion(0.01):
        samples.append(table.position())
    assert table.position() == 5000
    assert all(isinstance(s, int) for s in samples) and samples == sorted(samples)
    steps = [b - a for a, b in zip(samples, samples[1:])]
    assert max(steps) > 3 * min(s for s in steps if s > 0)  # it accelerates and brakes


def test_fail_garbage_and_resync(sim, table):
    sim.inject("fail")
    table.move_by(100)
    with pytest.raises(TableError) as err:
        table.wait_motion(5)
    assert err.value.code == FAULT_CONTROLLER
    sim.inject("garbage")
    assert table.position() >= 0  # the garbled line is skipped, the answer found
    assert table.garbage_lines >= 1
    table.move_to(0)
    assert table.wait_motion(10) and table.position() == 0


@pytest.mark.slow
def test_silence_times_out_and_recovers(sim, table):
    sim.inject("silence")
    with pytest.raises(TableError, match="no answer"):
        table.position()
    sim.inject("recover")
    table.sync()
    assert table.position() == 0


def test_stall_fails_the_motion(sim, table):
    table.move_by(3000)
    time.sleep(0.05)
    sim.inject("stall")
    with pytest.raises(TableError) as err:
        table.wait_motion(5)
    assert err.value.code == FAULT_CONTROLLER
    assert not table.status().error  # the driver's PURGE after the failure cleared the controller's error
    sim.inject("recover")
    table.move_by(10)
    assert table.wait_motion(5)


def test_unplug_mid_move_and_replug(sim, table):
    table.move_by(20000)
    time.sleep(0.1)
    t0 = time.monotonic()
    sim.inject("unplug")
    with pytest.raises(TableError) as err:
        table.wait_motion(5)
    assert err.value.code == FAULT_DISCONNECTED and time.monotonic() - t0 < 0.5
    assert not table.connected
    with pytest.raises(TableError, match="cannot open"):
        table.connect()
    sim.inject("replug")
    table.connect()
    assert table.position() > 0


def test_every_fault_of_a_pulled_cable_says_disconnected(sim, table):
    """Reading (the wait above) and writing see a pulled cable; a goal ends with either one's text, so both
    name it (a fresh clone's run ended a goal with the write's bare "Input/output error")."""
    table.move_by(20000)
    sim.inject("unplug")
    for command in (lambda: table.wait_motion(2), table.position):
        with pytest.raises(TableError) as err:
            command()
        assert err.value.code == FAULT_DISCONNECTED and "disconnected" in str(err.value), err.value
        table.connected = True  # as if this thread had not heard yet: it writes to the port that is gone


def test_a_port_that_is_not_a_mars8(tmp_path):
    master, slave = os.openpty()
    try:
        b = Mars8Backend(os.ttyname(slave), timeout=0.3)
        with pytest.raises(TableError, match="does not answer like a PiKRON MARS 8") as err:
            b.connect()
        assert err.value.code == FAULT_PROTOCOL
    finally:
        os.close(master)
        os.close(slave)


def test_missing_device_and_bad_axis():
    with pytest.raises(TableError, match="cannot open /dev/does-not-exist"):
        Mars8Backend("/dev/does-not-exist").connect()
    with pytest.raises(TableError, match="one capital letter"):
        Mars8Backend("/dev/null", axis="ab")
