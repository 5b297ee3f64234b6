"""rclpy action clients and servers whose goals are answered and run even on a loaded machine, and how
a client tells that the action server it sent a goal to was replaced (restarted) or is gone.

Three gaps in rclpy 7.1 and rmw_fastrtps close here:
- The ActionClient sends a goal (or cancel, or result) request first and files its future after: a
  response taken by another executor thread in between is dropped ("Ignoring unexpected goal response")
  and that goal never answers. Here sending and filing happen under a lock, and a response is handled
  only once no send is half done.
- A server cannot send its answer when it has not yet matched the client's response reader 100 ms after
  the request came (rmw_fastrtps: "client will not receive response"); just after start-up, on a loaded
  machine, a goal's acceptance can be lost so. ReliableActionClient sends a goal not answered within
  `resend_every_s` again under the same goal ID; the server answers a repeat of an ID it holds with a
  refusal, and a refused repeat's goal is adopted (its result says STATUS_UNKNOWN when the server in fact
  refused the goal).
- When that answer cannot be sent, rclpy's ActionServer keeps the goal but never runs it: the adopted goal
  would wait forever. ReliableActionServer runs it.
A service's reply is lost the same way (rclpy logs "failed to send response (timeout)"): `call_resending`
sends a quick, idempotent request again until one reply comes. `wait_for_future` is the one wait on a
reply, a goal's answer or its result that every node and client here uses."""

from __future__ import annotations

import contextlib
import threading
import time
import traceback
import weakref
from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING, Any

from action_msgs.msg import GoalStatus
from rclpy._rclpy_pybind11 import RCLError
from rclpy.action import ActionClient, ActionServer
from rclpy.action.client import ClientGoalHandle
from rclpy.exceptions import InvalidHandle
from rclpy.task import Future

from lprf.errors import LprfError
from lprf.node_main import DISCOVERY_S

if TYPE_CHECKING:
    from rclpy.client import Client
    from rclpy.executors import Executor
    from rclpy.node import Node

RESEND_EVERY_S = 2.0  # far above a loaded machine's answer time, so an answer in time is never repeated
RESEND_FOR_S = 30.0  # then the caller's own timeout says the server does not answer
WAIT_SLICE_S = 0.05  # how often a wait asks whether to give up early (a cancel, a replaced server) ...
SPIN_SLICE_S = 0.5  # ... or, spinning, returns from the executor to ask


def wait_for_future(
    future: Future,
    timeout_s: float,
    what: str,
    *,
    abort: Callable[[], str | None] | None = None,
    spin: Executor | None = None,
    error: type[Exception] = LprfError,
) -> Any:
    """The result of `future` (a service's reply, a goal's answer or its result). Waits on the future's
    own completion; with `spin` (an executor only the calling thread spins) by spinning it meanwhile.
    Raises `error` with the reason: no answer within `timeout_s` ("no answer from WHAT within T s"), an
    empty or cancelled answer ("WHAT failed"), or the reason `abort()` returns (asked every WAIT_SLICE_S
    while waiting, SPIN_SLICE_S while spinning; None: wait on)."""
    done = threading.Event()
    future.add_done_callback(lambda _: done.set())
    deadline = time.monotonic() + timeout_s
    while not (future.done() or future.cancelled()):
        left = deadline - time.monotonic()
        if left <= 0:
            raise error(f"no answer from {what} within {timeout_s:g} s")
        if spin is not None:
            # Each spin call adds a wake-up callback to the executor: slices no shorter than needed.
            spin.spin_until_future_complete(future, timeout_sec=min(left, SPIN_SLICE_S))
        else:
            done.wait(min(left, WAIT_SLICE_S) if abort is not None else left)
        reason = abort() if abort is not None and not future.done() else None
        if reason:
            raise error(reason)
    if future.cancelled() or future.result() is None:
        raise error(f"{what} failed")
    return future.result()


