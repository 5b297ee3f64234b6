"""ReliableActionClient and ReliableActionServer, over DDS in this process, with goal answers that fail
to be sent the way rmw_fastrtps fails them to a client it has not matched yet, or that come late: the goal
still runs exactly once and the caller gets its handle, its feedback and its result; a goal the server
refused says so. rclpy's own ActionServer never runs such a goal (the test says so, and fails when rclpy
changes it)."""

import threading
import time
import types

import pytest
import rclpy
from action_msgs.msg import GoalStatus
from lprf_interfaces.action import RotateTable
from rclpy._rclpy_pybind11 import RCLError
from rclpy.action import ActionServer, GoalResponse
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.executors import MultiThreadedExecutor
from rclpy.task import Future

from lprf.actions import (
    ActionHandleProxy,
    ReliableActionClient,
    ReliableActionServer,
    call_resending,
    repeats_end_on_failure,
    serve,
    unknown_goal,
    wait_for_future,
)
from lprf.errors import LprfError

ACTION = "/test/rotate"


class AnswerDropper(ActionHandleProxy):
    """The first `drop` goal answers fail to be sent, as rmw_fastrtps fails them ("client will not receive
    response"). It counts the answers asked for."""

    def __init__(self, handle, drop):
        super().__init__(handle)
        self.drop, self.answers = drop, 0

    def send_goal_response(self, header, response):
        self.answers += 1
        if self.drop > 0:
            self.drop -= 1
            raise RCLError("client will not receive response")
        self.inner.send_goal_response(header, response)


def spin(pair, context, threads):
    """Spins a test's server and client nodes (`pair.server_node`, `pair.client_node`) on a multi-threaded
    executor in a background thread."""
    pair.executor = MultiThreadedExecutor(num_threads=threads, context=context)
    pair.executor.add_node(pair.server_node)
    pair.executor.add_node(pair.client_node)
    pair.thread = threading.Thread(target=pair.executor.spin, daemon=True)
    pair.thread.start()


def stop(pair):
    pair.executor.shutdown()
    pair.thread.join(10)


class Graph:
    """A server node and a client node in this process, spun by a multi-threaded executor (as the
    reconstruction node's client is)."""

    def __init__(
        self,
        context,
        drop=0,
        refuse=False,
        first_answer_delay_s=0.0,
        server_class=ReliableActionServer,
        execute_raises=False,
    ):
        self.goals, self.executions = [], []
        self.server_node = rclpy.create_node("rotate_server", context=context)
        self.client_node = rclpy.create_node("rotate_client", context=context)

        def on_goal(goal):
            self.goals.append(goal.angle)
            if len(self.goals) == 1:
                time.sleep(first_answer_delay_s)
            return GoalResponse.REJECT if refuse else GoalResponse.ACCEPT

        def execute(handle):
            self.executions.append(handle.request.angle)
            if execute_raises:
                raise RuntimeError("the table fell off")
            handle.publish_feedback(RotateTable.Feedback(angle=handle.request.angle / 2))
            handle.succeed()
            return RotateTable.Result(success=True, final_angle=handle.request.angle)

        self.server = server_class(
            self.server_node,
            RotateTable,
            ACTION,
            execute,
            goal_callback=on_goal,
            callback_group=ReentrantCallbackGroup(),
        )
        if server_class is ReliableActionServer:
            self.answers = self.server._handle.inner = AnswerDropper(self.server._handle.inner, drop)
        else:
            self.answers = self.server._handle = AnswerDropper(self.server._handle, drop)
        self.client = ReliableActionClient(self.client_node, RotateTable, ACTION, resend_every_s=0.3)
        spin(self, context, threads=4)
        assert self.client.wait_for_server(timeout_sec=30)

    def wait(self, future, timeout=30):
        done = threading.Event()
        future.add_done_callback(lambda _: done.set())
        assert done.wait(timeout), "no answer"
        return future.result()

    def close(self):
        stop(self)


