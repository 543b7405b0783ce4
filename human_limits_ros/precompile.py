"""``python -m human_limits_ros.precompile``: compile the numba kernels once, at install or setup time.

numba compiles a kernel on its first call (about 30 s for all of them) and caches the result beside the
kernel's source. Run after an install (CMakeLists.txt) and by scripts/setup.sh, this makes every call
the node makes once: the shipped networks evaluated one pose and a batch at a time, with and without
gradient, projection and IK, and the simulator stepped with and without the learned limit, pressed
against it. First it removes the package's caches if any source is newer than one of them: numba keys a
kernel's cache on its own file alone, so a kernel would keep the old code of a callee edited in another
file. Why and how the cache holds: docs/packaging.md.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from .ik import solve_ik
from .limbs import LIMBS
from .model import load_limb_model
from .projection import project_to_valid
from .sim import press_into_limits

PACKAGE = Path(__file__).resolve().parent


def exercise(limb: str) -> None:
    """Every compiled path of one limb's network and simulator, once."""
    model = load_limb_model(limb)
    spec = model.spec
    poses = spec.sample_box(64, np.random.default_rng(0))
    model.load_kernels()
    project_to_valid(model, poses[:2])
    solve_ik(model, np.array([[0.0, -0.3, -0.2]]), restarts=1, iterations=5)
    press_into_limits(model)


def remove_stale_caches(package: Path = PACKAGE) -> int:
    """Remove every numba cache file (index .nbi, code .nbc) under ``package`` if a source file there is newer
    than the oldest index: a kernel compiled before an edit of a kernel it calls, in another file, would load
    the old code, which numba does not notice. Returns how many files were removed."""
    indexes = list(package.rglob("__pycache__/*.nbi"))
    if not indexes:
        return 0
    newest_source = max(path.stat().st_mtime for path in package.rglob("*.py"))
    if newest_source <= min(path.stat().st_mtime for path in indexes):
        return 0
    stale = [path for pattern in ("*.nbi", "*.nbc") for path in package.rglob(f"__pycache__/{pattern}")]
    for path in stale:
        path.unlink()
    return len(stale)


def main() -> int:
    started = time.perf_counter()
    removed = remove_stale_caches()
    if removed:
        print(f"human_limits_ros: removed {removed} numba cache files older than the sources")
    for limb in LIMBS:
        exercise(limb)
    print(f"human_limits_ros: numba kernels compiled and cached ({time.perf_counter() - started:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
