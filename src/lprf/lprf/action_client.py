"""An rclpy ActionClient safe to call from one thread while a multi-threaded executor spins it, and how
a client tells that the action server it sent a goal to was replaced (restarted) or is gone.

rclpy 7.1's ActionClient sends a goal (or cancel, or result) request first and files its future after:
a response taken by another executor thread in between is dropped ("Ignoring unexpected goal response")
and that goal never answers. Here sending and filing happen under a lock, and a response is handled only
once no send is half done."""
from __future__ import annotations

import threading
import time

from rclpy.action import ActionClient


class LockedActionClient(ActionClient):
    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._filing = threading.Lock()

    def send_goal_async(self, *args, **kwargs):
        with self._filing:
            return super().send_goal_async(*args, **kwargs)

    def _cancel_goal_async(self, *args, **kwargs):
        with self._filing:
            return super()._cancel_goal_async(*args, **kwargs)

    def _get_result_async(self, *args, **kwargs):
        with self._filing:
            return super()._get_result_async(*args, **kwargs)

    async def execute(self, taken_data):
        with self._filing:     # a request sent just before its response arrived is filed by now
            pass
        return await super().execute(taken_data)


def action_server_ids(node, action_name: str) -> set:
    """The action servers of `action_name` in the graph, as the GIDs of their status publishers: a
    restarted server has a new one, so a set that changed while a goal ran means its server is gone."""
    return {bytes(p.endpoint_gid) for p in node.get_publishers_info_by_topic(f"{action_name}/_action/status")}


class ActionServerWatch:
    """Taken when a goal is sent: whether the action's servers changed since (the one the goal went to
    restarted or vanished), which means the goal will never answer. The graph query costs more than a
    waiter's other checks, so it runs at most every `every_s`."""

    def __init__(self, node, action_name: str, every_s: float = 0.5):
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
