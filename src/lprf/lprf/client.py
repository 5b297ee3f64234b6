"""Calling the graph's services and actions from a node in this process (the demo, tools, the tests):
waits on events, never sleeps; a missing server or a late reply is an LprfError saying which."""

from __future__ import annotations

import itertools
import os
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import rclpy
from rclpy.executors import SingleThreadedExecutor

from lprf import names
from lprf.actions import (
    RESEND_FOR_S,
    ActionServerWatch,
    ReliableActionClient,
    repeats_end_on_failure,
    unknown_goal,
    wait_for_future,
)
from lprf.errors import LprfError

if TYPE_CHECKING:
    from rcl_interfaces.msg import SetParametersResult
    from rclpy.action.client import ClientGoalHandle
    from rclpy.node import Node
    from rclpy.qos import QoSProfile

_ids = itertools.count()


def call(node: Node, srv_type: type, name: str, request: object, timeout: float = 30) -> Any:
    """Calls a service from a node spun by a background executor; waits on the reply's event, not a sleep."""
    client = node.create_client(srv_type, name)
    try:
        if not client.wait_for_service(timeout_sec=30):
            raise LprfError(f"no service {name}: is its node running (lprf up)?")
        return wait_for_future(client.call_async(request), timeout, name)
    finally:
        node.destroy_client(client)


def set_string_parameter(
    node: Node, target_node: str, name: str, value: str, timeout: float = 30
) -> SetParametersResult:
    """Sets a string parameter of a running node (its name absolute, or relative to the calling node's
    namespace, or to the default one when the caller is in the root namespace); returns rcl_interfaces'
    SetParametersResult (its `successful` and `reason` say whether the node took it)."""
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    request = SetParameters.Request(
        parameters=[Parameter(name=name, value=ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value))]
    )
    caller = node.get_namespace()
    service = (
        f"{target_node}/set_parameters"
        if target_node.startswith("/")
        else names.absolute(f"{target_node}/set_parameters", None if caller == "/" else caller)
    )
    return call(node, SetParameters, service, request, timeout).results[0]


class Watch:
    """Latest messages of a topic (every one with `keep`), and a way to wait for one, or for the list of
    them, that satisfies a condition."""

    def __init__(self, node: Node, msg_type: type, topic: str, qos: QoSProfile | int = 50, keep: bool = False) -> None:
        self.latest = None
        self.messages = [] if keep else None
        self.on_message = None
        self._cond = threading.Condition()
        node.create_subscription(msg_type, topic, self._on, qos)

    def _on(self, msg):
        with self._cond:
            self.latest = msg
            if self.messages is not None:
                self.messages.append(msg)
            if self.on_message:
                self.on_message(msg)
            self._cond.notify_all()

    def wait_for(self, predicate: Callable[[Any], object], timeout: float) -> Any:
        """The latest message once predicate(it) holds; None on timeout."""
        with self._cond:
            if self._cond.wait_for(lambda: self.latest is not None and predicate(self.latest), timeout):
                return self.latest
            return None

    def wait_for_all(self, predicate: Callable[[list], object], timeout: float = 30.0) -> list:
        """A copy of the kept messages once predicate(them) holds (`keep=True`); on timeout an LprfError
        saying how many came."""
        with self._cond:
            if not self._cond.wait_for(lambda: predicate(self.messages), timeout):
                raise LprfError(f"{len(self.messages)} message(s) only within {timeout:g} s")
            return list(self.messages)


class Actions:
    """An action client on a node of its own, spun from the caller's thread while it waits (its goal's
    repeats go out from a thread of their own, under ReliableActionClient's lock). Feedback messages are
    kept, and `on_feedback` (if set) sees each as it arrives."""

    def __init__(self, ros_node: Node, action_type: type, name: str) -> None:
        self.name = name
        # In the caller's namespace: relative action names resolve as the caller's own do.
        self.node = rclpy.create_node(
            f"lprf_actions_{os.getpid()}_{next(_ids)}", namespace=ros_node.get_namespace(), context=ros_node.context
        )
        self.executor = SingleThreadedExecutor(context=ros_node.context)
        self.executor.add_node(self.node)
        self.client = ReliableActionClient(self.node, action_type, name)
        self.feedback = []
        self.on_feedback = None
        self._server_watch = None  # of the goal in flight
        if not self.client.wait_for_server(timeout_sec=20):
            raise LprfError(f"no action server {name}: is its node running (lprf up)?")

    def _wait(self, future, timeout):
        """The future's result; a server that restarted meanwhile (a new one appeared, or it vanished) will
        never answer a goal it did not take, so that ends the wait with an error instead of the timeout."""

        def replaced():
            if self._server_watch is not None and self._server_watch.replaced():
                return (
                    f"the action server {self.name} restarted or stopped while the goal ran; its result is lost "
                    "(a scan's cuts are recovered by the restarted node: see its log)"
                )
            return None

        return wait_for_future(future, timeout, f"the action server {self.name}", abort=replaced, spin=self.executor)

    def _feedback(self, message):
        self.feedback.append(message.feedback)
        if self.on_feedback:
            self.on_feedback(message.feedback)

    def send(self, goal: object, timeout: float = RESEND_FOR_S) -> ClientGoalHandle:
        self._server_watch = ActionServerWatch(self.node, self.name)
        with repeats_end_on_failure(self.client.send_goal_async(goal, feedback_callback=self._feedback)) as answer:
            handle = self._wait(answer, timeout)
        if not handle.accepted:
            raise LprfError(f"{self.name} refused the goal")
        return handle

    def result(self, handle: ClientGoalHandle, timeout: float = 60) -> Any:
        outcome = self._wait(handle.get_result_async(), timeout)
        if unknown_goal(outcome):
            raise LprfError(f"{self.name} does not hold the goal (it refused it)")
        return outcome.result

    def spin_until(self, predicate: Callable[[], object], timeout: float) -> bool:
        """Spins the client's node (feedback arrives) until predicate() holds; False on timeout."""
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > deadline:
                return False
            self.executor.spin_once(timeout_sec=0.05)
        return True

    def cancel(self, handle: ClientGoalHandle, timeout: float = 10) -> Any:
        return self._wait(handle.cancel_goal_async(), timeout)
