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
    # the model's kernels (a benchmark's, imported by an earlier test, are not the command's)
    ours = [f for f in registered() if f.python.__module__.split(".")[0] in PACKAGES]
    assert len(ours) == count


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


def _printed_ints(code: str, env: dict, cwd: Path) -> list[int]:
    """The integers `code` prints, run in a process of its own."""
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, cwd=cwd, capture_output=True, text=True,
        timeout=600, check=True,
    )  # fmt: skip
    return [int(x) for x in out.stdout.split()]


@pytest.mark.processes
def test_compiling_once_leaves_nothing_for_a_later_process_to_compile(tmp_path):
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache")}

    def compiles() -> list[int]:
        return _printed_ints(COUNT, env, ROOT)

    first, kernels = compiles()  # an empty cache: everything is compiled
    assert kernels == _defined()[1] and first >= kernels
    cmd = [sys.executable, "-m", "experiments", "compile"]
    done = subprocess.run(cmd, env=env, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0 and f"{kernels} kernels ready" in done.stderr
    assert compiles() == [0, kernels]  # the cache filled: nothing left to compile


HIDDEN = (
    "import sys\n"
    "from robot_agent.turn import _turn\n"
    "_turn()\n"  # an agent's kernels, the one that calls four others among them
    "loaded = [m in sys.modules for m in ('scipy', 'cffi', 'pycparser', 'yaml')]\n"
    "import scipy.linalg\n"  # the process itself may still use scipy, and cffi
    "import cffi\n"
    "print(*loaded, scipy.linalg.norm([3.0, 4.0]), cffi.FFI().sizeof('int'))\n"
)


@pytest.mark.processes
def test_a_process_that_loads_kernels_loads_no_scipy_cffi_or_yaml_until_it_asks_for_them():
    out = subprocess.run(
        [sys.executable, "-c", HIDDEN], cwd=ROOT, capture_output=True, text=True, timeout=600,
        check=True,
    )  # fmt: skip
    assert out.stdout.split() == ["False", "False", "False", "False", "5.0", "4"]


LEAF = (
    "import numba\n"
    "from swarm_protocol.compiled import kernel\n\n\n"
    "@kernel('i8(i8)')\n"
    "def h(x):\n"
    "    return x * {}\n\n\n"
    "plain_h = numba.njit(cache=True)(h.python)\n"
)
CALLEE = (
    "import numba\n"
    "from swarm_protocol.compiled import kernel\n"
    "from stamped import leaf\n"
    "h = None\n\n\n"
    "@kernel('i8(i8)', calls={{'h': leaf.h}})\n"
    "def f(x):\n"
    "    return h(x) + {}\n\n\n"
    "@numba.njit(cache=True)\n"
    "def plain_f(x):\n"
    "    return leaf.plain_h(x) + {}\n"
)
CALLERS = (
    "import numba\n"
    "from swarm_protocol.compiled import kernel\n"
    "from stamped import callee\n"
    "f = None\n\n\n"
    "@kernel('i8(i8)', calls={'f': callee.f})\n"
    "def g(x):\n"
    "    return f(x) * 10\n\n\n"
    "@numba.njit(cache=True)\n"
    "def plain_g(x):\n"
    "    return callee.plain_f(x) * 10\n"
)


@pytest.mark.processes
def test_a_kernel_that_calls_another_is_recompiled_when_a_callees_file_changes(tmp_path):
    """numba's cache checks only the file of the function it caches (the control, `plain_g`,
    keeps the old callee); `kernel(calls=...)` stamps its entry with its callees' files, and
    with their callees' (g calls f, which calls h in a third file)."""
    pkg = tmp_path / "stamped"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "callers.py").write_text(CALLERS)
    callee, leaf = pkg / "callee.py", pkg / "leaf.py"
    env = {
        **os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache"),
        "PYTHONPATH": os.pathsep.join([str(tmp_path), str(ROOT)]),
    }  # fmt: skip
    run = "from stamped import callers\nprint(callers.g()(1), callers.plain_g(1))\n"

    def results() -> list[int]:
        return _printed_ints(run, env, tmp_path)

    def rewrite(path, text: str) -> None:  # the same size: only its modification time tells
        path.write_text(text)
        st = path.stat()
        os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))

    leaf.write_text(LEAF.format(1))
    callee.write_text(CALLEE.format(1, 1))
    assert results() == [20, 20]
    assert results() == [20, 20]  # from the cache
    rewrite(callee, CALLEE.format(2, 2))
    assert results() == [30, 20]  # the kernel sees the change; numba's own cache does not
    rewrite(leaf, LEAF.format(3))  # h(1) = 3: f(1) = 3 + 2
    assert results() == [50, 20]  # the callee's callee's change too


def test_a_direct_call_runs_the_kernels_one_signature_and_refuses_a_dispatcher_of_several():
    import numba
    import numpy as np

    from swarm_protocol.compiled import direct

    def total(x, k):
        s = 0.0
        for v in x:
            s += v * k
        return s

    one = numba.njit("f8(f8[::1], i8)")(total)
    x = np.arange(5.0)
    assert direct(one)(x, 3) == one(x, 3) == 30.0
    several = numba.njit(["f8(f8[::1], i8)", "f8(f4[::1], i8)"])(total)
    with pytest.raises(ValueError):  # which machine code would be ambiguous
        direct(several)