@pytest.fixture
def context(ros_env, monkeypatch):
    monkeypatch.setenv("ROS_DOMAIN_ID", ros_env["ROS_DOMAIN_ID"])
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    context = rclpy.Context()
    rclpy.init(context=context)
    yield context
    rclpy.shutdown(context=context)


@pytest.fixture
def graph(context):
    graphs = []

    def make(**kwargs):
        graphs.append(Graph(context, **kwargs))
        return graphs[-1]

    yield make
    for made in graphs:
        made.close()


@pytest.mark.parametrize("drop", [0, 1, 2])
def test_a_goal_whose_answers_are_lost_runs_once_and_answers(graph, drop):
    g = graph(drop=drop)
    feedback = []
    handle = g.wait(g.client.send_goal_async(RotateTable.Goal(angle=1.5), feedback_callback=feedback.append))
    assert handle.accepted
    outcome = g.wait(handle.get_result_async())
    assert not unknown_goal(outcome) and outcome.result.success and outcome.result.final_angle == 1.5
    assert g.executions == [1.5]
    assert len(g.goals) == 1  # the repeats were refused as duplicates, not run through the callback
    assert [f.feedback.angle for f in feedback] == [0.75]


def test_an_answer_in_time_is_not_repeated(graph):
    g = graph()
    handle = g.wait(g.client.send_goal_async(RotateTable.Goal(angle=0.5)))
    g.wait(handle.get_result_async())
    time.sleep(3 * g.client.resend_every_s)  # the time in which a repeat would have gone out
    assert g.answers.answers == 1 and g.executions == [0.5]


def test_a_late_answer_still_runs_the_goal_once(graph):
    """The server holds the first send longer than the resend interval: the repeats are answered too
    (refused as duplicates, or one accepted while the first is held, the first then refused), and the
    goal runs once whichever send's answer the caller gets."""
    g = graph(first_answer_delay_s=1.0)
    handle = g.wait(g.client.send_goal_async(RotateTable.Goal(angle=2.0)))
    assert handle.accepted
    assert g.wait(handle.get_result_async()).result.final_angle == 2.0
    deadline = time.monotonic() + 10
    while g.answers.answers < 2 and time.monotonic() < deadline:  # the repeats, answered after the result
        time.sleep(0.05)
    assert g.answers.answers >= 2 and g.executions == [2.0]


def test_a_refused_goal_whose_answer_was_lost_says_it_is_unknown(graph):
    g = graph(drop=1, refuse=True)
    handle = g.wait(g.client.send_goal_async(RotateTable.Goal(angle=1.0)))
    outcome = g.wait(handle.get_result_async())
    assert unknown_goal(outcome) and g.executions == []


def test_a_refused_goal_answered_in_time_is_refused(graph):
    g = graph(refuse=True)
    handle = g.wait(g.client.send_goal_async(RotateTable.Goal(angle=1.0)))
    assert not handle.accepted and g.executions == []


def test_an_exception_out_of_a_goal_aborts_it_with_the_reason(graph):
    """rclpy logs such an exception and aborts the goal with an empty result; the client is told why."""
    g = graph(execute_raises=True)
    handle = g.wait(g.client.send_goal_async(RotateTable.Goal(angle=1.0)))
    outcome = g.wait(handle.get_result_async())
    assert outcome.status == GoalStatus.STATUS_ABORTED and not outcome.result.success
    assert "unexpected error (RuntimeError: the table fell off)" in outcome.result.message


def test_an_exception_out_of_a_service_is_answered_and_the_node_serves_on(context):
    """rclpy's executor re-raises a service callback's exception and the node's spin ends with it."""
    from std_srvs.srv import Trigger

    server_node = rclpy.create_node("broken_server", context=context)
    client_node = rclpy.create_node("broken_client", context=context)

    def broken(request, response):
        raise KeyError("no such step")

    serve(server_node, Trigger, "/test/broken", broken)
    pair = types.SimpleNamespace(server_node=server_node, client_node=client_node)
    spin(pair, context, threads=2)
    try:
        client = client_node.create_client(Trigger, "/test/broken")
        assert client.wait_for_service(timeout_sec=30)
        for _ in range(2):  # the second call is answered too: the executor still spins
            reply = wait_for_future(client.call_async(Trigger.Request()), 30.0, "the broken service")
            assert not reply.success and "unexpected error (KeyError: 'no such step')" in reply.message
    finally:
        stop(pair)


