"""Lab description files: the arena, cameras, reference tags, robots and safety limits of a lab.

A lab file is JSON, validated as strictly as arena files (`dacoop.sim.arena`): unknown keys,
wrong types and inconsistent values are errors, and loading raises only `LabError`, one
line per problem, `file: field.path[i]: reason`. The arena it names is loaded with
`dacoop.sim.arena.load_arena` (a shipped name such as "training", or a path relative to the
lab file). docs/robots.md describes every field; labs/example-lab.json (two real cameras,
three pursuers and a real evader) and labs/simulated-lab.json (synthetic cameras, a
simulated evader; what `dacoop robots --simulate` runs by default) ship with dacoop.

    >>> lab = load_lab("simulated-lab")
    >>> lab.arena_model.name, [r.name for r in lab.pursuers()], lab.evader_robot()
    ('training', ['p0', 'p1', 'p2'], None)

Heavy dependencies stay out: the conversions to tracking objects (`RobotSpec.robot_tag`,
`CameraSpec.camera_model`, ...) import OpenCV only when called.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, PrivateAttr, ValidationError, model_validator

from dacoop.files import UserFileError, read_user_file
from dacoop.sim.arena import (
    MAX_COORDINATE_M,
    Arena,
    ArenaError,
    GeometryProblems,
    ShippedFiles,
    load_arena,
    validation_problems,
)
from dacoop.sim.params import ROBOT_RADIUS_M

if TYPE_CHECKING:
    from dacoop.robots.tracking import CameraModel, ReferenceTag, RobotTag

TAG_IDS = 587
"""AprilTag 36h11 has ids 0..586 (dacoop.robots.tags.TAG_COUNT; not imported, it needs cv2)."""
MAX_ROBOT_ID = 254
"""Protocol robot ids are 0..254; 255 addresses every robot (docs/protocol.md)."""
DISTORTION_SIZES = (4, 5, 8, 12, 14)
SYNTHETIC = "synthetic"
SQUARE_TOLERANCE = 0.05
"""Reference tag sides may differ by this fraction (a typo in a corner is usually far more)."""

_SOURCE_LABS = Path(__file__).resolve().parent.parent.parent / "labs"

Metres = Annotated[float, Field(allow_inf_nan=False, ge=-MAX_COORDINATE_M, le=MAX_COORDINATE_M)]
Point2 = Annotated[tuple[Metres, Metres], Field(description="[x, y] in metres")]
Point3 = Annotated[tuple[Metres, Metres, Metres], Field(description="[x, y, z] in metres")]
Positive = Annotated[float, Field(allow_inf_nan=False, gt=0.0)]
Finite = Annotated[float, Field(allow_inf_nan=False)]
TagId = Annotated[int, Field(ge=0, lt=TAG_IDS, description="AprilTag 36h11 id, 0..586")]
Name = Annotated[str, Field(min_length=1)]


class LabError(ArenaError):
    """A lab file that cannot be used; `problems` holds (field path, reason) pairs, as ArenaError."""


class _Data(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def _distortion(coefficients: tuple[float, ...]) -> tuple[float, ...]:
    if len(coefficients) not in DISTORTION_SIZES:
        raise ValueError(f"need 4, 5, 8, 12 or 14 OpenCV distortion coefficients, got {len(coefficients)}")
    return coefficients


def _camera_matrix(K: tuple[tuple[float, float, float], ...]) -> tuple[tuple[float, float, float], ...]:
    (fx, _, _), (zero, fy, _), last = K
    if zero != 0.0 or tuple(last) != (0.0, 0.0, 1.0):
        raise ValueError("must have the form [[fx, s, cx], [0, fy, cy], [0, 0, 1]]")
    if not (fx > 0.0 and fy > 0.0):
        raise ValueError(f"focal lengths fx, fy must be positive, got {fx:g}, {fy:g}")
    return K


class Intrinsics(_Data):
    """A camera's calibration: what `dacoop calibrate` writes (Calibration.to_dict())."""

    K: Annotated[tuple[tuple[Finite, Finite, Finite], tuple[Finite, Finite, Finite], tuple[Finite, Finite, Finite]],
                 AfterValidator(_camera_matrix),
                 Field(description="camera matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] in pixels")]
    dist: Annotated[tuple[Finite, ...], AfterValidator(_distortion),
                    Field(description="OpenCV distortion (k1, k2, p1, p2[, k3, ...])")]
    width: int = Field(gt=0, description="image width in pixels the calibration is for")
    height: int = Field(gt=0)
    rms_px: float | None = Field(None, ge=0.0, description="reprojection RMS of the calibration")
    views_used: int | None = Field(None, ge=0)

    @model_validator(mode="after")
    def _check_principal_point(self) -> Intrinsics:
        cx, cy = self.K[0][2], self.K[1][2]
        if not (0.0 < cx < self.width and 0.0 < cy < self.height):
            raise ValueError(f"the principal point ({cx:g}, {cy:g}) of K must lie inside the "
                             f"{self.width}x{self.height} image")
        return self


