"""The core stays free of middleware: only node.py / __main__.py import zenoh, only the
recorder imports rerun, and dependencies point one way (DESIGN.md section 2)."""

import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ["swarm_protocol", "world_server", "robot_agent", "observer", "experiments"]
SHELLS = {"node", "__main__", "launch", "bench_swarm"}


def _core_modules() -> list[str]:
    mods = []
    for pkg in PACKAGES:
        mods.append(pkg)
        for info in pkgutil.walk_packages([str(ROOT / pkg)], prefix=f"{pkg}."):
            if info.name.rsplit(".", 1)[-1] not in SHELLS:
                mods.append(info.name)
    return mods


BLOCKER = """
import importlib.abc, sys
class Block(importlib.abc.MetaPathFinder):
    def __init__(self, names): self.names = names
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in self.names:
            raise ImportError(f'{name} is blocked in core modules')
        return None
"""


@pytest.mark.parametrize("module", _core_modules())
def test_core_module_imports_without_zenoh(module):
    blocked = ["zenoh"] if module == "observer.recorder" else ["zenoh", "rerun"]
    code = BLOCKER + f"sys.meta_path.insert(0, Block({blocked!r}))\nimport {module}\n"
    proc = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0, proc.stderr[-2000:]


def test_dependencies_point_one_way():
    allowed = {
        "swarm_protocol": set(),
        "world_server": {"swarm_protocol"},
        "robot_agent": {"swarm_protocol"},
        "observer": {"swarm_protocol", "world_server"},  # the arena's cell grid
    }
    for pkg, ok in allowed.items():
        for path in (ROOT / pkg).rglob("*.py"):
            text = path.read_text()
            for other in set(PACKAGES) - ok - {pkg}:
                assert f"from {other}" not in text and f"import {other}" not in text, (
                    f"{path.relative_to(ROOT)} imports {other}"
                )