def test_rclpys_own_server_never_runs_a_goal_whose_answer_failed(graph):
    """What ReliableActionServer mends: rclpy keeps the goal and drops it on the floor. When this fails,
    rclpy has changed, and ReliableActionServer may no longer be needed (or may run a goal twice)."""
    g = graph(drop=1, server_class=ActionServer)
    handle = g.wait(g.client.send_goal_async(RotateTable.Goal(angle=1.0)))  # adopted from the refused repeat
    assert handle.accepted
    done = threading.Event()
    handle.get_result_async().add_done_callback(lambda _: done.set())
    assert not done.wait(3.0) and g.executions == []


def test_abandoning_the_answer_ends_the_repeats(graph):
    g = graph(drop=100)  # no answer ever gets through
    with pytest.raises(TimeoutError), repeats_end_on_failure(g.client.send_goal_async(RotateTable.Goal(angle=1.0))):
        time.sleep(2.5 * g.client.resend_every_s)
        raise TimeoutError("the caller's wait ends")
    asked = g.answers.answers
    time.sleep(3 * g.client.resend_every_s)
    assert asked >= 2 and g.answers.answers == asked


class ReplyDropper:
    """A service server in this process whose first `drop` replies are lost, as rclpy loses a reply
    rmw_fastrtps cannot send ("failed to send response (timeout)": logged, not raised)."""

    def __init__(self, context, drop):
        from std_srvs.srv import SetBool

        self.requests, self.drop = [], drop
        self.server_node = rclpy.create_node("switch_server", context=context)
        self.client_node = rclpy.create_node("switch_client", context=context)

        def switch(request, response):
            self.requests.append(request.data)
            response.success = True
            return response

        service = self.server_node.create_service(SetBool, "/test/switch", switch)
        send = service.send_response

        def send_or_lose(response, header):
            if self.drop > 0:
                self.drop -= 1
                return
            send(response, header)

        service.send_response = send_or_lose
        self.client = self.client_node.create_client(SetBool, "/test/switch")
        self.request = SetBool.Request(data=True)
        spin(self, context, threads=2)
        assert self.client.wait_for_service(timeout_sec=30)

    def close(self):
        stop(self)


@pytest.mark.parametrize("drop", [0, 2])
def test_a_quick_request_whose_replies_are_lost_is_answered(context, drop):
    switch = ReplyDropper(context, drop)
    try:
        reply = call_resending(switch.client, switch.request, timeout_s=20, resend_every_s=0.5)
        assert reply is not None and reply.success
        assert len(switch.requests) >= drop + 1  # more only when a reply took longer than the interval
        assert not switch.client._pending_requests  # the lost sends are not kept waiting
    finally:
        switch.close()


def test_a_request_sent_once_whose_reply_is_lost_times_out(context):
    """Resending is what answers it: with the interval as long as the timeout, a lost reply is None."""
    switch = ReplyDropper(context, drop=1)
    try:
        assert call_resending(switch.client, switch.request, timeout_s=1.5, resend_every_s=1.5) is None
        assert len(switch.requests) == 1
    finally:
        switch.close()


class _Aborted(Exception):
    pass