class SyntheticView(_Data):
    """Where a synthetic camera looks from, and how its sensor degrades frames."""

    eye_m: Point3
    target_m: Point3
    image_up: Point3 = Field((-1.0, 0.0, 0.0), description="world direction that is up in the image")
    blur_sigma_px: float = Field(0.6, ge=0.0, le=10.0)
    noise_sigma: float = Field(2.0, ge=0.0, le=50.0, description="sensor noise in grey levels")


def _check_source(source: Any) -> int | str:
    if isinstance(source, int) and not isinstance(source, bool) and source >= 0:
        return source
    if isinstance(source, str) and source:
        return source
    raise ValueError(f"need a device index (integer >= 0), a video file or recording, a stream URL "
                     f"or \"{SYNTHETIC}\", got {source!r}")


class CameraSpec(_Data):
    """One camera: where its frames come from and its calibration."""

    name: Name
    source: Annotated[Any, AfterValidator(_check_source)] = Field(
        description='OpenCV device index, video file or recording, stream URL, or "synthetic"')
    intrinsics: Intrinsics | None = Field(None, description="null until `dacoop calibrate` fills it in")
    latency_s: float = Field(0.0, ge=0.0, le=1.0, description="capture-to-delivery delay of the camera")
    synthetic: SyntheticView | None = Field(None, description='the true pose of a "synthetic" camera')

    @model_validator(mode="after")
    def _check_synthetic(self) -> CameraSpec:
        if self.source == SYNTHETIC and self.synthetic is None:
            raise ValueError(f'source "{SYNTHETIC}" needs the key "synthetic" (eye_m, target_m)')
        if self.source != SYNTHETIC and self.synthetic is not None:
            raise ValueError(f'the key "synthetic" is only for source "{SYNTHETIC}", got source {self.source!r}')
        return self

    def camera_model(self) -> CameraModel:
        from dacoop.robots.tracking import CameraModel

        if self.intrinsics is None:
            raise ValueError(f"camera {self.name!r} has no intrinsics: run `dacoop calibrate`")
        i = self.intrinsics
        return CameraModel(i.K, i.dist, i.width, i.height)


def _signed_area(xy: list[tuple[float, float]]) -> float:
    return 0.5 * sum(ax * by - bx * ay for (ax, ay), (bx, by) in zip(xy, xy[1:] + xy[:1]))


def _square(corners: tuple[tuple[float, float, float], ...]) -> tuple[tuple[float, float, float], ...]:
    sides = [math.dist(corners[k], corners[(k + 1) % 4]) for k in range(4)]
    if min(sides) <= 0.0 or max(sides) > (1.0 + SQUARE_TOLERANCE) * min(sides):
        raise ValueError("not a square: sides " + ", ".join(f"{s:.4g}" for s in sides) + " m")
    flat = max(p[2] for p in corners) - min(p[2] for p in corners) < 1e-6
    if flat and _signed_area([p[:2] for p in corners]) > 0.0:
        raise ValueError("counter-clockwise seen from above: give the printed top-left, top-right, "
                         "bottom-right, bottom-left corners of the face-up tag")
    return corners


class ReferenceTagSpec(_Data):
    """A tag fixed in the arena: its world corners in the pinned order (printed top-left,
    top-right, bottom-right, bottom-left; clockwise seen from above for a tag on the floor)."""

    tag_id: TagId
    corners_m: Annotated[tuple[Point3, Point3, Point3, Point3], AfterValidator(_square)]

    def reference_tag(self) -> ReferenceTag:
        from dacoop.robots.tracking import ReferenceTag

        return ReferenceTag(self.tag_id, self.corners_m)


class RobotSpec(_Data):
    """A robot: its tag, its role, and where its serial link is."""

    name: Name
    robot_id: int = Field(ge=0, le=MAX_ROBOT_ID, description="protocol id (docs/protocol.md)")
    tag_id: TagId
    tag_size_m: float = Field(gt=0.0, le=1.0, description="side of the tag's black square")
    height_m: float = Field(ge=0.0, le=2.0, description="height of the tag above the floor")
    role: Literal["pursuer", "evader"]
    port: Name = Field(description="serial port or pyserial URL; robots on one radio share it")
    heading_offset_deg: float = Field(0.0, ge=-360.0, le=360.0, allow_inf_nan=False,
                                      description="robot heading minus the direction of the tag's printed top")

    def robot_tag(self) -> RobotTag:
        from dacoop.robots.tracking import RobotTag

        return RobotTag(self.robot_id, self.tag_id, self.tag_size_m, self.height_m,
                        math.radians(self.heading_offset_deg))


