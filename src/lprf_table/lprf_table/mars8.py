"""PiKRON MARS 8 driver (pyserial): 19200 baud, 8N1, RTS/CTS, ASCII commands ending with LF.

The driver writes commands as the protocol defines them and a reader thread sorts the replies: `R<axis>!`
or `FAIL!` end the pending motion wait, query answers go to the caller waiting for them. After a failure,
timeout or garbage it re-synchronises the command FIFO with `STAMP:<n>` / `STAMP=<n>`."""

from __future__ import annotations

import queue
import threading
import time

import serial

from .backend import (
    FAULT_CONTROLLER,
    FAULT_DISCONNECTED,
    FAULT_PROTOCOL,
    FAULT_TIMEOUT,
    TableBackend,
    TableError,
    TableStatus,
)

ST_ERROR = 0x8
ST_MOVING = 0x10
ST_POWER_OFF = 0x10000
ST_MOTION_STOP = 0x20000


class Mars8Backend(TableBackend):
    def __init__(
        self,
        port: str,
        axis: str = "A",
        counts_per_rev: int = 10000,
        timeout: float = 1.0,
        speed_scale: float = 1.0,
        accel_scale: float = 1.0,
    ) -> None:
        if len(axis) != 1 or not axis.isalpha() or not axis.isupper():
            raise TableError(
                f"axis '{axis}': the MARS 8 names its axes with one capital letter (A, B, ...)", FAULT_PROTOCOL
            )
        if counts_per_rev <= 0:
            raise TableError(f"counts_per_rev={counts_per_rev} must be positive", FAULT_PROTOCOL)
        self.port, self.axis, self.counts_per_rev, self.timeout = port, axis, counts_per_rev, timeout
        # REGMS / REGACC take the controller's units; these scales convert counts/s and counts/s^2 to them.
        self.speed_scale, self.accel_scale = speed_scale, accel_scale
        self._serial = None
        self._reader = None
        self._lines: queue.Queue = queue.Queue()
        self._io = threading.Lock()
        self._motion_done = threading.Event()
        self._motion_error = None
        self._motion_pending = False
        self._stamp = 0
        self.connected = False
        self.garbage_lines = 0
        self.errors = 0
        self.last_error = ""

    # ---- connection ---------------------------------------------------------------------------------
    def connect(self) -> str:
        self.close()
        try:
            self._serial = serial.Serial(
                self.port,
                19200,
                bytesize=serial.EIGHTBITS,
                parity=serial.PARITY_NONE,
                stopbits=serial.STOPBITS_ONE,
                rtscts=True,
                timeout=0.02,
            )
        except (serial.SerialException, OSError) as exc:
            raise TableError(
                f"cannot open {self.port}: {exc}; check the cable and the port parameter "
                "(e.g. /dev/ttyACM0, or 'sim' for the built-in simulator)",
                FAULT_DISCONNECTED,
            ) from None
        self.connected = True
        self._lines = queue.Queue()
        self._reader = threading.Thread(target=self._read_loop, args=(self._serial,), name="mars8-reader", daemon=True)
        self._reader.start()
        self._write("ECHO:0")
        try:
            self.sync()
            version = self._query("VER?", "VER")
        except TableError:
            self.close()
            raise TableError(
                f"{self.port} does not answer like a PiKRON MARS 8 (no reply to STAMP/VER? at 19200 "
                "8N1); check the port and that the controller is powered",
                FAULT_PROTOCOL,
            ) from None
        return version

    def close(self) -> None:
        self.connected = False
        if self._serial is not None:
            try:
                self._serial.close()
            except (serial.SerialException, OSError):
                pass
        if self._reader is not None and self._reader is not threading.current_thread():
            self._reader.join(1)
        self._serial = None
        self._reader = None
        self._fail_motion("disconnected", FAULT_DISCONNECTED)

    def _read_loop(self, port):
        buffer = b""
        while self.connected and port is self._serial:
            try:
                # Whatever has arrived, or wait for one byte: a fixed-size read would wait out the timeout.
                data = port.read(max(1, port.in_waiting))
            except (serial.SerialException, OSError, TypeError):
                break
            if not data:
                continue
            buffer += data
            while b"\n" in buffer:
                raw, buffer = buffer.split(b"\n", 1)
                self._sort_line(raw.strip(b"\r \x00"))
        if port is self._serial:
            self.connected = False
            self._note_error(f"{self.port} disconnected")
            self._fail_motion(f"{self.port} disconnected", FAULT_DISCONNECTED)

    def _sort_line(self, raw: bytes):
        try:
            line = raw.decode("ascii")
        except UnicodeDecodeError:
            self.garbage_lines += 1
            return
        if not line or not line.isprintable():
            if line:
                self.garbage_lines += 1
            return
        if line == f"R{self.axis}!":
            self._motion_pending = False
            self._motion_done.set()
        elif line == "FAIL!" and self._motion_pending:
            self._fail_motion("the controller answered FAIL! to the motion", FAULT_CONTROLLER)
        else:
            self._lines.put(line)

    def _fail_motion(self, reason, code):
        if self._motion_pending:
            self._motion_pending = False
            self._motion_error = TableError(reason, code)
            self._motion_done.set()

    def _note_error(self, text):
        self.errors += 1
        self.last_error = text

    # ---- protocol -----------------------------------------------------------------------------------
    def _write(self, command: str):
        if not self.connected or self._serial is None:
            raise TableError(f"{self.port} is not connected", FAULT_DISCONNECTED)
        try:
            self._serial.write(command.encode("ascii") + b"\n")
        except (serial.SerialException, OSError) as exc:
            self.connected = False
            # The fault's text names what its code says: the poll thread and a motion race to see a pulled
            # cable, and either may end the goal with this message.
            raise TableError(f"{self.port} disconnected (writing failed: {exc})", FAULT_DISCONNECTED) from None

    def _next_line(self, deadline: float) -> str | None:
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            try:
                return self._lines.get(timeout=min(remaining, 0.05))
            except queue.Empty:
                if not self.connected:
                    raise TableError(f"{self.port} disconnected", FAULT_DISCONNECTED) from None

    def sync(self) -> None:
        """Re-synchronises the command FIFO: everything before our STAMP's answer is stale."""
        with self._io:
            self._stamp += 1
            self._write(f"STAMP:{self._stamp}")
            deadline = time.monotonic() + self.timeout
            while True:
                line = self._next_line(deadline)
                if line is None:
                    self._note_error("no STAMP answer")
                    raise TableError(f"{self.port}: no answer to STAMP within {self.timeout:.1f} s", FAULT_TIMEOUT)
                if line == f"STAMP={self._stamp}":
                    return

    def _query(self, command: str, prefix: str) -> str:
        with self._io:
            self._write(command)
            deadline = time.monotonic() + self.timeout
            while True:
                line = self._next_line(deadline)
                if line is None:
                    error = TableError(
                        f"{self.port}: no answer to {command} within {self.timeout:.1f} s", FAULT_TIMEOUT
                    )
                    break
                if line.startswith(prefix + "="):
                    return line[len(prefix) + 1 :]
                if line == "FAIL!":
                    error = TableError(f"the controller answered FAIL! to {command}", FAULT_CONTROLLER)
                    break
                self.garbage_lines += 1  # a stale or garbled line: skip it
        self._note_error(str(error))
        self._resync_quietly()
        raise error

    def _resync_quietly(self):
        try:
            self.sync()
        except TableError:
            pass

    def _command(self, command: str):
        with self._io:
            self._write(command)

    def _int_query(self, command, prefix) -> int:
        value = self._query(command, prefix)
        try:
            return int(value.strip())
        except ValueError:
            self._note_error(f"bad answer {prefix}={value}")
            raise TableError(f"the controller answered {prefix}={value!r}, not a number", FAULT_PROTOCOL) from None

    # ---- TableBackend -------------------------------------------------------------------------------
    def position(self) -> int:
        return self._int_query(f"AP{self.axis}?", f"AP{self.axis}")

    def status(self) -> TableStatus:
        bits = self._int_query("ST?", "ST")
        return TableStatus(
            counts=0,
            moving=bool(bits & ST_MOVING),
            error=bool(bits & ST_ERROR),
            power_off=bool(bits & ST_POWER_OFF),
            motion_stopped=bool(bits & ST_MOTION_STOP),
        )

    def _start_motion(self, command: str):
        self._motion_done.clear()
        self._motion_error = None
        self._motion_pending = True
        with self._io:
            self._write(command)
            self._write(f"R{self.axis}:")

    def home(self) -> None:
        self._start_motion(f"HH{self.axis}:")

    def move_to(self, counts: int) -> None:
        self._start_motion(f"G{self.axis}:{int(counts)}")

    def move_by(self, counts: int) -> None:
        self._start_motion(f"GR{self.axis}:{int(counts)}")

    def wait_motion(self, timeout: float) -> bool:
        if not self._motion_done.wait(timeout):
            return False
        if self._motion_error is not None:
            error, self._motion_error = self._motion_error, None
            self._note_error(str(error))
            if error.code != FAULT_DISCONNECTED:
                self.recover()
            raise error
        return True

    def stop(self) -> None:
        self._command("STOP:")

    def recover(self) -> None:
        """Clears the controller's error state and re-synchronises."""
        self._command("PURGE:")
        self._resync_quietly()

    def set_speed(self, counts_per_s: float, counts_per_s2: float) -> None:
        self._command(f"REGMS{self.axis}:{max(1, round(counts_per_s * self.speed_scale))}")
        self._command(f"REGACC{self.axis}:{max(1, round(counts_per_s2 * self.accel_scale))}")
