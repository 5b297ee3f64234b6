"""What the table node needs of a rotary-table controller. A new controller is one file implementing
`TableBackend` and registered in BACKENDS (lprf_table.node)."""

from __future__ import annotations

import abc
from dataclasses import dataclass

from lprf.errors import LprfError


class TableError(LprfError):
    """A controller fault; `code` is one of lprf_interfaces/TableState's FAULT_* values."""

    def __init__(self, message: str, code: int) -> None:
        super().__init__(message)
        self.code = code


# The TableState fault codes (kept here so the core needs no ROS import).
FAULT_NONE, FAULT_DISCONNECTED, FAULT_CONTROLLER, FAULT_TIMEOUT, FAULT_PROTOCOL, FAULT_STALL, FAULT_POWER_OFF = range(7)


@dataclass
class TableStatus:
    counts: int  # encoder position
    moving: bool
    error: bool
    power_off: bool
    motion_stopped: bool


class TableBackend(abc.ABC):
    """Positions are encoder counts; the node converts to radians with `counts_per_rev`."""

    counts_per_rev: int

    @abc.abstractmethod
    def connect(self) -> str:
        """Opens the device, checks it is the expected controller and configures it; returns its version."""

    @abc.abstractmethod
    def close(self) -> None: ...

    @abc.abstractmethod
    def position(self) -> int: ...

    @abc.abstractmethod
    def status(self) -> TableStatus: ...

    @abc.abstractmethod
    def home(self) -> None:
        """Starts homing; `wait_motion` tells when it is done."""

    @abc.abstractmethod
    def move_to(self, counts: int) -> None: ...

    @abc.abstractmethod
    def move_by(self, counts: int) -> None: ...

    @abc.abstractmethod
    def wait_motion(self, timeout: float) -> bool:
        """Blocks until the motion started last has ended: True when it completed, False on timeout;
        raises TableError when the controller reports a failure."""

    @abc.abstractmethod
    def stop(self) -> None: ...

    @abc.abstractmethod
    def set_speed(self, counts_per_s: float, counts_per_s2: float) -> None: ...
