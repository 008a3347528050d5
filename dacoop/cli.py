"""The `dacoop` command line: one subcommand per job, each importing only what it needs."""

from __future__ import annotations

import argparse
import sys


def _arena_check(args: argparse.Namespace) -> int:
    from dacoop.arena import check_files

    return check_files(args.files)


def _eval(args: argparse.Namespace) -> int:
    from dacoop.controllers import ControllerSpec
    from dacoop.evaluate import EnvSpec, evaluate

    controller = ControllerSpec(kind=args.controller, eta=args.eta, lam=args.lam, policy=args.policy)
    env = EnvSpec(arena=args.arena, n_pursuers=args.pursuers, action_space=controller.action_space())
    result = evaluate(env, controller, args.episodes, seed=args.seed, workers=args.workers, progress=not args.quiet)
    print(result.format())
    if args.json:
        result.write_json(args.json)
        print(f"wrote {args.json}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="dacoop", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    arena = sub.add_parser("arena", help="arena files").add_subparsers(dest="arena_command", required=True)
    check = arena.add_parser("check", help="validate arena JSON files, one summary line each")
    check.add_argument("files", nargs="+")
    check.set_defaults(run=_arena_check)

    ev = sub.add_parser("eval", help="evaluate a controller or a learned policy over many episodes")
    ev.add_argument("--controller", choices=("apf", "modified-apf", "policy"), default="policy",
                    help="pursuer controller (default: the learned policy given by --policy)")
    ev.add_argument("--policy", default="default", help="checkpoint path, or 'default' for the shipped DACOOP policy")
    ev.add_argument("--eta", type=float, default=0.15, help="APF repulsion gain eta (apf, modified-apf)")
    ev.add_argument("--lambda", dest="lam", type=float, default=0.5, help="APF teammate parameter lambda in m")
    ev.add_argument("--arena", default="training", help="shipped arena name or JSON file")
    ev.add_argument("--pursuers", type=int, default=None, help="number of pursuers (default: the arena's)")
    ev.add_argument("--episodes", type=int, default=1000)
    ev.add_argument("--seed", type=int, default=0)
    ev.add_argument("--workers", type=int, default=1, help="worker processes")
    ev.add_argument("--json", help="also write the numbers to this JSON file")
    ev.add_argument("--quiet", action="store_true", help="no progress bar")
    ev.set_defaults(run=_eval)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.run(args)
    except (ValueError, FileNotFoundError, RuntimeError) as e:
        print(f"dacoop {args.command}: error: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
