"""Helpers shared by the node tests (they talk to nodes in other processes over DDS)."""
from __future__ import annotations

import itertools
import json
import os
import subprocess
import threading
import time

import rclpy
from rclpy.action import ActionClient
from rclpy.executors import SingleThreadedExecutor

_ids = itertools.count()


def call(node, srv_type, name, request, timeout=30):
    """Calls a service from a node spun by a background executor; waits on the reply's event, not a sleep."""
    client = node.create_client(srv_type, name)
    assert client.wait_for_service(timeout_sec=30), f"no service {name}"
    future = client.call_async(request)
    done = threading.Event()
    future.add_done_callback(lambda _: done.set())
    assert done.wait(timeout), f"no reply from {name}"
    return future.result()


class Watch:
    """Latest messages of a topic, and a way to wait for one that satisfies a condition."""

    def __init__(self, node, msg_type, topic):
        self.latest = None
        self.on_message = None
        self._cond = threading.Condition()
        node.create_subscription(msg_type, topic, self._on, 50)

    def _on(self, msg):
        with self._cond:
            self.latest = msg
            if self.on_message:
                self.on_message(msg)
            self._cond.notify_all()

    def wait_for(self, predicate, timeout):
        deadline = time.monotonic() + timeout
        with self._cond:
            while self.latest is None or not predicate(self.latest):
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                self._cond.wait(remaining)
            return self.latest


class Actions:
    """An action client on a node of its own, driven from the test thread: rclpy's action client is not
    safe to call from one thread while another executor spins it. Feedback messages are kept."""

    def __init__(self, ros_node, action_type, name):
        self.node = rclpy.create_node(f"lprf_test_actions_{os.getpid()}_{next(_ids)}", context=ros_node.context)
        self.executor = SingleThreadedExecutor(context=ros_node.context)
        self.executor.add_node(self.node)
        self.client = ActionClient(self.node, action_type, name)
        self.feedback = []
        assert self.client.wait_for_server(timeout_sec=20), f"no action server {name}"

    def _wait(self, future, timeout):
        self.executor.spin_until_future_complete(future, timeout_sec=timeout)
        assert future.done(), "no answer from the action server"
        return future.result()

    def send(self, goal, timeout=20):
        handle = self._wait(self.client.send_goal_async(goal, feedback_callback=lambda m: self.feedback.append(m.feedback)),
                            timeout)
        assert handle.accepted
        return handle

    def result(self, handle, timeout=60):
        return self._wait(handle.get_result_async(), timeout).result

    def spin_until(self, predicate, timeout):
        """Spins the client's node (feedback arrives) until predicate() holds; False on timeout."""
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > deadline:
                return False
            self.executor.spin_once(timeout_sec=0.05)
        return True

    def cancel(self, handle, timeout=10):
        return self._wait(handle.cancel_goal_async(), timeout)


class SimProcess:
    """The MARS 8 simulator in a process of its own, as the device would be."""

    def __init__(self, processes, link):
        self.link = link
        self.proc = processes.start("-m", "lprf_table.mars8_sim", "--link", str(link), stdin=subprocess.PIPE)
        assert "MARS 8 simulator on" in self.proc.stdout.readline()

    def inject(self, fault):
        self.proc.stdin.write(fault + "\n")
        self.proc.stdin.flush()
        assert self.proc.stdout.readline().strip() == f"ok {fault}"

    @property
    def received(self):
        self.proc.stdin.write("received\n")
        self.proc.stdin.flush()
        return json.loads(self.proc.stdout.readline())

    def close(self):
        self.proc.stdin.close()
        self.proc.wait(10)