class ReliableActionClient(ActionClient):
    def __init__(
        self, *args: Any, resend_every_s: float = RESEND_EVERY_S, resend_for_s: float = RESEND_FOR_S, **kwargs: Any
    ) -> None:
        super().__init__(*args, **kwargs)
        self._filing = threading.Lock()
        self._answering = threading.RLock()  # one answer per goal: its sends' responses are taken in turn
        self.resend_every_s, self.resend_for_s = resend_every_s, resend_for_s
        self._superseded = set()  # sequence numbers of sends whose goal was answered by another send

    def send_goal_async(
        self, goal: object, feedback_callback: Callable[[Any], None] | None = None, goal_uuid: Any | None = None
    ) -> Future:
        """A Future of the goal's handle, like rclpy's; the goal is sent again under its ID every
        `resend_every_s` until one send is answered (for at most `resend_for_s`). A caller that stops
        waiting cancels the Future, which ends the repeats."""
        goal_id = goal_uuid or self._generate_random_uuid()
        answer, sends = Future(), []

        def answered(send):
            with self._answering:
                if answer.done() or send.cancelled():
                    return
                handle = send.result()
                if not handle.accepted and len(sends) > 1:
                    handle = self._adopt(goal_id)
                answer.set_result(handle)
                others = [other for other in sends if other is not send and not other.done()]
                for other in others:
                    self._supersede(other)

        def send_once():
            with self._filing:
                send = super(ReliableActionClient, self).send_goal_async(goal, feedback_callback, goal_id)
                sends.append(send)
            send.add_done_callback(answered)

        def resend():
            deadline = time.monotonic() + self.resend_for_s
            while not stop.wait(self.resend_every_s) and time.monotonic() < deadline:
                try:
                    send_once()
                except (InvalidHandle, RCLError):  # the client's node or context is gone: nobody waits
                    return

        stop = threading.Event()
        answer.add_done_callback(lambda _: stop.set())
        send_once()
        if not answer.done():
            threading.Thread(target=resend, name="goal-resend", daemon=True).start()
        return answer

    def _adopt(self, goal_id):
        """The handle of a goal whose repeat the server refused: the first send reached it and only its
        answer was lost (or the server refused the goal; then the result's status is STATUS_UNKNOWN)."""
        response = self._action_type.Impl.SendGoalService.Response(
            accepted=True, stamp=self._node.get_clock().now().to_msg()
        )
        handle = ClientGoalHandle(self, goal_id, response)
        self._goal_handles[bytes(goal_id.uuid)] = weakref.ref(handle)
        return handle

    def _supersede(self, send):
        for sequence, pending in list(self._pending_goal_requests.items()):
            if pending is send:
                self._superseded.add(sequence)
        send.cancel()

    def _cancel_goal_async(self, *args, **kwargs):
        with self._filing:
            return super()._cancel_goal_async(*args, **kwargs)

    def _get_result_async(self, *args, **kwargs):
        with self._filing:
            return super()._get_result_async(*args, **kwargs)

    async def execute(self, taken_data: dict) -> None:
        with self._filing:  # a request sent just before its response arrived is filed by now
            pass
        goal = taken_data.pop("goal", None)
        if goal is not None:
            with self._answering:
                sequence, response = goal
                goal_id = self._goal_sequence_number_to_goal_id.get(sequence)
                adopted = response.accepted and goal_id is not None and bytes(goal_id.uuid) in self._goal_handles
                if sequence in self._superseded or adopted:  # a late answer: the goal has one
                    self._superseded.discard(sequence)
                    if adopted:
                        self._supersede(self._pending_goal_requests[sequence])
                else:
                    await super().execute({"goal": goal})
        if taken_data:
            await super().execute(taken_data)


def call_resending(client: Client, request: object, timeout_s: float, resend_every_s: float = RESEND_EVERY_S) -> Any:
    """The reply to a quick, idempotent service request (one its server answers well within
    `resend_every_s`, and that may be carried out twice), sent again every `resend_every_s` until one
    reply comes; None when none came within `timeout_s`. The other sends' replies are discarded."""
    if not resend_every_s > 0:
        raise ValueError(f"resend_every_s {resend_every_s}: must be positive")
    done = threading.Event()
    sends = []
    deadline = time.monotonic() + timeout_s
    try:
        while True:
            try:
                send = client.call_async(request)
            except (InvalidHandle, RCLError):  # the client's node or context is gone: no reply will come
                return None
            send.add_done_callback(lambda _: done.set())
            sends.append(send)
            left = deadline - time.monotonic()
            if done.wait(max(0.0, min(resend_every_s, left))):
                return next(s.result() for s in sends if s.done())
            if left <= resend_every_s:
                return None
    finally:
        for send in sends:
            if not send.done():
                client.remove_pending_request(send)


def call_from_callback(client: Client, request: object, timeout_s: float, quick: bool = False) -> tuple[Any, str]:
    """A service call from inside a node's callback (the client in a callback group of its own): the
    server awaited for DISCOVERY_S, then (reply or None, the reason there is none). A `quick` (idempotent)
    request is sent again every RESEND_EVERY_S while unanswered; any other is sent once."""
    if not client.wait_for_service(timeout_sec=DISCOVERY_S):
        return None, f"{client.srv_name} is not available"
    reply = call_resending(client, request, timeout_s, resend_every_s=RESEND_EVERY_S if quick else timeout_s)
    if reply is None:
        return None, f"no reply from {client.srv_name} within {timeout_s:g} s"
    return reply, ""


