"""lprf.node_main: the shutdown that SIGINT/SIGTERM makes mid-call is a clean end; before it, an error."""

import pytest
import rclpy
from rclpy._rclpy_pybind11 import InvalidHandle, RCLError
from rclpy.context import Context

from lprf.node_main import quiet_after_shutdown


def test_an_rcl_error_after_shutdown_ends_quietly_and_before_it_is_raised():
    context = Context()
    rclpy.init(context=context)  # a context alone: no node, so no DDS traffic
    with pytest.raises(RCLError):  # the context valid: a real fault
        with quiet_after_shutdown(context):
            raise RCLError("Failed to publish")
    context.shutdown()
    for error in (RCLError("publisher's context is invalid"), InvalidHandle("destroyed publisher")):
        with quiet_after_shutdown(context):
            raise error
    with pytest.raises(ValueError):  # another error is no shutdown's doing
        with quiet_after_shutdown(context):
            raise ValueError("a bug")
