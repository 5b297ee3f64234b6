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


# Tests with these fixtures run a ROS graph of processes over DDS (marker `graph`): `make test` runs them one
# at a time, after the in-process tests, which it spreads over the cores. A graph test's timing (frames per
# second of a simulated camera, a node's restart) holds on a loaded machine, not with a core taken from it.
GRAPH_FIXTURES = {"processes", "ros_env", "ros_node"}


def pytest_collection_modifyitems(config, items):
    for item in items:
        if GRAPH_FIXTURES & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.graph)


def _next_domain() -> int:
    """A DDS domain for the next test: pytest-xdist's workers (`make test` runs two) each draw from a
    block of domains of their own, so that two tests running at once never share one; within the block
    the pid spreads concurrent runs of the suite."""
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    worker = int(os.environ.get("PYTEST_XDIST_WORKER", "gw0").removeprefix("gw"))
    block = 100 // max(1, workers)
    return 1 + worker * block + (os.getpid() * 13 + next(_domains)) % block


@pytest.fixture
def ros_env():
    """The environment for node processes: this test's own DDS domain, discovery on this machine only."""
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(_next_domain())
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["PYTHONUNBUFFERED"] = "1"
    return env


class Processes:
    """The test's processes. Each one's stderr (where ROS nodes log) goes to a file of its own in
    `log_dir`, never to a pipe nobody reads (a chatty node would block on it); a failed test shows the
    tail of every log (pytest_runtest_makereport below). stdout stays a pipe for the tests that read it."""

    def __init__(self, env, log_dir):
        self.env, self.log_dir = env, log_dir
        self.running, self.logs = [], {}

    def start(self, *args, **kwargs):
        log = None
        if "stderr" not in kwargs:
            path = self.log_dir / f"{len(self.running):02d}_{Path(args[1] if args[0] == '-m' else args[0]).name}.log"
            log = kwargs["stderr"] = path.open("w")
        proc = subprocess.Popen(
            [sys.executable, *args],
            env=self.env,
            stdout=kwargs.pop("stdout", subprocess.PIPE),
            text=True,
            cwd=ROOT,
            **kwargs,
        )
        if log:
            log.close()  # the child holds its own descriptor
            self.logs[proc] = path
        self.running.append(proc)
        return proc

    def log(self, proc) -> str:
        """What the process wrote to stderr so far."""
        return self.logs[proc].read_text(errors="replace")

    def tails(self, lines=30) -> str:
        return "\n".join(
            f"--- {' '.join(proc.args[1:4])} (exit {proc.poll()}), {path}:\n"
            + "\n".join(self.log(proc).splitlines()[-lines:])
            for proc, path in self.logs.items()
        )

    def lprf(self, *args, **kwargs):
        """Starts `lprf ...` in the background."""
        return self.start("-m", "lprf.cli", *args, **kwargs)

    def run_lprf(self, *args, timeout=120):
        """Runs `lprf ...` to its end; returns the CompletedProcess (text)."""
        return subprocess.run(
            [sys.executable, "-m", "lprf.cli", *args],
            env=self.env,
            capture_output=True,
            text=True,
            timeout=timeout,
            cwd=ROOT,
        )

    def stop_all(self):
        from lprf.testing import stop_processes

        stop_processes(self.running)


@pytest.fixture
def processes(ros_env, tmp_path_factory):
    procs = Processes(ros_env, tmp_path_factory.mktemp("process_logs"))
    yield procs
    procs.stop_all()


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """A failed test's report carries the tail of each of its processes' logs: a CI run keeps nothing else."""
    report = (yield).get_result()
    processes = getattr(item, "funcargs", {}).get("processes")
    if report.failed and isinstance(processes, Processes) and processes.logs:
        report.sections.append(("process logs", processes.tails()))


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
