"""Command lines of the robot bridge: `dacoop robots`, `dacoop tags`, `dacoop calibrate`.

Each `add_*_parser(subparsers)` registers one subcommand on the `dacoop` parser and sets
`run=` to a function(args) -> exit code. `python -m dacoop.robots.cli robots --simulate`
runs them without the top-level CLI.

    dacoop robots --lab labs/my-lab.json [--controller apf] [--view 8080] [--json run.json]
    dacoop robots --simulate [--lab FILE] [--fault lost-tag:3:1] [--duration 20] [--json FILE]
    dacoop robots --simulate --episodes 200 [--seed S] [--json FILE]
    dacoop tags --lab labs/my-lab.json --out tags.pdf
    dacoop calibrate --lab labs/my-lab.json --camera left shots/*.png
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import tempfile
from pathlib import Path

from dacoop import arguments
from dacoop.arguments import add_shared
from dacoop.control.controllers import add_controller_arguments, spec_from_args
from dacoop.files import read_user_text

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
A3_M = (0.297, 0.420)


def _address(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    try:
        return host or "127.0.0.1", arguments.port(port)
    except argparse.ArgumentTypeError as error:
        raise argparse.ArgumentTypeError(f"need [HOST:]PORT, got {text!r}: the port {error}") from None


def add_robots_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("robots", help="run the real-time loop on robots (or on simulated hardware)",
                              description="The 15 Hz loop: camera frames, AprilTag tracking, the controller, "
                                          "heading references on the serial links. See docs/robots.md.")
    p.add_argument("--lab", help="lab file or shipped lab name (with --simulate: default simulated-lab)")
    p.add_argument("--simulate", action="store_true",
                   help="fake robots on pseudo-terminals and synthetic cameras instead of hardware")
    add_controller_arguments(p, None, "default: the shipped DACOOP policy through the shield (what the sim-to-real "
                                      "report recommends), APF where none ships")
    add_shared(p, "--seed", help_seed="it seeds the evader's zigzag and simulated starts")
    p.add_argument("--duration", type=arguments.positive, default=None, metavar="S", help="stop after S seconds")
    p.add_argument("--view", type=_address, default=None, metavar="[HOST:]PORT", help="serve the live viewer")
    add_shared(p, "--json")
    add_shared(p, "--episodes", "--quiet", episodes=None,
               help_episodes="with --simulate: play them on a virtual clock, as fast as the machine goes, "
                             "and report the rates (episode k starts as `dacoop eval`'s episode k)")
    p.add_argument("--fault", action="append", default=[], metavar="KIND[:START[:DURATION[:TARGET]]]",
                   help="with --simulate: inject noise, drop-port, camera-stop or lost-tag (repeatable)")
    p.set_defaults(run=run_robots)
    return p


def add_tags_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("tags", help="write printable AprilTag 36h11 sheets (PDF or PNG)",
                              description="Tags at true scale, in the orientation the detector's corner "
                                          "convention expects; the arrow on each points to its printed top.")
    p.add_argument("ids", nargs="*", type=int, help="tag ids (default with --lab: every tag of the lab)")
    p.add_argument("--lab", help="take the tags and their sizes from this lab file")
    p.add_argument("--size-mm", type=arguments.positive, help="side of the black square in mm (required without --lab)")
    p.add_argument("--out", type=arguments.output_file, required=True, help="output .pdf or .png")
    p.add_argument("--dpi", type=arguments.count, default=300)
    p.set_defaults(run=run_tags)
    return p


def add_calibrate_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("calibrate", help="camera intrinsics from ChArUco board images, into a lab file",
                              description="Calibrate one camera of a lab from 10-20 views of a ChArUco board "
                                          "and write K and the distortion into the lab file.")
    p.add_argument("images", nargs="+", help="image files or directories of images")
    p.add_argument("--lab", required=True, help="lab file to update")
    p.add_argument("--camera", help="camera name (default: the lab's only camera)")
    p.add_argument("--squares", type=arguments.integer_at_least(2), nargs=2, default=(9, 6), metavar=("X", "Y"), help="board squares")
    p.add_argument("--square-mm", type=arguments.positive, default=40.0)
    p.add_argument("--marker-mm", type=arguments.positive, default=30.0)
    p.add_argument("--dictionary", default="DICT_5X5_100", help="ArUco dictionary of the board")
    p.add_argument("--dry-run", action="store_true", help="print the result, leave the file as it is")
    p.set_defaults(run=run_calibrate)
    return p


# --- dacoop robots -----------------------------------------------------------------------------

def _controller_spec(args):
    if args.controller is None and not (args.shield or args.endgame):
        return None  # the loop's default: RECOMMENDED, APF where no policy ships
    return spec_from_args(args, args.controller or "policy")


def _open_view(address):
    if address is None:
        return None
    try:
        from dacoop.viewer.live import LiveView
    except ImportError as error:
        raise RuntimeError(f"--view needs the viewer (dacoop.viewer.live.LiveView): {error}") from None
    view = LiveView(*address)
    print(f"viewer at {view.url}", flush=True)
    return view


def _write_json(path: str, data: dict) -> None:
    Path(path).parent.mkdir(parents=True, exist_ok=True)  # the run is over: not lose its report to a missing folder
    Path(path).write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
    print(f"wrote {path}")


def run_robots(args) -> int:
    from dacoop.robots.lab import load_lab

    if args.fault and not args.simulate:
        raise ValueError("--fault needs --simulate")
    if args.episodes is not None:
        if not args.simulate:
            raise ValueError("--episodes needs --simulate")
        if args.fault or args.view or args.duration:
            raise ValueError("--episodes plays whole episodes on a virtual clock: without --fault, --view and "
                             "--duration (those are for the real-time run)")
        return _episodes(args, load_lab(args.lab or "simulated-lab"))
    if not args.simulate and not args.lab:
        raise ValueError("give --lab FILE (or --simulate)")
    lab = load_lab(args.lab or "simulated-lab")
    view = _open_view(args.view)
    try:
        return _simulate(args, lab, view) if args.simulate else _run_lab(args, lab, view)
    finally:
        if view is not None:
            view.close()


def _run_lab(args, lab, view) -> int:
    from dacoop.robots.loop import open_session, run_session

    session = open_session(lab, controller_spec=_controller_spec(args), view=view, seed=args.seed,
                           max_duration_s=args.duration)
    print(f"{lab.name}: {len(lab.agents())} robots, {len(lab.cameras)} cameras, controller "
          f"{session.controller.name}; Ctrl-C stops every robot", flush=True)
    result = run_session(session)
    counters = session.counters()
    print(f"outcome: {result.outcome} after {result.steps} steps, {result.duration_s:.1f} s; "
          f"loop {result.rate_hz:.2f} Hz, {result.late_ticks} late ticks")
    print(json.dumps(counters))
    if args.json:
        _write_json(args.json, {"lab": lab.name, "outcome": result.outcome, "steps": result.steps,
                                "duration_s": result.duration_s, "loop_rate_hz": result.rate_hz,
                                "ticks": result.ticks, **counters})
    return _exit_code(result.outcome)


def _exit_code(outcome: str) -> int:
    from dacoop.robots.loop import INTERRUPTED

    if outcome == INTERRUPTED:
        return 130
    return 1 if outcome in ("error", "viewer lost") else 0


def _simulate(args, lab, view) -> int:
    from dacoop.robots.simulate import Fault, Simulation, format_report
    from dacoop.robots.virtual import standing

    faults = [Fault.parse(text) for text in args.fault]
    report = Simulation(lab, faults, seed=args.seed).run(_controller_spec(args), view, args.duration)
    print(format_report(report))
    print(standing(report) or "(no sim-to-real report for this controller and lab: python scripts/sim_to_real.py)")
    if args.json:
        _write_json(args.json, report)
    code = _exit_code(report["outcome"])
    if code == 0 and not (report["all_stopped_at_end"] and all(f["handled"] for f in report["faults"])):
        code = 1
    return code


def _episodes(args, lab) -> int:
    from dacoop.control.evaluate import EvaluationInterrupted
    from dacoop.robots.loop import INTERRUPTED
    from dacoop.robots.virtual import play_episodes

    try:
        result = play_episodes(lab, _controller_spec(args), args.episodes, args.seed, progress=not args.quiet)
    except EvaluationInterrupted as stop:  # Ctrl-C: report the episodes played, marked as such
        result = stop.result
    print(result.format())
    if args.json:
        _write_json(args.json, result.summary() | {"per_episode": [dataclasses.asdict(e) for e in result.episodes]})
    return _exit_code(INTERRUPTED if result.interrupted else "stopped")


# --- dacoop tags -------------------------------------------------------------------------------

def run_tags(args) -> int:
    from dacoop.robots.tags import write_tag_sheet

    by_size: dict[float, list[int]] = {}
    if args.lab:
        from dacoop.robots.lab import load_lab

        lab = load_lab(args.lab)
        for robot in lab.robots:
            by_size.setdefault(robot.tag_size_m, []).append(robot.tag_id)
        for tag in lab.reference_tags:
            c = tag.corners_m
            side_m = sum(math.dist(c[k], c[(k + 1) % 4]) for k in range(4)) / 4
            by_size.setdefault(round(side_m, 4), []).append(tag.tag_id)
        if args.ids:
            by_size = {size: [i for i in ids if i in args.ids] for size, ids in by_size.items()}
            by_size = {size: ids for size, ids in by_size.items() if ids}
        if args.size_mm:
            by_size = {args.size_mm / 1000: sorted(i for ids in by_size.values() for i in ids)}
    else:
        if not args.ids or not args.size_mm:
            raise ValueError("give tag ids and --size-mm, or --lab FILE")
        by_size[args.size_mm / 1000] = list(args.ids)
    if not by_size:
        raise ValueError("no tags to print")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    for size_m, ids in sorted(by_size.items()):
        path = out if len(by_size) == 1 else out.with_name(f"{out.stem}-{size_m * 1000:g}mm{out.suffix}")
        try:
            written, page = write_tag_sheet(sorted(ids), path, size_m, dpi=args.dpi), "A4"
        except ValueError:  # too large for A4 (about 145 mm with its quiet zone): try A3
            written, page = write_tag_sheet(sorted(ids), path, size_m, dpi=args.dpi, page_size_m=A3_M), "A3"
        for file in written:
            print(f"wrote {file}: tags {sorted(ids)} at {size_m * 1000:g} mm on {page} (print at 100 % scale)")
    return 0


# --- dacoop calibrate --------------------------------------------------------------------------

def _image_files(items: list[str]) -> list[Path]:
    files: list[Path] = []
    for item in items:
        path = Path(item)
        if path.is_dir():
            files += sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        elif path.is_file():
            files.append(path)
        else:
            raise FileNotFoundError(f"no such image or directory: {item}")
    if not files:
        raise ValueError(f"no images ({', '.join(IMAGE_SUFFIXES)}) in {', '.join(items)}")
    return files


def run_calibrate(args) -> int:
    import cv2

    from dacoop.robots.calibration import CharucoBoardSpec, calibrate
    from dacoop.robots.lab import lab_file, load_lab, parse_lab

    lab = load_lab(args.lab)
    names = [c.name for c in lab.cameras]
    name = args.camera or (names[0] if len(names) == 1 else None)
    if name not in names:
        raise ValueError(f"give --camera, one of {', '.join(names)}" if name is None
                         else f"lab {lab.name!r} has no camera {name!r}; cameras: {', '.join(names)}")

    def images():
        for path in _image_files(args.images):
            image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
            if image is None:
                raise ValueError(f"cannot read image {path}")
            yield image

    spec = CharucoBoardSpec(args.squares[0], args.squares[1], args.square_mm / 1000, args.marker_mm / 1000,
                            args.dictionary)
    calibration = calibrate(images(), spec)
    print(f"camera {name}: {calibration.width}x{calibration.height}, fx {calibration.K[0, 0]:.1f} "
          f"fy {calibration.K[1, 1]:.1f} px, RMS reprojection {calibration.rms_px:.3f} px over "
          f"{calibration.views_used} views")
    if args.dry_run:
        print(json.dumps(calibration.to_dict()))
        return 0
    path = lab_file(args.lab)
    data = json.loads(read_user_text(path))
    data["cameras"][names.index(name)]["intrinsics"] = calibration.to_dict()
    text = json.dumps(data, indent=2) + "\n"
    parse_lab(text, str(path), path.parent)  # never write a file that no longer loads
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(text)
    os.replace(tmp, path)
    print(f"wrote the intrinsics of camera {name} into {path}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """`python -m dacoop.robots.cli {robots,tags,calibrate} ...`"""
    from dacoop.sim.arena import ArenaError

    parser = argparse.ArgumentParser(prog="python -m dacoop.robots.cli", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    add_robots_parser(sub)
    add_tags_parser(sub)
    add_calibrate_parser(sub)
    args = parser.parse_args(argv)
    try:
        return args.run(args)
    except (ArenaError, ValueError, FileNotFoundError, RuntimeError) as error:
        print(f"dacoop {args.command}: error: {error}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
