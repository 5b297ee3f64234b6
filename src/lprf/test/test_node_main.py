"""lprf.node_main: the shutdown that SIGINT/SIGTERM makes mid-call is a clean end; before it, an error."""

import pytest
import rclpy
from rclpy._rclpy_pybind11 import RCLError
from rclpy.context import Context
from rclpy.exceptions import InvalidHandle

from lprf.node_main import quiet_after_shutdown


@pytest.mark.parametrize("own_context", [True, False])
def test_an_rcl_error_after_shutdown_ends_quietly_and_before_it_is_raised(own_context):
    """A context of its own (as the nodes' threads pass theirs) or rclpy's global one (as run_nodes)."""
    context = Context() if own_context else None
    rclpy.init(context=context)  # a context alone: no node, so no DDS traffic
    try:
        with pytest.raises(RCLError):  # the context valid: a real fault
            with quiet_after_shutdown(context):
                raise RCLError("Failed to publish")
    finally:
        rclpy.shutdown(context=context)
    for error in (RCLError("publisher's context is invalid"), InvalidHandle("destroyed publisher")):
        with quiet_after_shutdown(context):
            raise error
    with pytest.raises(ValueError):  # another error is no shutdown's doing
        with quiet_after_shutdown(context):
            raise ValueError("a bug")
