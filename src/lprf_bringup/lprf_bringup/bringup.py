"""`lprf up [PROFILE]`: the node set as separate processes, from a YAML profile (the embedded `sim` and
`hardware`, or a file of yours), supervised: helpers first (processes that are not ROS nodes, e.g. the
MARS 8 simulator), each node once the helpers it needs are ready; a process that dies is started again
after a back-off that doubles up to a limit; one log per process; a status line whenever a process
changes state; SIGINT/SIGTERM stop everything cleanly. A node that exits with code 2 has a configuration
error: restarting cannot help, so everything stops and its message is shown.

The profile (see profiles/sim.yaml):
    description: text
    parameters: FILE            # the nodes' parameters, ROS 2 parameter-file format, beside the profile
    devices: [{path: /dev/ttyUSB0, what: text}]   # must exist before anything starts
    helpers: {NAME: {command: [ARGS for python], ready: LINE PREFIX}}
    nodes: {NAME: {module: PYTHON MODULE, executable: CONSOLE SCRIPT, needs: [HELPER], set: {PARAM: VALUE}}}
`${run_dir}` and `${output_dir}` in commands and `set` values are replaced for the run.
src/lprf_bringup/launch/lprf.launch.py
reads the same profile through `load_profile` and `node_arguments`."""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from lprf import names
from lprf.errors import LprfError
from lprf.fileio import read_yaml, write_text
from lprf_bringup.dds_shm import remove_zombie_files

PROFILES = Path(__file__).resolve().parent / "profiles"
FIRST_BACKOFF_S = 1.0
MAX_BACKOFF_S = 30.0
HEALTHY_AFTER_S = 30.0  # a process that ran this long starts again from the first back-off
READY_TIMEOUT_S = 20.0
# What Fast DDS prints when a (re)started participant cannot open its shared-memory listening port, which
# leaves it deaf while the others write into that port (lprf_bringup.dds_shm; Fast-DDS issues #5469, #6117).
DEAF_PORT_LINE = "open_and_lock_file failed"
DEAF_WINDOW_S = 60.0  # a participant's ports are opened as its process starts, even on a loaded machine
OUTPUT_DRAIN_S = 2.0
STOP_TIMEOUT_S = 10.0
CONFIGURATION_ERROR = 2  # what every lprf node exits with on bad parameters (lprf.node_main)


@dataclass
class ProcessSpec:
    name: str
    argv: list  # after `python`
    ready: str = ""  # helpers: the line that says it is up
    needs: list = field(default_factory=list)
    helper: bool = False
    executable: str = ""  # nodes: the console script `ros2 launch` runs


@dataclass
class Profile:
    name: str
    path: Path
    description: str
    parameters: Path | None
    devices: list
    processes: list  # helpers first, then nodes, in the file's order


def profile_path(name_or_path: str) -> Path:
    """An embedded profile by name (`sim`, `hardware`) or a YAML file."""
    if name_or_path in available_profiles():
        return PROFILES / f"{name_or_path}.yaml"
    path = Path(name_or_path)
    if not path.is_file():
        raise LprfError(
            f"profile '{name_or_path}': neither an embedded profile ({', '.join(available_profiles())}) nor a YAML file"
        )
    return path


def available_profiles() -> list:
    return sorted(p.stem for p in PROFILES.glob("*.yaml") if not p.name.endswith(".params.yaml"))


def load_profile(name_or_path: str, run_dir, output_dir, namespace: str | None = None) -> Profile:
    """Reads and checks a profile; substitutes ${run_dir} and ${output_dir}. `namespace`: the nodes' namespace
    (default /lprf: every name /lprf/...)."""
    path = profile_path(name_or_path)
    data = read_yaml(path, "profile")
    if not isinstance(data, dict) or not isinstance(data.get("nodes"), dict) or not data["nodes"]:
        raise LprfError(f"profile {path}: give `nodes:` as a mapping NAME: {{module: ...}}")
    unknown = set(data) - {"description", "parameters", "devices", "helpers", "nodes"}
    if unknown:
        raise LprfError(f"profile {path}: unknown keys {sorted(unknown)}")
    values = {"run_dir": str(Path(run_dir).resolve()), "output_dir": str(Path(output_dir).resolve())}
    namespace = checked_namespace(namespace)
    parameters = _parameters_file(path, data)
    helpers = data.get("helpers") or {}
    _check_profile_shape(path, data, helpers)
    processes = []
    for name, spec in helpers.items():
        processes.append(
            ProcessSpec(
                name, [_substitute(str(a), values) for a in spec["command"]], str(spec.get("ready", "")), helper=True
            )
        )
    for name, spec in data["nodes"].items():
        needs = list(spec.get("needs") or [])
        missing = [n for n in needs if n not in helpers]
        if missing:
            raise LprfError(f"profile {path}: node '{name}' needs {missing}, which are not helpers of the profile")
        overrides = {k: _substitute_value(v, values) for k, v in (spec.get("set") or {}).items()}
        module = str(spec["module"])
        processes.append(
            ProcessSpec(
                name,
                ["-m", module, *node_arguments(parameters, overrides, namespace)],
                needs=needs,
                executable=str(spec.get("executable") or module.split(".")[0].removeprefix("lprf_") + "_node"),
            )
        )
    devices = data.get("devices") or []
    return Profile(
        path.stem,
        path,
        str(data.get("description", "")),
        parameters,
        [{"path": _substitute(str(d["path"]), values), "what": str(d.get("what", ""))} for d in devices],
        processes,
    )