class SimulatedEvader(_Data):
    """The evader as a simulated robot, moved by the evader policy (no evader robot in the lab)."""

    start_m: Point2 | None = Field(None, description="start position; null: the arena's spawn rule")


class Safety(_Data):
    """Safety limits of the real-time loop."""

    tag_lost_s: float = Field(0.5, gt=0.0, le=5.0, description="a robot unseen this long is stopped")
    safe_margin_m: float = Field(0.05, ge=0.0, le=1.0,
                                 description="a robot whose centre comes this close to the arena's edge is stopped")
    max_speed_mps: float = Field(0.4, gt=0.0, le=2.0, description="commanded speeds are capped at this")
    contact_margin_m: float = Field(0.0, ge=0.0, le=0.1,
                                    description="centre distance beyond the radius that counts as touching")
    shield_margin_m: float = Field(
        0.04, ge=0.0, le=0.2,
        description="clearance the safety shield keeps a robot's next step from walls, obstacles and other robots: "
                    "the simulator's 0.01 m plus tracking lag and the way a turning robot runs on")
    startup_timeout_s: float = Field(10.0, gt=0.0, le=120.0,
                                     description="how long to wait for every robot to be seen and linked")


RobotStart = Annotated[tuple[Metres, Metres, Annotated[float, Field(ge=-360.0, le=360.0)]],
                       Field(description="[x, y, heading_deg]")]


class SimulatedStarts(_Data):
    """Only for `dacoop robots --simulate`: where the fake robots start."""

    robot_starts: dict[str, RobotStart] = Field(
        default_factory=dict, description="robot name -> [x, y, heading_deg]; others by the spawn rule")


class Lab(_Data):
    """A lab: arena, cameras, reference tags, robots, safety limits."""

    schema_path: str | None = Field(None, alias="$schema", exclude=True, description="for editors; ignored")
    name: Name
    description: str = ""
    arena: Name = Field(description="shipped arena name, or an arena file relative to the lab file")
    loop_hz: float = Field(15.0, ge=1.0, le=60.0, description="control loop rate")
    time_limit_s: float = Field(100.0, gt=0.0, le=3600.0, description="an episode ends in a timeout after this")
    cameras: tuple[CameraSpec, ...] = Field(min_length=1)
    reference_tags: tuple[ReferenceTagSpec, ...] = Field(min_length=2,
                                                         description="at least two, to solve camera poses")
    robots: tuple[RobotSpec, ...] = Field(min_length=1)
    simulated_evader: SimulatedEvader | None = Field(None, description="when no robot has role evader")
    safety: Safety = Safety()
    simulation: SimulatedStarts = SimulatedStarts()

    _arena: Arena | None = PrivateAttr(None)
    _path: Path | None = PrivateAttr(None)

    @model_validator(mode="after")
    def _check_consistency(self) -> Lab:
        problems = _consistency_problems(self)
        if problems:
            raise GeometryProblems(problems)
        return self

    # -- derived -------------------------------------------------------------------------------

    @property
    def arena_model(self) -> Arena:
        """The loaded arena (load_lab loads it)."""
        if self._arena is None:
            raise ValueError(f"lab {self.name!r}: its arena is not loaded (use load_lab)")
        return self._arena

    @property
    def path(self) -> Path | None:
        """The file the lab was loaded from, if any."""
        return self._path

    def pursuers(self) -> list[RobotSpec]:
        """The pursuer robots, in file order: environment agents 0..N-1."""
        return [r for r in self.robots if r.role == "pursuer"]

    def evader_robot(self) -> RobotSpec | None:
        """The evader robot, None when the evader is simulated."""
        return next((r for r in self.robots if r.role == "evader"), None)

    def agents(self) -> list[RobotSpec]:
        """The real robots in agent order: pursuers, then the evader robot if there is one."""
        evader = self.evader_robot()
        return self.pursuers() + ([evader] if evader else [])


def _duplicates(values: list, paths: list[str], what: str) -> list[tuple[str, str]]:
    first: dict = {}
    problems = []
    for value, path in zip(values, paths):
        if value in first:
            problems.append((path, f"{what} {value!r} is already used by {first[value]}"))
        else:
            first[value] = path
    return problems


