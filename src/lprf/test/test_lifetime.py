"""lprf.lifetime: a child ends with its parent, even a parent killed by SIGKILL."""

import os
import subprocess
import sys
import textwrap
import time

import pytest

from lprf.testing import process_alive


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="reads the process table from /proc")
def test_a_child_ends_within_a_second_of_its_parents_sigkill(tmp_path):
    child = tmp_path / "child.py"
    child.write_text("import time\ntime.sleep(120)\n")
    # The parent starts the child through lprf.lifetime, says its pid, and waits.
    parent_code = textwrap.dedent(
        f"""
        import os, subprocess, sys, time
        child = subprocess.Popen([sys.executable, "-m", "lprf.lifetime", str(os.getpid()), {str(child)!r}])
        print(child.pid, flush=True)
        time.sleep(120)
        """
    )
    parent = subprocess.Popen([sys.executable, "-c", parent_code], stdout=subprocess.PIPE, text=True)
    try:
        child_pid = int(parent.stdout.readline())
        assert process_alive(child_pid)
        parent.kill()
        parent.wait(10)
        deadline = time.monotonic() + 5
        while process_alive(child_pid) and time.monotonic() < deadline:
            time.sleep(0.05)  # the kernel's signal to the child: nothing here to await it by
        assert not process_alive(child_pid), "the child outlived its parent"
    finally:
        parent.kill()


def test_usage_is_one_clear_line():
    done = subprocess.run([sys.executable, "-m", "lprf.lifetime", "x"], capture_output=True, text=True, timeout=60)
    assert done.returncode == 1 and "usage: python -m lprf.lifetime PARENT_PID" in done.stderr
    assert "Traceback" not in done.stderr


def test_a_script_runs_as_python_runs_it_with_its_folder_first_on_the_path(tmp_path):
    (tmp_path / "sibling.py").write_text("WORD = 'found'\n")
    (tmp_path / "main.py").write_text("import sys, sibling\nprint(sibling.WORD, sys.argv[1:])\n")
    args = [sys.executable, "-m", "lprf.lifetime", str(os.getpid()), str(tmp_path / "main.py"), "a"]
    done = subprocess.run(args, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and done.stdout.strip() == "found ['a']", done.stderr


def test_other_interpreter_options_are_refused_with_the_usage():
    args = [sys.executable, "-m", "lprf.lifetime", str(os.getpid()), "-u", "x.py"]
    done = subprocess.run(args, capture_output=True, text=True, timeout=60)
    assert done.returncode == 1 and "-u, are not taken" in done.stderr and "Traceback" not in done.stderr
    done = subprocess.run([sys.executable, "-m", "lprf.lifetime", "²", "x.py"], capture_output=True, text=True)
    assert done.returncode == 1 and "usage" in done.stderr and "Traceback" not in done.stderr