def test_waiting_on_a_future_answers_times_out_gives_up_or_says_it_failed():
    """wait_for_future, the one wait of every node and client: the answer that comes from another thread,
    an early end when abort() gives a reason, a timeout naming what did not answer, an empty answer."""
    answered = Future()
    threading.Timer(0.1, answered.set_result, ("reply",)).start()
    assert wait_for_future(answered, 10.0, "the server") == "reply"
    with pytest.raises(LprfError, match=r"no answer from the table within 0.2 s"):
        wait_for_future(Future(), 0.2, "the table")
    asked = []
    began = time.monotonic()
    with pytest.raises(_Aborted, match="cancelled"):
        wait_for_future(
            Future(),
            30.0,
            "the table",
            abort=lambda: asked.append(1) or (len(asked) > 3 and "cancelled"),
            error=_Aborted,
        )
    assert time.monotonic() - began < 5.0 and len(asked) == 4
    empty = Future()
    empty.set_result(None)
    with pytest.raises(LprfError, match="the table failed"):
        wait_for_future(empty, 1.0, "the table")
    cancelled = Future()
    threading.Timer(0.1, cancelled.cancel).start()
    began = time.monotonic()
    with pytest.raises(LprfError, match="the table failed"):
        wait_for_future(cancelled, 30.0, "the table")
    assert time.monotonic() - began < 5.0


def test_waiting_on_a_future_while_spinning_an_executor(context):
    """The spin= path (lprf.client.Actions): the executor runs the callback that answers the future."""
    from rclpy.executors import SingleThreadedExecutor

    node = rclpy.create_node("wait_spinner", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        answered = Future(executor=executor)
        node.create_timer(0.2, lambda: answered.done() or answered.set_result("from the executor"))
        assert wait_for_future(answered, 10.0, "the timer", spin=executor) == "from the executor"
        with pytest.raises(LprfError, match="gone"):
            wait_for_future(Future(executor=executor), 10.0, "the timer", spin=executor, abort=lambda: "gone")
    finally:
        executor.shutdown()
        node.destroy_node()


# The rclpy code that lprf.actions overrides or reaches into (private methods and attributes of rclpy
# 7.1.6), by the SHA-256 of its source: a new rclpy that changes any of it fails here, before a subtle
# failure elsewhere. Re-read ReliableActionClient and ReliableActionServer against the new code, then
# record the new prefixes.
RCLPY_CODE_RELIED_ON = {
    ("ActionClient", "__init__"): "8278b6f70833d859",  # _pending_goal_requests, _goal_handles, ...
    ("ActionClient", "send_goal_async"): "380c0aa31d573b61",  # files its future after sending
    ("ActionClient", "_cancel_goal_async"): "ed87583b96ed433f",  # overridden: sent under the filing lock
    ("ActionClient", "_get_result_async"): "178d3f56d627de46",  # overridden: sent under the filing lock
    ("ActionClient", "execute"): "dc8121f004a3e108",  # overridden: late answers dropped
    ("ActionClient", "_generate_random_uuid"): "b1665784ac4e33c7",
    ("ActionServer", "__init__"): "c731b966a678cc16",  # _handle and _logger, wrapped
    ("ActionServer", "_execute_goal_request"): "92fb5a9639462fa0",  # calls _handle.send_goal_response
    ("ClientGoalHandle", "__init__"): "d069114332fef221",  # built for an adopted goal
    ("Client", "remove_pending_request"): "e25a1c61fc7e438f",  # call_resending drops its unanswered sends
}


def test_the_rclpy_code_lprf_actions_relies_on_is_unchanged():
    import hashlib
    import inspect

    import rclpy.action
    import rclpy.action.client
    import rclpy.client

    classes = {
        "ActionClient": rclpy.action.ActionClient,
        "ActionServer": rclpy.action.ActionServer,
        "ClientGoalHandle": rclpy.action.client.ClientGoalHandle,
        "Client": rclpy.client.Client,
    }
    changed = [
        f"{cls}.{name}"
        for (cls, name), digest in RCLPY_CODE_RELIED_ON.items()
        if hashlib.sha256(inspect.getsource(getattr(classes[cls], name)).encode()).hexdigest()[:16] != digest
    ]
    assert not changed, (
        f"rclpy changed {', '.join(changed)}, which lprf.actions overrides or relies on: re-read "
        "ReliableActionClient and ReliableActionServer against it, then record the new digests"
    )