def _check_profile_shape(path: Path, data: dict, helpers) -> None:
    """Every entry of a profile of the kind its reader takes, or an LprfError naming the entry and its form."""

    def scalar(value) -> bool:
        return isinstance(value, (str, int, float, bool))

    def parameter_value(value) -> bool:
        return scalar(value) or (isinstance(value, list) and all(scalar(v) for v in value))

    def fail(what: str):
        raise LprfError(f"profile {path}: {what}")

    if not isinstance(helpers, dict):
        fail("give `helpers:` as a mapping NAME: {command: [ARGS], ready: TEXT}")
    for name, spec in helpers.items():
        if not isinstance(name, str) or not isinstance(spec, dict) or not isinstance(spec.get("command"), list):
            fail(f"helper '{name}' needs `command: [ARGS]` (arguments to python)")
        if not spec["command"] or not all(scalar(a) for a in spec["command"]) or not scalar(spec.get("ready", "")):
            fail(f"helper '{name}': `command:` is a list of words and `ready:` a text")
        first = str(spec["command"][0])
        if (first == "-m" and len(spec["command"]) < 2) or (first.startswith("-") and first != "-m"):
            fail(f"helper '{name}': `command:` is [-m, MODULE, ARGS...] or [SCRIPT, ARGS...]")
    for name, spec in data["nodes"].items():
        if not isinstance(name, str) or not isinstance(spec, dict) or not isinstance(spec.get("module"), str):
            fail(f"node '{name}' needs `module:` (e.g. lprf_camera.node)")
        if not spec["module"] or not isinstance(spec.get("needs") or [], list):
            fail(f"node '{name}': `module:` names a module and `needs:` is a list of helpers")
        if not all(isinstance(n, str) for n in spec.get("needs") or []):
            fail(f"node '{name}': `needs:` lists helpers by name")
        if not isinstance(spec.get("set") or {}, dict) or not all(
            isinstance(k, str) and parameter_value(v) for k, v in (spec.get("set") or {}).items()
        ):
            fail(f"node '{name}': `set:` maps parameter names to values (a number, a text or a list of them)")
        if not isinstance(spec.get("executable", ""), (str, type(None))):
            fail(f"node '{name}': `executable:` is the name of its console script")
    devices = data.get("devices") or []
    if not isinstance(devices, list) or not all(
        isinstance(d, dict) and isinstance(d.get("path"), str) and d["path"] for d in devices
    ):
        fail("each device needs `path:` (and `what:`)")


def checked_namespace(namespace: str | None) -> str:
    """A namespace for the node set, in its ROS form (/rig_a), or a clear error."""
    ns = names.namespace(namespace)
    if not re.fullmatch(r"(/[A-Za-z_][A-Za-z0-9_]*)+", ns):
        raise LprfError(
            f"namespace '{namespace}': give a ROS name such as rig_a or /cell_2/rig_a (letters, "
            "digits and underscores, each part starting with a letter or an underscore)"
        )
    return ns


def node_arguments(parameters: Path | None, overrides: dict, namespace: str = names.DEFAULT_NAMESPACE) -> list:
    """The --ros-args of a node: its namespace, the profile's parameter file, then its own `set` values."""
    args = ["--ros-args", "-r", f"__ns:={namespace}"]
    if parameters:
        args += ["--params-file", str(parameters)]
    for key, value in overrides.items():
        args += ["-p", f"{key}:={_ros_value(value)}"]
    return args


def ros_package_and_executable(spec: ProcessSpec) -> tuple:
    """A node's package and console script, for ROS's launch: lprf_camera.node -> (lprf_camera, camera_node)
    unless the profile names its `executable`."""
    return spec.argv[1].split(".")[0], spec.executable


