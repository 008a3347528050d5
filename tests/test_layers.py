"""The dependency direction: low modules never import high ones, heavy libraries stay at the top."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "dacoop"
# Lower number = lower layer. A module may import only modules of its own layer or below.
LAYERS = {
    "dacoop.params": 0, "dacoop.geometry": 0, "dacoop.files": 0,
    "dacoop.arena": 1,
    "dacoop.forces": 2, "dacoop.evader": 2, "dacoop.obstacle_points": 2, "dacoop.physics": 2, "dacoop.observation": 2, "dacoop.rewards": 2,
    "dacoop.shield": 2, "dacoop.endgame": 2,
    "dacoop.env": 3,
    "dacoop.arguments": 4, "dacoop.controllers": 4, "dacoop.evaluate": 4, "dacoop.pettingzoo_env": 4,
    "dacoop.replay": 4, "dacoop.policy": 4, "dacoop.learner": 4,
    "dacoop.train": 5, "dacoop.report": 5, "dacoop.viewer": 5, "dacoop.robots": 5,
    "dacoop.cli": 6,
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
    code = ("import sys, dacoop.env, dacoop.controllers; bad = {'torch', 'viser', 'cv2', 'serial'} & set(sys.modules); "
            "print(sorted(bad))")
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip() == "[]"
    code = "import sys, dacoop.policy; print('pymunk' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip() == "False"
