"""DDS-Security with the pinned ROS 2 wheels: their Fast DDS (2.14, ros-fastrtps) is built without the
security plugins, so a node asked to run secured cannot start (docs/security.md). It says so in one line and
exits 2. Should a later pin carry the plugins, this test fails: the node set could then run secured."""

import subprocess
import sys

ENCLAVE_FILES = (
    "identity_ca.cert.pem",
    "cert.pem",
    "key.pem",
    "permissions_ca.cert.pem",
    "governance.p7s",
    "permissions.p7s",
)


def test_a_node_asked_for_dds_security_says_that_the_wheels_lack_it(ros_env, tmp_path):
    enclave = tmp_path / "keystore" / "enclaves" / "lprf"
    enclave.mkdir(parents=True)
    for name in ENCLAVE_FILES:  # their content is never read: Fast DDS refuses before
        (enclave / name).write_text("")
    env = {
        **ros_env,
        "ROS_SECURITY_ENABLE": "true",
        "ROS_SECURITY_STRATEGY": "Enforce",
        "ROS_SECURITY_KEYSTORE": str(tmp_path / "keystore"),
        "ROS_SECURITY_ENCLAVE_OVERRIDE": "/lprf",
    }
    result = subprocess.run(
        [sys.executable, "-m", "lprf_table.node", "--ros-args", "-p", "port:=sim"],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 2, result.stderr
    assert "doesn't have the security libraries" in result.stderr and "no DDS-Security plugins" in result.stderr
    assert "docs/security.md" in result.stderr and "Traceback" not in result.stderr + result.stdout
