"""The viewer's command-line parts: `dacoop view`, `dacoop replay`, and `--view` for other commands.

`dacoop.cli` registers the subcommands with `add_view_parser(sub)` and `add_replay_parser(sub)`;
each sets ``run=`` to a function of the parsed arguments that returns an exit code. Training and
evaluation add `--view` with `add_view_arguments(parser)` and make their LiveView (or None) with
`live_view_from_args(args)`.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from dacoop import arguments
from dacoop.arguments import add_shared
from dacoop.control.controllers import add_controller_arguments, controller_spec
from dacoop.viewer.settings import CONTROLLER_NAMES, D3QN_POLICY, SPEEDS, ViewerConfig


def _address_arguments(parser: argparse.ArgumentParser, port: int) -> None:
    parser.add_argument("--host", default="127.0.0.1",
                        help="address to serve on (default 127.0.0.1: this machine only; 0.0.0.0: every interface)")
    parser.add_argument("--port", type=arguments.port, default=port,
                        help=f"port (default {port}; a busy one moves to the next free one)")


def _warn_if_exposed(host: str, who: str) -> None:
    from dacoop.viewer.live import exposure_warning

    warning = exposure_warning(host)
    if warning:
        print(f"{who}: {warning}", file=sys.stderr, flush=True)


def _serve_until_interrupted(url: str, host: str, what: str) -> None:
    _warn_if_exposed(host, f"dacoop {what}")
    print(f"dacoop {what}: open {url} in a browser (Ctrl-C stops)", flush=True)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        print()


def add_view_parser(subparsers) -> argparse.ArgumentParser:
    view = subparsers.add_parser(
        "view", help="watch episodes live in the browser: forces, decisions, teleop, arena editing",
        description="Serve the live viewer and print its address. With no options: the training arena "
                    "with the shipped policy (or, if none loads, the APF controller with eta 0.15, lambda 0.5).")
    add_shared(view, "--arena", "--pursuers", help_arena="watched: saving it reloads it at the next episode")
    add_controller_arguments(view, None, "default: policy if its checkpoint loads, else apf")
    view.add_argument("--d3qn-policy", default=D3QN_POLICY, help="D3QN baseline checkpoint")
    add_shared(view, "--seed", help_seed="each next episode adds 1")
    view.add_argument("--speed", choices=tuple(SPEEDS), default="1x", help="simulated time per wall time")
    view.add_argument("--record", metavar="DIR", type=arguments.output_folder, default=None,
                      help="save every finished episode to DIR (a .npz for `dacoop replay` and an offline .html)")
    view.add_argument("--allow-dir", metavar="DIR", action="append", default=[], type=arguments.existing_folder,
                      help="a folder whose arena files the browser's Arena file box may load (repeatable; the "
                           "shipped arenas and the folder of --arena are always allowed, nothing else is)")
    _address_arguments(view, 8080)
    view.set_defaults(run=run_view)
    return view


def run_view(args: argparse.Namespace) -> int:
    from dacoop.viewer.app import Viewer

    apf = controller_spec(args.controller or "apf", args.eta, args.lam)
    config = ViewerConfig(arena=args.arena, n_pursuers=args.pursuers, controller=args.controller, eta=apf.eta,
                          lam=apf.lam, policy=args.policy, d3qn_policy=args.d3qn_policy, shield=args.shield,
                          endgame=args.endgame, seed=args.seed,
                          speed=args.speed, record_dir=args.record, allow_dirs=tuple(args.allow_dir),
                          host=args.host, port=args.port)
    viewer = Viewer(config)
    for kind, reason in viewer.unavailable.items():
        print(f"dacoop view: {CONTROLLER_NAMES[kind]} unavailable: {reason}")
    print(f"dacoop view: {viewer.controller.name} on {viewer.env.arena.name}, {viewer.env.n} pursuers")
    viewer.start()
    try:
        _serve_until_interrupted(viewer.url, args.host, "view")
    finally:
        viewer.close()
    return 0


def add_replay_parser(subparsers) -> argparse.ArgumentParser:
    replay = subparsers.add_parser(
        "replay", help="play a recorded episode in the browser, or write it as an offline HTML page",
        description="Serve a recorded episode (a .npz written by `dacoop view --record` or its Save button).")
    replay.add_argument("file", help="recording (.npz)")
    replay.add_argument("--html", metavar="OUT", type=arguments.output_file, default=None, help="write a standalone HTML page to OUT and exit")
    _address_arguments(replay, 8080)
    replay.set_defaults(run=run_replay)
    return replay


def run_replay(args: argparse.Namespace) -> int:
    from dacoop.viewer.playback import Playback
    from dacoop.viewer.recording import load_recording, recording_html

    recording = load_recording(args.file)
    if args.html:
        Path(args.html).parent.mkdir(parents=True, exist_ok=True)
        Path(args.html).write_text(recording_html(recording), encoding="utf-8")
        print(f"wrote {args.html}")
        return 0
    playback = Playback(recording, args.host, args.port).start()
    try:
        _serve_until_interrupted(playback.url, args.host, "replay")
    finally:
        playback.close()
    return 0


def add_view_arguments(parser: argparse.ArgumentParser) -> None:
    """--view, --view-host, --view-port for commands that run episodes (train, eval)."""
    parser.add_argument("--view", action="store_true",
                        help="show the episodes live in a browser (frames are skipped, never waited for)")
    parser.add_argument("--view-host", default="127.0.0.1", help="address of the --view server")
    parser.add_argument("--view-port", type=arguments.port, default=8080, help="port of the --view server")


def live_view_from_args(args: argparse.Namespace):
    """A started LiveView (its address printed) if --view was given, else None; for `dacoop
    train`, with the learning curve of its run folder (--out, or --resume's)."""
    if not getattr(args, "view", False):
        return None
    from dacoop.viewer.live import LiveView

    run = (args.resume or args.out) if getattr(args, "command", None) == "train" else None
    view = LiveView(args.view_host, args.view_port, run=run)
    _warn_if_exposed(args.view_host, "dacoop")
    print(f"dacoop: live view at {view.url}", flush=True)
    return view