def _consistency_problems(lab: Lab) -> list[tuple[str, str]]:
    """Cross-field checks that need no arena: unique names and ids, one evader at most."""
    problems = _duplicates([c.name for c in lab.cameras], [f"cameras[{i}].name" for i in range(len(lab.cameras))],
                           "camera name")
    robots = lab.robots
    problems += _duplicates([r.name for r in robots], [f"robots[{i}].name" for i in range(len(robots))], "name")
    problems += _duplicates([r.robot_id for r in robots], [f"robots[{i}].robot_id" for i in range(len(robots))],
                            "robot id")
    problems += _duplicates([t.tag_id for t in lab.reference_tags] + [r.tag_id for r in robots],
                            [f"reference_tags[{i}].tag_id" for i in range(len(lab.reference_tags))]
                            + [f"robots[{i}].tag_id" for i in range(len(robots))], "tag id")
    evaders = [i for i, r in enumerate(robots) if r.role == "evader"]
    if not any(r.role == "pursuer" for r in robots):
        problems.append(("robots", "need at least one robot with role pursuer"))
    for i in evaders[1:]:
        problems.append((f"robots[{i}].role", f"only one evader, robots[{evaders[0]}] is one already"))
    if evaders and lab.simulated_evader is not None:
        problems.append(("simulated_evader", f"the evader is a robot (robots[{evaders[0]}]); remove this key"))
    names = {r.name for r in robots}
    for name in lab.simulation.robot_starts:
        if name not in names:
            problems.append((f"simulation.robot_starts.{name}",
                             f"no robot of that name; robots: {', '.join(sorted(names))}"))
    return problems


def _arena_problems(lab: Lab, arena: Arena) -> list[tuple[str, str]]:
    """Checks against the arena: team size, start positions inside the walls."""
    problems = []
    n = len(lab.pursuers())
    if n > arena.max_pursuers():
        problems.append(("robots", f"{n} pursuers, arena {arena.name!r} fits at most {arena.max_pursuers()}"))
    width, height = arena.size_m
    r = ROBOT_RADIUS_M

    def outside(x: float, y: float) -> bool:
        return not (r <= x <= width - r and r <= y <= height - r)

    starts = [(f"simulation.robot_starts.{name}", xyh[:2]) for name, xyh in lab.simulation.robot_starts.items()]
    if lab.simulated_evader is not None and lab.simulated_evader.start_m is not None:
        starts.append(("simulated_evader.start_m", lab.simulated_evader.start_m))
    for path, (x, y) in starts:
        if outside(x, y):
            problems.append((path, f"({x:g}, {y:g}) is not inside arena {arena.name!r}: a robot centre needs "
                                   f"x within {r:g}-{width - r:g}, y within {r:g}-{height - r:g}"))
    return problems


# --- loading -----------------------------------------------------------------------------------

def parse_lab(text: str | bytes, source: str = "<string>", base_dir: str | os.PathLike | None = None) -> Lab:
    """A Lab from JSON text, its arena loaded (paths relative to base_dir); raises LabError."""
    try:
        lab = Lab.model_validate_json(text, strict=True)
    except ValidationError as error:
        raise LabError(source, validation_problems(error)) from None
    arena_ref = lab.arena
    if "/" in arena_ref or os.sep in arena_ref or Path(arena_ref).suffix:
        arena_ref = str(Path(base_dir or ".") / arena_ref)
    try:
        arena = load_arena(arena_ref)
    except ArenaError as error:
        raise LabError(source, [("arena", f"{error.source}: {path}: {reason}" if path else f"{error.source}: {reason}")
                                for path, reason in error.problems]) from None
    problems = _arena_problems(lab, arena)
    if problems:
        raise LabError(source, problems)
    lab._arena = arena
    return lab


LABS = ShippedFiles("dacoop.labs", _SOURCE_LABS, "lab")


def shipped_labs() -> list[str]:
    """Names of the lab files shipped in labs/."""
    return LABS.names()


def lab_file(source: str | os.PathLike) -> Path:
    """The path of a lab: a shipped name ("simulated-lab") or a file path, as load_arena resolves arenas."""
    try:
        return LABS.file(source)
    except ArenaError as error:
        raise LabError(error.source, error.problems) from None


def load_lab(source: str | os.PathLike) -> Lab:
    """A lab by shipped name or path, validated, with its arena loaded; raises LabError."""
    path = lab_file(source)
    try:
        data = read_user_file(path)
    except UserFileError as error:
        raise LabError(str(path), [("", error.reason)]) from None
    lab = parse_lab(data, str(path), path.parent)
    lab._path = path
    return lab
