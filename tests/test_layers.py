"""The dependency direction: low modules never import high ones, heavy libraries stay at the top."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "dacoop"
# Lower number = lower layer: the folders, and the order within dacoop.sim. A module may import
# only modules of its own layer or below.
LAYERS = {
    "dacoop.files": 0, "dacoop.arguments": 0, "dacoop.sim.params": 0, "dacoop.sim.geometry": 0,
    "dacoop.sim.arena": 1,
    "dacoop.sim": 2,  # the laws, the physics, the sampled boundary, lookahead
    "dacoop.sim.env": 3,
    "dacoop.sim.pettingzoo_env": 4,
    "dacoop.control": 5,
    "dacoop.learning": 6, "dacoop.viewer": 6, "dacoop.robots": 6,
    "dacoop.cli": 7,
}


def layer(module: str) -> int:
    for prefix in sorted(LAYERS, key=len, reverse=True):
        if module == prefix or module.startswith(prefix + "."):
            return LAYERS[prefix]
    raise KeyError(module)


def modules():
    for path in PACKAGE.rglob("*.py"):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        if name not in ("dacoop", "dacoop.policies"):
            yield name, path


def imported(path: Path) -> set[str]:
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("dacoop."):
            out.add(node.module)
        elif isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.startswith("dacoop.")}
    return out


@pytest.mark.parametrize("name, path", sorted(modules()))
def test_imports_go_down(name, path):
    upward = [m for m in imported(path) if m != "dacoop.policies" and layer(m) > layer(name)]
    assert not upward, f"{name} (layer {layer(name)}) imports higher modules {upward}"


def test_environment_and_policy_load_without_heavy_libraries():
    code = ("import sys, dacoop.sim.env, dacoop.control.controllers; bad = {'torch', 'viser', 'cv2', 'serial'} & set(sys.modules); "
            "print(sorted(bad))")
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip() == "[]"
    code = "import sys, dacoop.control.policy; print('pymunk' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip() == "False"


def test_no_import_circle():
    """Imports anywhere in a module (at the top or inside a function) form no circle."""
    graph = {name: {m for m in imported(path) if m in dict(modules())} for name, path in modules()}
    done: set[str] = set()

    def visit(name: str, path: tuple[str, ...]) -> None:
        if name in path:
            raise AssertionError("import circle: " + " -> ".join(path[path.index(name):] + (name,)))
        if name not in done:
            for m in graph[name]:
                visit(m, path + (name,))
            done.add(name)

    for name in graph:
        visit(name, ())

