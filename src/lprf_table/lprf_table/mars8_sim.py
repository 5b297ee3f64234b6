"""A simulated PiKRON MARS 8 controller on a pseudo-terminal: the same ASCII protocol as the device, with
speed and acceleration dynamics, an encoder quantised to whole counts, and injectable faults. A client
opens it by tty path with pyserial and cannot tell it from the device.

Protocol (19200 8N1 RTS/CTS; commands end with LF, replies with CR LF): `CMD<axis>:<args>` sets or acts and
answers nothing unless it fails (`FAIL!`); `CMD<axis>?` is answered `CMD<axis>=<value>`; `R<axis>:` is
answered `R<axis>!` once the axis has finished its motion (or `FAIL!`); `STAMP:<n>` is answered
`STAMP=<n>`; `ST?` gives the status bits."""

from __future__ import annotations

import collections
import os
import random
import re
import select
import threading
import time
import tty
from dataclasses import dataclass
from pathlib import Path

RECEIVED_KEPT = 10000
ST_ERROR = 0x8
ST_MOVING = 0x10
ST_POWER_OFF = 0x10000
ST_MOTION_STOP = 0x20000

_COMMAND = re.compile(r"^([A-Z]+)([:?])(.*)$")
GLOBAL_COMMANDS = {"VER", "ST", "ECHO", "STAMP", "PURGE", "STOP", "RELEASE"}
AXIS_COMMANDS = {"AP", "G", "GR", "HH", "R", "REGMS", "REGACC"}


@dataclass
class AxisState:
    position: float = 0.0  # counts (the encoder reads it rounded down)
    velocity: float = 0.0  # counts/s
    target: float = 0.0
    max_speed: float = 2000.0  # counts/s (REGMS)
    acceleration: float = 4000.0  # counts/s^2 (REGACC)
    moving: bool = False
    homing: bool = False
    error: bool = False
    stopped: bool = False
    released: bool = False
    wait_reply: bool = False  # an R command awaits the end of the motion
    stall_since: float | None = None