def check_devices(profile: Profile):
    missing = [d for d in profile.devices if not Path(d["path"]).exists()]
    if missing:
        raise LprfError(
            "; ".join(f"{d['path']} does not exist ({d['what'] or 'a device of the profile'})" for d in missing)
            + f". Connect it, or change the path in a copy of {profile.path} and run `lprf up COPY.yaml`"
        )


def _parameters_file(path: Path, data: dict) -> Path | None:
    if not data.get("parameters"):
        return None
    file = (path.parent / str(data["parameters"])).resolve()
    if not file.is_file():
        raise LprfError(f"profile {path}: its parameter file {file} does not exist")
    params = read_yaml(file, "parameter file")
    if not isinstance(params, dict) or not all(isinstance(v, dict) and "ros__parameters" in v for v in params.values()):
        raise LprfError(f"{file} is not a ROS 2 parameter file (/**/NODE_NAME: {{ros__parameters: {{...}}}})")
    # A bare node name matches that node in the root namespace only, and the lprf nodes run in /lprf (or
    # the namespace given): its parameters would be dropped without a word.
    bare = [key for key in params if not str(key).startswith("/")]
    if bare:
        raise LprfError(
            f"{file}: {', '.join(map(str, bare))} would match only a node in the root namespace, and "
            f"the lprf nodes run in {names.DEFAULT_NAMESPACE} or the namespace given: write "
            f"{', '.join(f'/**/{key}' for key in bare)} (any namespace) instead"
        )
    return file


def _substitute_value(value, values: dict):
    """A `set` value with ${run_dir} and ${output_dir} replaced, in a text or in a list's texts."""
    if isinstance(value, list):
        return [_substitute_value(v, values) for v in value]
    return _substitute(value, values) if isinstance(value, str) else value


def _substitute(text: str, values: dict) -> str:
    for key, value in values.items():
        text = text.replace("${" + key + "}", value)
    if "${" in text:
        raise LprfError(f"'{text}': only ${{run_dir}} and ${{output_dir}} can be substituted")
    return text


