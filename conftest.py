"""Shared test fixtures: ROS processes spawned with the project environment and a ROS_DOMAIN_ID of
their own, so that concurrent runs and tests never hear each other."""
import itertools
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent
_domains = itertools.count()


@pytest.fixture
def ros_env():
    """The environment for node processes: this test's own DDS domain, discovery on this machine only."""
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(1 + (os.getpid() * 13 + next(_domains)) % 100)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["PYTHONUNBUFFERED"] = "1"
    return env


class Processes:
    def __init__(self, env):
        self.env = env
        self.running = []

    def start(self, *args, **kwargs):
        proc = subprocess.Popen([sys.executable, *args], env=self.env, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, cwd=ROOT, **kwargs)
        self.running.append(proc)
        return proc

    def lprf(self, *args):
        """Starts `lprf ...` in the background."""
        return self.start("-m", "lprf.cli", *args)

    def run_lprf(self, *args, timeout=120):
        """Runs `lprf ...` to its end; returns the CompletedProcess (text)."""
        return subprocess.run([sys.executable, "-m", "lprf.cli", *args], env=self.env, capture_output=True,
                              text=True, timeout=timeout, cwd=ROOT)

    def stop_all(self):
        from lprf.testing import stop_processes
        stop_processes(self.running)


@pytest.fixture
def processes(ros_env):
    procs = Processes(ros_env)
    yield procs
    procs.stop_all()


@pytest.fixture
def ros_node(ros_env):
    """An rclpy node in the test process, on the test's domain, spun by a background executor."""
    import threading

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    os.environ["ROS_DOMAIN_ID"] = ros_env["ROS_DOMAIN_ID"]
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node(f"lprf_test_{os.getpid()}", context=context)
    # One thread: rclpy's multi-threaded executor costs more CPU than it saves on two cores.
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    thread = threading.Thread(target=executor.spin, daemon=True)
    thread.start()
    yield node
    executor.shutdown()
    node.destroy_node()
    rclpy.shutdown(context=context)
    thread.join(5)
