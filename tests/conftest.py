"""Shared test helpers."""

from __future__ import annotations

import json
import signal
import sys
from pathlib import Path

import pytest

from dacoop.sim.arena import Arena

# A shell without job control starts a command run in the background (`pytest ... &`) with
# SIGINT ignored, and the commands the tests start would inherit that: the Ctrl-C tests
# would then test nothing but the shell. Give the suite Python's own Ctrl-C back.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


@pytest.fixture(autouse=True)
def _subnormal_floats_back():
    """`train()` flushes subnormal floats to zero for speed, a setting of the whole process;
    Hypothesis refuses to draw floats after it, so each test leaves it as it found it."""
    yield
    if "torch" in sys.modules:
        sys.modules["torch"].set_flush_denormal(False)


def make_arena(obstacles=(), size=(3.6, 5.0), pursuer_region=((0.2, 3.4), (0.2, 0.8)),
               evader_region=((0.2, 3.4), (4.2, 4.8)), default_pursuers=3, name="test") -> Arena:
    """An arena built in code (non-square by default, so x/y swaps show)."""
    return Arena.model_validate({
        "name": name,
        "size_m": list(size),
        "obstacles": list(obstacles),
        "spawn": {
            "pursuers": {"x_m": list(pursuer_region[0]), "y_m": list(pursuer_region[1]), "row_spacing_m": 0.4},
            "evader": {"x_m": list(evader_region[0]), "y_m": list(evader_region[1])},
        },
        "default_pursuers": default_pursuers,
    })


@pytest.fixture
def empty_arena() -> Arena:
    return make_arena()


DATA = Path(__file__).resolve().parent / "data"


def reference_cases(name: str) -> list[dict]:
    """The cases of tests/data/NAME (a copy of shared/reference/vectors, which ship with the tests)."""
    return json.loads((DATA / name).read_text())["cases"]


def served_url(process) -> tuple[str, list[str]]:
    """The address a `dacoop view` process prints, and the lines it printed until then."""
    lines = []
    while not any("open http://" in line for line in lines):
        line = process.stdout.readline()
        assert line, "the viewer exited: " + "".join(lines)
        lines.append(line)
    return lines[-1].split("open ")[1].split()[0], lines