def _ros_value(value) -> str:
    """A value as `-p name:=value` reads it (YAML)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    return json.dumps(value) if isinstance(value, (list, dict)) else str(value)


# ---- supervision ----------------------------------------------------------------------------------------
class Supervised:
    """One process of the profile and its restarts."""

    def __init__(self, spec: ProcessSpec, log_dir: Path, env: dict):
        self.spec, self.env = spec, env
        self.log_path = log_dir / f"{spec.name}.log"
        self.proc: subprocess.Popen | None = None
        self.started_at = 0.0
        self.restarts = 0
        self.backoff = FIRST_BACKOFF_S
        self.next_start = 0.0
        self.ready = threading.Event()
        self.deaf = ""  # Fast DDS's line when this run of it could not open its shared-memory port
        self.ended_because = ""  # why lprf up ended this run itself
        self.copier: threading.Thread | None = None
        self.last_exit = None

    def start(self):
        log = open(self.log_path, "a", buffering=1)
        log.write(f"---- {time.strftime('%Y-%m-%d %H:%M:%S')} start {' '.join(self.spec.argv)}\n")
        self.ready.clear()
        self.deaf, self.ended_because = "", ""
        self.proc = subprocess.Popen(
            # Through lprf.lifetime: the child ends with the supervisor, even one killed by SIGKILL.
            [sys.executable, "-m", "lprf.lifetime", str(os.getpid()), *self.spec.argv],
            env=self.env,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,  # copied to the log by a thread that watches for the ready and deaf lines
            stderr=subprocess.STDOUT,
            encoding="utf-8",
            errors="backslashreplace",  # a device SDK's bytes must not end the reading, or the node blocks
            start_new_session=True,
        )
        self.started_at = time.monotonic()
        if not self.spec.ready:
            self.ready.set()
        self.copier = threading.Thread(target=self._copy_output, args=(self.proc, log), daemon=True)
        self.copier.start()

    def _copy_output(self, proc, log):
        with log:
            for line in proc.stdout:
                with contextlib.suppress(OSError):  # a full disk loses log lines; the pipe is still read
                    log.write(line)
                if self.spec.ready and line.startswith(self.spec.ready):
                    self.ready.set()
                # Fast DDS opens a participant's ports as the process starts; a later run's line is its own.
                starting = time.monotonic() - self.started_at < DEAF_WINDOW_S
                if DEAF_PORT_LINE in line and proc is self.proc and starting and not self.deaf:
                    self.deaf = line.strip()

    def wait_for_output(self):
        """Until an ended run's last lines, which may still be in the pipe, are in its log."""
        if self.copier is not None:
            self.copier.join(OUTPUT_DRAIN_S)

    @property
    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self, deadline: float):
        if not self.running:
            return
        self.proc.send_signal(signal.SIGINT)
        try:
            self.proc.wait(max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.wait_for_output()

    def last_lines(self, count=5) -> str:
        try:
            lines = self.log_path.read_text(errors="replace").splitlines()
        except OSError:
            return ""
        return "\n".join(lines[-count:])


def _without_colours(text: str) -> str:
    return re.sub(r"\x1b\[[0-9;]*m", "", text)


def exit_reason(code: int) -> str:
    return f"killed by {signal.Signals(-code).name}" if code < 0 else f"exit code {code}"


class Supervisor:
    def __init__(self, profile: Profile, run_dir, env: dict | None = None, out=sys.stdout):
        self.profile = profile
        self.run_dir = Path(run_dir)
        self.log_dir = self.run_dir / "logs"
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.env = dict(env or os.environ)
        self.env["PYTHONUNBUFFERED"] = "1"
        self.out = out
        self.procs = {spec.name: Supervised(spec, self.log_dir, self.env) for spec in profile.processes}
        self.stopping = threading.Event()
        self.failure = ""

    def say(self, text: str):
        print(f"lprf up: {text}", file=self.out, flush=True)

    def status_line(self) -> str:
        parts = []
        for name, p in self.procs.items():
            state = f"up pid {p.proc.pid}" if p.running else ("waiting" if p.proc is None else "down")
            parts.append(f"{name} {state}" + (f" ({p.restarts} restarts)" if p.restarts else ""))
        return "status: " + ", ".join(parts)

    def write_status(self):
        status = {
            name: {
                "pid": p.proc.pid if p.running else None,
                "restarts": p.restarts,
                "log": str(p.log_path),
                "last_exit": p.last_exit,
            }
            for name, p in self.procs.items()
        }
        write_text(self.run_dir / "status.json", json.dumps(status, indent=1) + "\n")

    def _start(self, p: Supervised) -> bool:
        for need in p.spec.needs:
            if not self.procs[need].ready.wait(READY_TIMEOUT_S):
                p.next_start = time.monotonic() + p.backoff  # tried again, like a process that stopped
                self.say(f"{p.spec.name} waits for {need}, which is not ready; trying again in {p.backoff:g} s")
                return False
        p.start()
        if p.spec.ready and not p.ready.wait(READY_TIMEOUT_S):
            self.say(f"{p.spec.name} did not print '{p.spec.ready}' within {READY_TIMEOUT_S:g} s; see {p.log_path}")
        return True

    def run(self) -> int:
        """Starts everything and supervises until SIGINT/SIGTERM (returns 0) or a configuration error (2)."""
        self.say(f"profile {self.profile.name} ({self.profile.description}); logs in {self.log_dir}")
        self._remove_dead_shared_memory()
        for p in self.procs.values():
            self._start(p)
        self.write_status()
        self.say(self.status_line())
        while not self.stopping.wait(0.1):
            changed = False
            for p in self.procs.values():
                changed |= self._watch(p)
            if self.failure:
                break
            if changed:
                self.write_status()
                self.say(self.status_line())
        self.shutdown()
        if self.failure:
            print(f"lprf up: error: {self.failure}", file=sys.stderr, flush=True)
            return CONFIGURATION_ERROR
        return 0

    def _watch(self, p: Supervised) -> bool:
        now = time.monotonic()
        if p.proc is not None and p.proc.poll() is not None and p.next_start == 0.0:
            code = p.proc.returncode
            p.last_exit = p.ended_because or exit_reason(code)
            if code == CONFIGURATION_ERROR and not p.spec.helper:
                p.wait_for_output()
                self.failure = (
                    f"{p.spec.name} stopped with a configuration error (restarting cannot help):\n"
                    f"{p.last_lines()}\n(log: {p.log_path})"
                )
                return True
            if now - p.started_at > HEALTHY_AFTER_S:
                p.backoff = FIRST_BACKOFF_S
            p.next_start = now + p.backoff
            self.say(f"{p.spec.name} stopped ({p.last_exit}); starting it again in {p.backoff:g} s")
            p.backoff = min(p.backoff * 2, MAX_BACKOFF_S)
            return True
        if p.deaf and p.running and not p.ended_because:
            self.say(
                f"{p.spec.name}: Fast DDS could not open its shared-memory port, so the process would hear "
                f"nothing ({_without_colours(p.deaf)}); ending it to start it again"
            )
            p.ended_because = "ended by lprf up: deaf to DDS"
            p.proc.kill()  # the next look sees it stopped, and restarts it with the dead ports removed
            return True
        if p.next_start and now >= p.next_start:
            p.next_start = 0.0
            p.restarts += 1
            self._remove_dead_shared_memory()
            if self._start(p):
                self.say(f"{p.spec.name} restarted (pid {p.proc.pid}, restart {p.restarts})")
            return True
        return False

    def _remove_dead_shared_memory(self):
        """What dead processes left in /dev/shm would make their restarts deaf (see lprf_bringup.dds_shm)."""
        removed = remove_zombie_files()
        if removed:
            self.say(f"removed {removed} Fast DDS shared-memory port(s)/segment(s) of processes that are gone")

    def request_stop(self, *_):
        self.stopping.set()

    def shutdown(self):
        self.say("stopping")
        deadline = time.monotonic() + STOP_TIMEOUT_S
        # Nodes before the helpers they use; SIGINT ends an rclpy node cleanly.
        for p in reversed(list(self.procs.values())):
            p.stop(deadline)
        self.write_status()
        self.say("stopped")


class UpProcess:
    """`lprf up` as a child process whose output is read line by line: how the demo, the soak and the
    tests start a node set and wait for what it says."""

    def __init__(self, profile, run_dir, output_dir, env: dict | None = None, namespace: str | None = None):
        from lprf.process_output import OutputLines

        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "lprf.cli",
                "up",
                str(profile),
                "--run-dir",
                str(run_dir),
                "--output-dir",
                str(output_dir),
                "--namespace",
                names.namespace(namespace),
            ],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        self.run_dir = Path(run_dir)
        self.output = OutputLines(self.proc.stdout)

    def expect(self, pattern: str, timeout: float = 60.0) -> str:
        """The next line of lprf up's output that matches `pattern` (see OutputLines.expect)."""
        return self.output.expect(pattern, timeout).string

    def wait_up(self, timeout: float = 90.0) -> str:
        """Until a status line shows every process up."""
        return self.expect(r"^lprf up: status: (?!.*\b(waiting|down)\b)", timeout)

    def status(self) -> dict:
        return json.loads((self.run_dir / "status.json").read_text())

    def stop(self, timeout: float = 30.0) -> int:
        """SIGTERM (lprf up stops its processes), then SIGKILL after `timeout` s; the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            return self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            return self.proc.wait()


def default_folders(namespace: str | None) -> tuple:
    """lprf up's run and output folders when none are given: lprf_run/ and lprf_output/, with the namespace
    in their names outside the default one, so that two rigs never share a scan journal or a pty."""
    ns = checked_namespace(namespace)
    suffix = "" if ns == names.DEFAULT_NAMESPACE else "_" + ns.strip("/").replace("/", "_")
    return f"lprf_run{suffix}", f"lprf_output{suffix}"


def run_up(args) -> int:
    run_default, output_default = default_folders(args.namespace)
    run_dir, args.output_dir = Path(args.run_dir or run_default), args.output_dir or output_default
    profile = load_profile(args.profile, run_dir, args.output_dir, args.namespace)
    if args.print:
        for spec in profile.processes:
            print(f"{spec.name}: {sys.executable} {' '.join(spec.argv)}")
        return 0
    check_devices(profile)
    Path(args.output_dir).mkdir(parents=True, exist_ok=True)
    supervisor = Supervisor(profile, run_dir)
    signal.signal(signal.SIGTERM, supervisor.request_stop)
    signal.signal(signal.SIGINT, supervisor.request_stop)
    return supervisor.run()


def register(sub):
    up = sub.add_parser(
        "up", help="start the node set from a profile and supervise it", description=__doc__.split("\n\n")[0]
    )
    up.add_argument(
        "profile",
        nargs="?",
        default="sim",
        help=f"an embedded profile ({', '.join(available_profiles())}) or a profile YAML file",
    )
    up.add_argument(
        "--run-dir",
        help="logs, status.json and run-time files (the pty); default lprf_run, or lprf_run_NAME with --namespace NAME",
    )
    up.add_argument(
        "--output-dir",
        help="scans and calibration sessions (${output_dir}); default lprf_output, or "
        "lprf_output_NAME with --namespace NAME",
    )
    up.add_argument(
        "--namespace",
        default=names.DEFAULT_NAMESPACE,
        help=f"the nodes' namespace (default {names.DEFAULT_NAMESPACE}): every topic, service and action "
        "is under it, and the frame ids are prefixed with it; two rigs on one ROS graph need two",
    )
    up.add_argument("--print", action="store_true", help="print the command lines and exit")
    up.set_defaults(handler=run_up)