@contextlib.contextmanager
def repeats_end_on_failure(answer: Future) -> Iterator[Future]:
    """Around a wait on a goal's answer (ReliableActionClient.send_goal_async): a wait that fails cancels
    the answer, which ends the goal's repeats (a restarted server would take one and run it)."""
    try:
        yield answer
    except BaseException:
        answer.cancel()
        raise


class ReliableActionServer(ActionServer):
    """An ActionServer that runs a goal it accepted even when the acceptance could not be sent (the client
    not matched yet): rclpy would keep such a goal without running it, and the client's repeat of its ID
    (ReliableActionClient) would adopt a goal that never ends."""

    def __init__(self, node: Any, action_type: Any, action_name: str, execute_callback: Callable, **kwargs: Any):
        def execute(handle):
            try:
                return execute_callback(handle)
            except Exception as exc:  # a bug: the client still gets a result that says so
                result = unexpected_failure(action_type.Result(), node, action_name, exc)
                if handle.is_active and node.context.ok():
                    handle.abort()
                return result

        super().__init__(node, action_type, action_name, execute, **kwargs)
        self._handle = _AnswerFailureTolerant(self._handle, self._logger)


def serve(node: Node, srv_type: Any, name: str, callback: Callable, **kwargs: Any) -> Any:
    """node.create_service with a callback whose unexpected exception (a bug: user errors are answered, not
    raised) is logged with its traceback and answered with success false and the reason, instead of ending
    the node's spin."""

    def guarded(request, response):
        try:
            return callback(request, response)
        except Exception as exc:
            return unexpected_failure(response, node, name, exc)

    return node.create_service(srv_type, name, guarded, **kwargs)


def unexpected_failure(answer: Any, node: Node, name: str, exc: Exception) -> Any:
    """`answer` (a service response or an action result) filled for an exception that escaped its callback,
    its traceback logged: success false where it has one, the reason in its message. While the node shuts
    down (SIGINT/SIGTERM) its calls fail for that reason alone: no bug, nothing logged."""
    if node.context.ok():
        node.get_logger().error(f"{name} failed on an unexpected error:\n{traceback.format_exc()}")
        text = f"{name} failed on an unexpected error ({type(exc).__name__}: {exc}); the node's log has the traceback"
    else:
        text = f"{name} did not finish: the node is shutting down"
    if hasattr(answer, "success"):
        answer.success = False
    if hasattr(answer, "message"):
        answer.message = text
    elif hasattr(answer, "status_message"):  # sensor_msgs/SetCameraInfo
        answer.status_message = text
    return answer


class ActionHandleProxy:
    """Stands in for an rclpy action server's rcl handle (`ActionServer._handle`) and passes everything to
    it (`inner`); a subclass changes what it must."""

    def __init__(self, handle: Any) -> None:
        self.inner = handle

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def __enter__(self):
        return self.inner.__enter__()

    def __exit__(self, *exc):
        return self.inner.__exit__(*exc)


class _AnswerFailureTolerant(ActionHandleProxy):
    """A handle whose failure to send a goal's answer is logged, not raised."""

    def __init__(self, handle, logger) -> None:
        super().__init__(handle)
        self._logger = logger

    def send_goal_response(self, header, response):
        try:
            self.inner.send_goal_response(header, response)
        except RCLError as exc:
            self._logger.warning(
                f"a goal's answer could not be sent ({exc}); the goal runs, and the client's repeat of its ID finds it"
            )


def unknown_goal(outcome: Any) -> bool:
    """Whether a goal's result (a GetResult response) says the server does not hold the goal: an adopted
    goal the server had refused, or one it no longer keeps."""
    return outcome.status == GoalStatus.STATUS_UNKNOWN


def action_server_ids(node: Node, action_name: str) -> set[bytes]:
    """The action servers of `action_name` in the graph, as the GIDs of their status publishers: a
    restarted server has a new one, so a set that changed while a goal ran means its server is gone."""
    return {bytes(p.endpoint_gid) for p in node.get_publishers_info_by_topic(f"{action_name}/_action/status")}


class ActionServerWatch:
    """Taken when a goal is sent: whether the action's servers changed since (the one the goal went to
    restarted or vanished), which means the goal will never answer. The graph query costs more than a
    waiter's other checks, so it runs at most every `every_s`."""

    def __init__(self, node: Node, action_name: str, every_s: float = 0.5) -> None:
        self.node, self.action_name, self.every_s = node, action_name, every_s
        self.ids = action_server_ids(node, action_name)
        self._next_check = time.monotonic() + every_s
        self._replaced = False

    def replaced(self) -> bool:
        now = time.monotonic()
        if not self._replaced and now >= self._next_check:
            self._next_check = now + self.every_s
            self._replaced = action_server_ids(self.node, self.action_name) != self.ids
        return self._replaced