class Mars8Simulator:
    def __init__(
        self,
        link: str | os.PathLike,
        axes: str = "A",
        counts_per_rev: int = 10000,
        home_offset: int = 1234,
        baud: int | None = 19200,
        version: str = "MARS8 lprf-sim 1.0",
    ) -> None:
        self.link = Path(link)
        self.axes = {a: AxisState() for a in axes}
        self.counts_per_rev = counts_per_rev
        self.home_offset = home_offset  # where the index mark is, in counts from power-on
        self.baud = baud  # emulate the line's character time (None: instant)
        self.version = version
        self.echo = True
        self._master = None
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread = None
        self._buffer = b""
        self.faults = {"fail_next_wait": False, "stall": False, "silent": False}
        # The latest command lines, for transcript checks; bounded, since a served simulator runs for hours
        # at 100 polls a second (unbounded, it grew 4 MiB in a 10-minute soak).
        self.received = collections.deque(maxlen=RECEIVED_KEPT)

    # ---- life cycle ---------------------------------------------------------------------------------
    def start(self) -> "Mars8Simulator":
        self.plug()
        self._thread = threading.Thread(target=self._run, name="mars8-sim", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread:
            self._thread.join(2)
        self.unplug()

    def plug(self) -> None:
        """Connects the (virtual) USB cable: a new pty, linked from the configured path."""
        with self._lock:
            if self._master is not None:
                return
            master, slave = os.openpty()
            tty.setraw(master)
            tty.setraw(slave)
            name = os.ttyname(slave)
            self._slave = slave  # kept open so the pty survives a client closing it
            self._master = master
            self.link.parent.mkdir(parents=True, exist_ok=True)
            tmp = self.link.with_name(self.link.name + ".new")
            if tmp.is_symlink() or tmp.exists():
                tmp.unlink()
            tmp.symlink_to(name)
            tmp.replace(self.link)
            self._buffer = b""

    def unplug(self) -> None:
        """Pulls the cable: the client's reads and writes fail and the path disappears."""
        with self._lock:
            if self._master is None:
                return
            if self.link.is_symlink():
                self.link.unlink()
            os.close(self._master)
            os.close(self._slave)
            self._master = None

    # ---- faults -------------------------------------------------------------------------------------
    def inject(self, fault: str) -> None:
        """unplug, replug, fail (the next wait answers FAIL!), stall (motion stops, error after 0.5 s),
        garbage (random bytes on the line), silence (no more answers), recover (clear all)."""
        with self._lock:
            if fault == "unplug":
                self.unplug()
            elif fault == "replug":
                self.plug()
            elif fault == "fail":
                self.faults["fail_next_wait"] = True
            elif fault == "stall":
                self.faults["stall"] = True
            elif fault == "garbage":
                self._send_raw(bytes(random.Random(7).randrange(256) for _ in range(40)) + b"\r\n")
            elif fault == "silence":
                self.faults["silent"] = True
            elif fault == "recover":
                self.faults = {"fail_next_wait": False, "stall": False, "silent": False}
            else:
                raise ValueError(
                    f"unknown fault '{fault}'; known: unplug, replug, fail, stall, garbage, silence, recover"
                )

    # ---- the device ---------------------------------------------------------------------------------
    def _run(self):
        last = time.monotonic()
        while not self._stop.is_set():
            master = self._master
            if master is None:
                time.sleep(0.005)
                last = time.monotonic()
                continue
            try:
                ready, _, _ = select.select([master], [], [], 0.002)
                data = os.read(master, 4096) if ready else b""
            except OSError:
                data = b""
            now = time.monotonic()
            with self._lock:
                self._advance(now - last)
                last = now
                if data:
                    if self.echo:
                        self._send_raw(data)
                    self._buffer += data
                    while b"\n" in self._buffer:
                        line, self._buffer = self._buffer.split(b"\n", 1)
                        self._handle(line.decode("ascii", "replace").strip())

    def _send_raw(self, data: bytes):
        if self._master is None:
            return
        if self.baud:
            time.sleep(len(data) * 10 / self.baud)
        try:
            os.write(self._master, data)
        except OSError:
            pass

    def _reply(self, text: str):
        if not self.faults["silent"]:
            self._send_raw(text.encode() + b"\r\n")

    def _handle(self, line: str):
        if not line:
            return
        self.received.append(line)
        m = _COMMAND.match(line)
        if not m:
            return self._reply("FAIL!")
        word, kind, arg = m.groups()
        if word in GLOBAL_COMMANDS:
            name, axis_name, axis = word, "", None
        else:
            name, axis_name = word[:-1], word[-1]
            axis = self.axes.get(axis_name)
            if name not in AXIS_COMMANDS or axis is None:
                return self._reply("FAIL!")
        try:
            if kind == "?":
                return self._query(name, axis_name, axis)
            self._command(name, axis_name, axis, arg)
        except (ValueError, KeyError):
            self._reply("FAIL!")

    def _query(self, name, axis_name, axis):
        if name == "VER":
            return self._reply(f"VER={self.version}")
        if name == "ST":
            return self._reply(f"ST={self.status()}")
        if axis is None:
            raise KeyError(name)
        values = {"AP": int(axis.position // 1), "REGMS": int(axis.max_speed), "REGACC": int(axis.acceleration)}
        self._reply(f"{name}{axis_name}={values[name]}")

    def _command(self, name, axis_name, axis, arg):
        if name == "ECHO":
            self.echo = arg.strip() != "0"
        elif name == "STAMP":
            self._reply(f"STAMP={int(arg)}")
        elif name == "PURGE":
            for a in self.axes.values():
                a.error = a.stopped = False
                a.stall_since = None
        elif name == "STOP":
            for a in self.axes.values():
                if a.moving:
                    a.stopped = True
                    a.target = a.position + _stopping_distance(a)
            self._fail_waits()
        elif name == "RELEASE":
            for a in self.axes.values():
                a.released, a.moving, a.velocity = True, False, 0.0
            self._fail_waits()
        elif axis is None:
            raise KeyError(name)
        elif name == "R":
            if self.faults["fail_next_wait"]:
                self.faults["fail_next_wait"] = False
                return self._reply("FAIL!")
            if axis.error:
                return self._reply("FAIL!")
            axis.wait_reply = True
            if not axis.moving:
                self._finish_wait(axis_name, axis)
        elif name in ("G", "GR"):
            if axis.error:
                raise ValueError("axis in error")
            counts = float(int(arg))
            axis.target = counts if name == "G" else axis.target + counts if axis.moving else axis.position + counts
            axis.moving, axis.released, axis.stopped, axis.homing = True, False, False, False
        elif name == "HH":
            axis.released = False
            # Turn forward to the next index mark, which then becomes position 0.
            revs = (axis.position - self.home_offset) // self.counts_per_rev + 1
            axis.target = self.home_offset + revs * self.counts_per_rev
            axis.moving, axis.homing, axis.stopped = True, True, False
        elif name == "REGMS":
            value = float(int(arg))
            if value <= 0:
                raise ValueError(arg)
            axis.max_speed = value
        elif name == "REGACC":
            value = float(int(arg))
            if value <= 0:
                raise ValueError(arg)
            axis.acceleration = value
        else:
            raise KeyError(name)

    def status(self) -> int:
        bits = 0
        for a in self.axes.values():
            bits |= (
                (ST_ERROR if a.error else 0)
                | (ST_MOVING if a.moving else 0)
                | (ST_POWER_OFF if a.released else 0)
                | (ST_MOTION_STOP if a.stopped else 0)
            )
        return bits

    def _fail_waits(self):
        for a in self.axes.values():
            self._fail_wait(a)

    def _fail_wait(self, axis):
        if axis.wait_reply:
            axis.wait_reply = False
            self._reply("FAIL!")

    def _finish_wait(self, axis_name, axis):
        if axis.wait_reply:
            axis.wait_reply = False
            self._reply(f"R{axis_name}!")

    def _advance(self, dt):
        for name, a in self.axes.items():
            if not a.moving:
                continue
            if self.faults["stall"]:
                a.velocity = 0.0
                a.stall_since = a.stall_since or time.monotonic()
                if time.monotonic() - a.stall_since > 0.5:
                    a.error, a.moving = True, False
                    self._fail_wait(a)
                continue
            to_go = a.target - a.position
            direction = 1.0 if to_go > 0 else -1.0
            # Trapezoidal profile: accelerate to max speed, brake so as to stop at the target.
            brake_speed = (2.0 * a.acceleration * abs(to_go)) ** 0.5
            wanted = direction * min(a.max_speed, brake_speed)
            step = a.acceleration * dt
            a.velocity = min(max(wanted, a.velocity - step), a.velocity + step)
            move = a.velocity * dt
            if abs(to_go) < 0.5 or (move * to_go > 0 and abs(to_go) <= abs(move)):
                a.position, a.velocity, a.moving = a.target, 0.0, False
                if a.homing:
                    a.homing = False
                    a.position = a.target = 0.0
                self._finish_wait(name, a)
            else:
                a.position += move


def _stopping_distance(axis: AxisState) -> float:
    return axis.velocity * abs(axis.velocity) / (2.0 * axis.acceleration)


def main(argv: list[str] | None = None) -> None:
    """Runs the simulator in a process of its own. Each line on standard input is a fault to inject
    (answered `ok FAULT`), or `received` (answered with the command lines received so far, as JSON).
    With --serve it ignores standard input and runs until SIGINT or SIGTERM (under a supervisor)."""
    import argparse
    import json
    import signal
    import sys

    parser = argparse.ArgumentParser(prog="lprf table sim")
    parser.add_argument("--link", required=True)
    parser.add_argument("--counts-per-rev", type=int, default=10000)
    parser.add_argument("--serve", action="store_true", help="no fault injection: run until SIGINT/SIGTERM")
    args = parser.parse_args(argv)
    signal.signal(signal.SIGTERM, signal.default_int_handler)  # the link is removed on SIGTERM too
    sim = Mars8Simulator(args.link, counts_per_rev=args.counts_per_rev).start()
    print(f"MARS 8 simulator on {args.link}", flush=True)
    try:
        if args.serve:
            threading.Event().wait()
        for line in sys.stdin:
            if line.strip() == "received":
                with sim._lock:
                    print(json.dumps(list(sim.received)), flush=True)
                continue
            try:
                sim.inject(line.strip())
                print(f"ok {line.strip()}", flush=True)
            except ValueError as exc:
                print(f"error {exc}", flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        sim.close()


if __name__ == "__main__":
    main()
