"""``python -m experiments compile``: it knows every kernel, and it fills the disk cache."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from experiments.kernels import KERNEL_MODULES

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("swarm_protocol", "world_server", "robot_agent", "observer", "experiments")


def _defined() -> tuple[set[str], int]:
    """The modules whose source defines a kernel, and how many kernels they define."""
    defining, count = set(), 0
    for pkg in PACKAGES:
        for path in (ROOT / pkg).rglob("*.py"):
            hits = len(re.findall(r"^@kernel\(", path.read_text(), flags=re.M))
            if hits:
                defining.add(".".join(path.relative_to(ROOT).with_suffix("").parts))
                count += hits
    return defining, count


def test_the_compile_command_knows_every_module_that_defines_a_kernel():
    defining, count = _defined()
    assert defining == set(KERNEL_MODULES)
    from experiments.kernels import compile_all  # noqa: F401 - imports every module
    from swarm_protocol.compiled import registered

    for name in KERNEL_MODULES:
        __import__(name)
    assert len(registered()) == count


COUNT = (
    "from numba.core import event\n"
    "from experiments.kernels import compile_all\n"
    "class Count(event.Listener):\n"
    "    n = 0\n"
    "    def on_start(self, e): Count.n += 1\n"
    "    def on_end(self, e): pass\n"
    "with event.install_listener('numba:compile', Count()):\n"
    "    took = compile_all()\n"
    "print(Count.n, len(took))\n"
)


@pytest.mark.processes
def test_compiling_once_leaves_nothing_for_a_later_process_to_compile(tmp_path):
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache")}

    def compiles() -> list[int]:
        out = subprocess.run(
            [sys.executable, "-c", COUNT], env=env, cwd=ROOT, capture_output=True, text=True,
            timeout=600, check=True,
        )  # fmt: skip
        return [int(x) for x in out.stdout.split()]

    first, kernels = compiles()  # an empty cache: everything is compiled
    assert kernels == _defined()[1] and first >= kernels
    cmd = [sys.executable, "-m", "experiments", "compile"]
    done = subprocess.run(cmd, env=env, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0 and f"{kernels} kernels ready" in done.stderr
    assert compiles() == [0, kernels]  # the cache filled: nothing left to compile


HIDDEN = (
    "import sys\n"
    "from robot_agent.controller import _forward\n"
    "_forward()\n"
    "loaded = 'scipy' in sys.modules\n"
    "import scipy.linalg\n"  # the process itself may still use scipy
    "print(loaded, scipy.linalg.norm([3.0, 4.0]))\n"
)


@pytest.mark.processes
def test_a_process_that_loads_kernels_does_not_load_scipy_until_it_asks_for_it():
    out = subprocess.run(
        [sys.executable, "-c", HIDDEN], cwd=ROOT, capture_output=True, text=True, timeout=600,
        check=True,
    )  # fmt: skip
    assert out.stdout.split() == ["False", "5.0"]
