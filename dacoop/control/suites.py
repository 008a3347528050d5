"""Suites: lists of (arena, team size) cases that `dacoop eval --suite FILE` plays as one table.

A suite is a small JSON file::

    {"name": "paper", "episodes": 1000, "seed": 1000,
     "cases": [{"arena": "training", "pursuers": 3}, {"generated": 200000, "pursuers": 3}]}

A case names a shipped arena or an arena file (relative to the suite's folder), or a generated
arena by its seed (``dacoop.sim.generate``; "family" optional). Every case is loaded and checked
before any episode is played, and a bad one is refused with the suite file and the case named.
``suites/paper.json`` (arenas (a) and (b), teams of 3 to 6) and ``suites/generated.json`` (the
generator's twenty test arenas) ship.
"""

from __future__ import annotations

import json
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from dacoop.control.controllers import ControllerSpec
from dacoop.control.evaluate import EnvSpec, EvalResult, evaluate, wilson_interval
from dacoop.files import UserFileError, read_user_text
from dacoop.sim.arena import Arena, ArenaError, load_arena, validation_problems
from dacoop.sim.generate import FAMILIES, generate_arena


class _Data(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Case(_Data):
    arena: str | None = Field(None, description="a shipped arena's name or an arena file")
    generated: int | None = Field(None, ge=0, description="the seed of a generated arena")
    family: str | None = Field(None, description="the generated arena's family (default: drawn from the seed)")
    pursuers: int = Field(3, ge=1, le=20)

    @model_validator(mode="after")
    def _one_arena(self) -> Case:
        if (self.arena is None) == (self.generated is None):
            raise ValueError("give either arena or generated")
        if self.family is not None and (self.generated is None or self.family not in FAMILIES):
            raise ValueError(f"family goes with generated, one of {', '.join(FAMILIES)}")
        return self


class Suite(_Data):
    name: str
    description: str = ""
    episodes: int = Field(1000, ge=1)
    seed: int = Field(1000, ge=0)
    cases: tuple[Case, ...] = Field(min_length=1)


class SuiteError(ValueError):
    """A suite file that cannot be played, with its file and field named."""


def load_suite(path: str | Path) -> tuple[Suite, list[Arena]]:
    """The suite in a file and each case's arena, all checked before anything is played."""
    path = Path(path)
    try:
        suite = Suite.model_validate(json.loads(read_user_text(path)))
    except UserFileError as error:
        raise SuiteError(str(error)) from None
    except json.JSONDecodeError as error:
        raise SuiteError(f"{path}: invalid JSON: {error.msg} at line {error.lineno} column {error.colno}") from None
    except ValidationError as error:
        raise SuiteError("\n".join(f"{path}: {field}: {reason}" for field, reason in validation_problems(error))) from None
    arenas = []
    for i, case in enumerate(suite.cases):
        try:
            if case.generated is not None:
                arena = generate_arena(case.generated, case.family)
            else:
                relative = path.parent / case.arena
                arena = load_arena(str(relative) if relative.suffix == ".json" and relative.exists() else case.arena)
            arena.check_pursuers(case.pursuers)
        except (ArenaError, ValueError, RuntimeError) as error:
            raise SuiteError(f"{path}: cases[{i}]: {error}") from None
        arenas.append(arena)
    return suite, arenas


def play_suite(path: str | Path, controller: ControllerSpec, workers: int = 1, episodes: int | None = None,
               seed: int | None = None, progress: bool = False) -> tuple[Suite, list[EvalResult]]:
    """Every case of the suite (its episodes and seed, unless given), in order."""
    suite, arenas = load_suite(path)
    results = []
    for case, arena in zip(suite.cases, arenas):
        env = EnvSpec(arena=arena, n_pursuers=case.pursuers, action_space=controller.action_space(),
                      observation=controller.observation())
        results.append(evaluate(env, controller, episodes or suite.episodes, seed=suite.seed if seed is None else seed,
                                workers=workers, progress=progress))
    return suite, results


def suite_table(suite: Suite, results: list[EvalResult]) -> str:
    """One line per case (success, collisions, time-outs with 95 % intervals), then the mean success."""

    def cell(result: EvalResult, outcome: str) -> str:
        low, high = wilson_interval(result.count(outcome), len(result.episodes))
        return f"{100 * result.rate(outcome):5.1f} % ({100 * low:.1f}-{100 * high:.1f})"

    lines = [f"{suite.name}: {results[0].controller if results else ''}, {suite.seed} as the seed",
             f"| {'case':<40} | {'success':<21} | {'collisions':<21} | {'time-outs':<21} |",
             f"|{'-' * 42}|{'-' * 23}|{'-' * 23}|{'-' * 23}|"]
    for result in results:
        case = f"{result.arena}, {result.n_pursuers} pursuers"
        lines.append(f"| {case:<40} | {cell(result, 'success'):<21} | {cell(result, 'collision'):<21} | "
                     f"{cell(result, 'timeout'):<21} |")
    mean = sum(result.rate("success") for result in results) / len(results)
    lines.append(f"mean success over the {len(results)} cases: {100 * mean:.1f} %")
    return "\n".join(lines)


def suite_json(suite: Suite, results: list[EvalResult]) -> dict:
    """What `dacoop eval --suite FILE --json OUT` writes: each case's summary and the mean."""
    return {"suite": suite.name, "seed": suite.seed, "cases": [result.summary() for result in results],
            "mean_success": sum(result.rate("success") for result in results) / len(results)}

