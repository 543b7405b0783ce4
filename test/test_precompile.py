"""precompile's removal of stale numba caches, with real numba kernels in a package of their own."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from human_limits_ros.limbs import LIMBS
from human_limits_ros.precompile import remove_stale_caches

CALLEE = "from numba import njit\n\n\n@njit(cache=True)\ndef value():\n    return {}\n"
CALLER = (
    "from numba import njit\n\nfrom .callee import value\n\n\n@njit(cache=True)\ndef twice():\n    return 2 * value()\n"
)


def write_package(root: Path, callee_value: int) -> Path:
    package = root / "kernels"
    package.mkdir(exist_ok=True)
    (package / "__init__.py").write_text("")
    (package / "callee.py").write_text(CALLEE.format(callee_value))
    (package / "caller.py").write_text(CALLER)
    return package


def caller_result(root: Path) -> int:
    """twice() in a fresh interpreter, loading the caches as a later process would."""
    code = "from kernels.caller import twice; print(twice())"
    environment = {name: value for name, value in os.environ.items() if name != "NUMBA_CACHE_DIR"}  # beside the source
    run = subprocess.run([sys.executable, "-c", code], cwd=root, env=environment, capture_output=True, text=True,
                         check=True)  # fmt: skip
    return int(run.stdout)


def test_a_callee_edited_in_another_file_reaches_its_caller_once_the_stale_caches_are_removed(tmp_path):
    package = write_package(tmp_path, 1)
    assert caller_result(tmp_path) == 2
    (package / "callee.py").write_text(CALLEE.format(5))
    later = max(path.stat().st_mtime for path in package.rglob("__pycache__/*.nbi")) + 10
    os.utime(package / "callee.py", (later, later))
    # numba's own check: the caller's cache is keyed on caller.py alone, so it keeps the old callee.
    assert caller_result(tmp_path) == 2
    assert remove_stale_caches(package) > 0
    assert caller_result(tmp_path) == 10


def test_caches_newer_than_every_source_are_kept(tmp_path):
    package = write_package(tmp_path, 3)
    assert caller_result(tmp_path) == 6
    caches = sorted(path.name for path in package.rglob("__pycache__/*.nb[ic]"))
    assert caches  # both kernels cached
    earlier = min(path.stat().st_mtime for path in package.rglob("__pycache__/*.nbi")) - 10
    for source in package.glob("*.py"):
        os.utime(source, (earlier, earlier))
    assert remove_stale_caches(package) == 0
    assert sorted(path.name for path in package.rglob("__pycache__/*.nb[ic]")) == caches


def test_a_package_without_caches_has_nothing_to_remove(tmp_path):
    package = write_package(tmp_path, 1)
    assert remove_stale_caches(package) == 0


UNCALLED_KERNELS = """
from numba.core.registry import CPUDispatcher
from human_limits_ros import sim_step
from human_limits_ros.model import load_limb_model
from human_limits_ros.sim import press_into_limits
press_into_limits(load_limb_model(LIMB))
kernels = {name: kernel for name, kernel in vars(sim_step).items() if isinstance(kernel, CPUDispatcher)
           and kernel.py_func.__module__ == sim_step.__name__ and not name.startswith("_")}
assert {"plan_step", "plan_box_step", "solve_step", "relinearise_step", "end_step"} <= set(kernels), kernels
print(sorted(name for name, kernel in kernels.items() if not kernel.signatures))
"""


@pytest.mark.parametrize("limb", list(LIMBS))
def test_pressing_a_limb_into_its_limits_calls_every_kernel_of_the_simulators_step(limb):
    """What precompile and the simulation loop's start run (``sim.press_into_limits``): a kernel it never calls
    compiles or loads at its first use in the node, a stall of its real-time ticks. In a fresh interpreter, so
    that no earlier test has called the kernels; every limb, since the simulation process may step any one."""
    code = UNCALLED_KERNELS.replace("LIMB", repr(limb))
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "[]"
