"""colcon builds the repository as a ROS 2 package, and the node it installs starts and answers at once.

A workspace in a temporary folder holds the repository (ws/src/human_limits_ros, a symlink); the venv is
its underlay, as an apt-installed Jazzy would be (AMENT_PREFIX_PATH and CMAKE_PREFIX_PATH, and its python
for CMake). The installed human_limits_node then runs in the environment of install/setup.bash with the
venv kept on AMENT_PREFIX_PATH, on a private ROS domain, with numba reporting what it compiles.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from human_limits_ros.cli import LimitsClient
from human_limits_ros.testing import NodeProcess, console_script, first_answer

pytestmark = pytest.mark.timeout(600)

REPOSITORY = Path(__file__).resolve().parents[1]
VENV = Path(sys.prefix)


def underlay_environment() -> dict[str, str]:
    """This environment with the venv as the only ROS prefix (no sourced workspace)."""
    env = dict(os.environ, AMENT_PREFIX_PATH=str(VENV), CMAKE_PREFIX_PATH=str(VENV))
    for name in ("PYTHONPATH", "_ROS_WHEELS_BOOTSTRAP_COMPLETE", "COLCON_PREFIX_PATH"):
        env.pop(name, None)
    return env


@pytest.fixture(scope="module")
def workspace(tmp_path_factory) -> Path:
    """A colcon workspace holding the repository, built and installed."""
    ws = tmp_path_factory.mktemp("colcon")
    (ws / "src").mkdir()
    (ws / "src" / "human_limits_ros").symlink_to(REPOSITORY, target_is_directory=True)
    command = [console_script("colcon"), "--log-base", str(ws / "log"), "build", "--base-paths", str(ws / "src"),
               "--build-base", str(ws / "build"), "--install-base", str(ws / "install"), "--event-handlers",
               "console_cohesion+", "--cmake-args", f"-DPython3_EXECUTABLE={sys.executable}",
               "-DBUILD_TESTING=OFF"]  # fmt: skip
    done = subprocess.run(command, cwd=ws, env=underlay_environment(), capture_output=True, text=True, timeout=550)
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-4000:]
    return ws


def sourced_environment(ws: Path) -> dict[str, str]:
    """The environment after sourcing the workspace's install/setup.bash on top of the venv underlay."""
    done = subprocess.run(["bash", "-c", f"source {ws / 'install' / 'setup.bash'} && env -0"],
                          env=underlay_environment(), capture_output=True, text=True, check=True)  # fmt: skip
    return dict(line.split("=", 1) for line in done.stdout.split("\0") if "=" in line)



def test_the_install_holds_the_package(workspace):
    prefix = workspace / "install" / "human_limits_ros"
    assert (prefix / "lib" / "human_limits_ros" / "human_limits_node").is_file()  # where ros2 run looks
    for name in ("package.xml", "config/human_limits.yaml", "launch/human_limits.launch.py"):
        assert (prefix / "share" / "human_limits_ros" / name).is_file(), name
    python = next((prefix / "lib").glob("python3*/site-packages/human_limits_ros"))
    assert (python / "srv" / "_check_pose.py").is_file() and (python / "node.py").is_file()
    assert (python / "networks" / "left_arm.npz").is_file()


def test_the_installed_node_starts_compiles_nothing_and_answers(workspace, ros, domain):
    """The first start after the install: the kernels were compiled at install time (CMakeLists.txt)."""
    environment = sourced_environment(workspace)
    assert environment["AMENT_PREFIX_PATH"].split(os.pathsep)[-1] == str(VENV)
    executable = workspace / "install" / "human_limits_ros" / "lib" / "human_limits_ros" / "human_limits_node"
    process = NodeProcess(domain, namespace="/colcon", executable=str(executable),
                          environment=environment | {"NUMBA_DEBUG_CACHE": "1"},
                          params_file=workspace / "install/human_limits_ros/share/human_limits_ros/config/"
                          "human_limits.yaml")  # fmt: skip
    client = LimitsClient("/colcon/human_limits", client_name="test_colcon_client")
    try:
        answer, _ = first_answer(process, client)
        assert answer.success, answer.message
        assert process.compiled_kernels() == [], "compiled at start; after editing the sources: make setup"
        loaded = [line for line in process.lines if "[cache] data loaded from" in line]
        assert loaded and all(str(workspace / "install") in line for line in loaded), loaded[:3]
    finally:
        client.close()
        assert process.stop() == 0, process.output()
