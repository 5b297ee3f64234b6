"""Switching the laser on a real rig: by a line on a serial port or a GPIO value file (configurable)."""

from __future__ import annotations

from pathlib import Path

from .backends import CameraError


class LaserSwitch:
    """`spec`: '' (the rig has no switch; the backend alone obeys), 'file:PATH' (writes 1 or 0, e.g. a sysfs
    GPIO value file), or 'serial:PORT:ON_LINE:OFF_LINE' (writes the line and LF at 9600 8N1)."""

    def __init__(self, spec: str) -> None:
        self.spec = spec
        self.kind, _, rest = spec.partition(":")
        if self.kind == "file":
            self.path = Path(rest)
        elif self.kind == "serial":
            parts = rest.split(":")
            if len(parts) != 3:
                raise CameraError(f"laser_switch '{spec}': use serial:PORT:ON_LINE:OFF_LINE")
            self.port, self.on_line, self.off_line = parts
        elif spec:
            raise CameraError(f"laser_switch '{spec}' is unknown; use '', file:PATH or serial:PORT:ON_LINE:OFF_LINE")

    def set(self, on: bool) -> None:
        try:
            if self.kind == "file":
                self.path.write_text("1\n" if on else "0\n")
            elif self.kind == "serial":
                import serial

                with serial.Serial(self.port, 9600, timeout=0.5) as line:
                    line.write(((self.on_line if on else self.off_line) + "\n").encode())
        except (OSError, ValueError) as exc:
            raise CameraError(
                f"switching the laser {'on' if on else 'off'} through {self.spec} failed: {exc}"
            ) from None
