"""The layers of DESIGN.md section 2: dependencies point one way, the core stays free of
middleware (only the shells import zenoh, only the recorder imports rerun).

The packages, bottom up: ``swarm_protocol`` (the wire contract) <- ``world_server`` and
``robot_agent`` <- ``observer`` (which reads arenas: their walls and cells, and the world's
visit grid, from ``world_server``) <- ``experiments`` (the in-process runs) <- ``analysis``
(the report) and ``operations`` (launcher, secure configs) <- ``benchmarks``. The command
line, ``experiments/__main__.py``, wires every package's commands together.
"""

import ast
import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ALLOWED = {
    "swarm_protocol": set(),
    "world_server": {"swarm_protocol"},
    "robot_agent": {"swarm_protocol"},
    "observer": {"swarm_protocol", "world_server"},
    "experiments": {"swarm_protocol", "world_server", "robot_agent", "observer"},
    "analysis": {"swarm_protocol", "world_server", "robot_agent", "observer", "experiments"},
    "operations": {"swarm_protocol", "world_server", "robot_agent", "observer", "experiments"},
    "benchmarks": {
        "swarm_protocol", "world_server", "robot_agent", "observer", "experiments", "operations",
    },
}  # fmt: skip
PACKAGES = list(ALLOWED)
# the Zenoh shells: each package's node and entry point, the launcher (its status monitor)
# and the benchmarks (they start swarms, and null worlds and agents of their own)
SHELLS = {"node", "__main__", "operations.launch", "benchmarks"}
CLI = "experiments.__main__"


def _modules() -> dict[str, Path]:
    found = {}
    for pkg in PACKAGES:
        found[pkg] = ROOT / pkg / "__init__.py"
        for info in pkgutil.walk_packages([str(ROOT / pkg)], prefix=f"{pkg}."):
            path = ROOT / Path(*info.name.split("."))
            found[info.name] = path / "__init__.py" if info.ispkg else path.with_suffix(".py")
    return found


def _is_shell(module: str) -> bool:
    return bool({module, module.split(".")[0], module.rsplit(".", 1)[-1]} & SHELLS)


def _imports(path: Path) -> set[str]:
    """Every module `path` imports, at the top or inside a function (absolute imports)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module)
            names.update(f"{node.module}.{a.name}" for a in node.names)
    return names


MODULES = _modules()


@pytest.mark.parametrize("module", sorted(MODULES))
def test_imports_follow_the_layers(module):
    pkg = module.split(".")[0]
    imported = _imports(MODULES[module])
    tops = {name.split(".")[0] for name in imported}
    if module != CLI:
        others = (tops & set(PACKAGES)) - {pkg}
        assert others <= ALLOWED[pkg], f"{module} imports {sorted(others - ALLOWED[pkg])}"
    if not _is_shell(module):
        assert "zenoh" not in tops, f"{module} is core and imports zenoh"
        shells = {n for n in imported if n in MODULES and _is_shell(n)}
        assert not shells, f"{module} is core and imports the shell {sorted(shells)}"
    if module != "observer.recorder" and not module.startswith("benchmarks"):
        assert "rerun" not in tops, f"{module} imports rerun: only the recorder may"


def test_the_layer_check_sees_a_wrong_import(tmp_path):
    """Its control: a core module that imports zenoh, or a layer above it, is caught."""
    bad = tmp_path / "bad.py"
    bad.write_text("def f():\n    import zenoh\n    from experiments.runner import run_arena\n")
    assert {"zenoh", "experiments.runner", "experiments.runner.run_arena"} <= _imports(bad)


BLOCKER = """
import importlib.abc, sys
class Block(importlib.abc.MetaPathFinder):
    def __init__(self, names): self.names = names
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in self.names:
            raise ImportError(f'{name} is blocked in core modules')
        return None
"""


@pytest.mark.processes
def test_every_core_module_imports_without_zenoh():
    """Imported for real, in a process of its own, with zenoh (and rerun) blocked."""
    core = sorted(m for m in MODULES if not _is_shell(m))
    plain = [m for m in core if m != "observer.recorder"]
    for blocked, modules in ((["zenoh", "rerun"], plain), (["zenoh"], ["observer.recorder"])):
        code = BLOCKER + f"sys.meta_path.insert(0, Block({blocked!r}))\n"
        code += "".join(f"import {m}\n" for m in modules)
        proc = subprocess.run(
            [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300
        )
        assert proc.returncode == 0, proc.stderr[-2000:]


@pytest.mark.processes
def test_the_observer_and_the_launcher_import_no_physics():
    """They read the world's settings (`world_server.config`), never its physics: pymunk is
    blocked, and the observer's node, the composed config and the launcher import; the
    world itself does not (the block's control)."""
    code = BLOCKER + "sys.meta_path.insert(0, Block(['pymunk']))\n"
    for module, ok in (
        ("observer.node", True), ("experiments.config", True), ("operations.launch", True),
        ("world_server.world", False),
    ):  # fmt: skip
        proc = subprocess.run(
            [sys.executable, "-c", code + f"import {module}\n"],
            cwd=ROOT, capture_output=True, text=True, timeout=300,
        )  # fmt: skip
        assert (proc.returncode == 0) == ok, (module, proc.stderr[-2000:])


@pytest.mark.processes
def test_the_command_line_starts_without_scipy_or_matplotlib():
    """Every `python -m experiments` command (the launcher of every swarm among them) imports
    the report's modules; scipy.stats and matplotlib are imported where a report needs them,
    not at start (they cost ~3 s of a launch)."""
    code = BLOCKER + "sys.meta_path.insert(0, Block(['scipy', 'matplotlib']))\n"
    code += "import experiments.__main__ as cli\ncli.main(['swarm', '--help'])\n"
    proc = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300
    )
    assert "usage: python -m experiments swarm" in proc.stdout, proc.stderr[-2000:]


@pytest.mark.processes
def test_the_observer_and_the_report_work_without_numba():
    """They step no robot: the cells of an evaluation (`coarsen`, every evaluation end) are
    numpy, so neither process loads numba (52 MB, and a stall at the first evaluation)."""
    code = BLOCKER + "sys.meta_path.insert(0, Block(['numba', 'llvmlite']))\n"
    code += (
        "import numpy as np\n"
        "import observer.node, observer.summary\n"
        "from world_server.arena import load_arena\n"
        "from world_server.trace import FINE_CELL_UNITS, coarsen\n"
        "arena = load_arena('medium')\n"
        "fine = arena.grid(FINE_CELL_UNITS)\n"
        "cells = np.arange(0, fine.n_cells, 7, dtype=np.uint16)\n"
        "print(*(len(coarsen(cells, fine, arena.grid(s))) for s in (8.0, 16.0, 20.0)))\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    n8, n16, n20 = (int(x) for x in proc.stdout.split())
    assert n8 > n16 > n20 > 0
