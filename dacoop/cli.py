"""The `dacoop` command line: one subcommand per job, each importing only what it needs."""

from __future__ import annotations

import argparse
import difflib
import signal
import sys

from dacoop.arguments import add_shared, count, integer_at_least, output_file, output_folder, seed, team_sizes

# (eta, lambda) when not given: the APF example, and for the modified APF the best
# initial pair of the 24 (scripts/sweep_apf.py, 60 episodes a pair, seed 100: 16.7 %).


def _arena_check(args: argparse.Namespace) -> int:
    from dacoop.sim.arena import check_files

    return check_files(args.files)


def _arena_generate(args: argparse.Namespace) -> int:
    from pathlib import Path

    from dacoop.sim.arena import arena_summary
    from dacoop.sim.generate import arena_json, generate_arena

    arena = generate_arena(args.seed, args.family)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(arena_json(arena), encoding="utf-8")
    print(f"wrote {args.out}: {arena_summary(arena)}")
    return 0


def _arena_schema(args: argparse.Namespace) -> int:
    from pathlib import Path

    from dacoop.sim.arena import write_schema

    write_schema(args.out)
    print(f"wrote {args.out}: the arena JSON Schema; a file beside it may say \"$schema\": \"./{Path(args.out).name}\"")
    return 0


def _eval(args: argparse.Namespace) -> int:
    from dacoop.control.controllers import spec_from_args
    from dacoop.control.evaluate import EnvSpec, EvaluationInterrupted, evaluate

    controller = spec_from_args(args)
    if args.address and not args.ray:
        raise ValueError("--address is the Ray cluster for --ray; give both")
    if args.suite:
        if args.ray:
            raise ValueError("--ray plays the episodes of one arena; give --arena, not --suite")
        return _eval_suite(args, controller)
    env = EnvSpec(arena=args.arena, n_pursuers=args.pursuers, action_space=controller.action_space(),
                  observation=controller.observation())
    from dacoop.viewer.cli import live_view_from_args

    try:
        result = evaluate(env, controller, args.episodes or 1000, seed=args.seed or 0, workers=args.workers,
                          progress=not args.quiet, view=live_view_from_args(args), ray=args.ray, address=args.address)
    except EvaluationInterrupted as stop:  # Ctrl-C: report the episodes played, marked as such
        result = stop.result
    print(result.format())
    if args.json:
        result.write_json(args.json)
        print(f"wrote {args.json}")
    return 130 if result.interrupted else 0  # 130: the shell's code for a command stopped by Ctrl-C


def _eval_suite(args: argparse.Namespace, controller) -> int:
    import json

    from dacoop.control.suites import play_suite, suite_json, suite_table

    suite, results = play_suite(args.suite, controller, args.workers, args.episodes, args.seed, not args.quiet)
    print(suite_table(suite, results))
    if args.json:
        from pathlib import Path

        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(suite_json(suite, results), indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


def _train(args: argparse.Namespace) -> int:
    import dataclasses
    from pathlib import Path

    from dacoop.learning.runs import load_config, saved_state
    from dacoop.learning.train import train

    if args.resume:
        config = load_config(args.resume)
        config = dataclasses.replace(config, out=args.resume,
                                     recipe=dataclasses.replace(config.recipe, **_recipe_changes(args)))
    else:
        if not args.out:
            raise ValueError("give --out RUN_FOLDER (or --resume RUN_FOLDER)")
        config = _train_config(args, args.out)
    from dacoop.viewer.cli import live_view_from_args

    view = live_view_from_args(args)
    try:
        run = train(config, resume=bool(args.resume), progress=not args.quiet, view=view, **_train_settings(args))
    except KeyboardInterrupt:  # Ctrl-C: what was saved stays, say how to go on from it
        resume = f"`dacoop train --resume {config.out}`"
        if (Path(config.out) / "state" / "loop.json").exists():
            how = f"{resume} continues from its last saved state, at episode {saved_state(config.out)[0]['episodes']}"
        elif (Path(config.out) / "config.json").exists():
            how = f"no state was saved yet (one is every {config.state_every} episodes): {resume} starts it again"
        else:
            how = "before the run began"
        print(f"\ndacoop train: interrupted; {how}", file=sys.stderr)
        return 130
    policy = run / "best.pt" if (run / "best.pt").exists() else run / "last.pt"
    print(f"run finished: {run}; its policy is {policy}; watch it with: dacoop view --policy {policy}")
    return 0


def _recipe_changes(args: argparse.Namespace) -> dict:
    """The recipe fields that `dacoop train`'s options override (also on --resume)."""
    overrides = (("episodes", args.episodes), ("updates_per_step", args.updates_per_step),
                 ("epsilon_start", args.epsilon_start), ("lr", args.lr), ("lr_end", args.lr_end),
                 ("gamma", args.gamma), ("value_warmup_updates", args.value_warmup))
    return {k: v for k, v in overrides if v is not None}


def _train_config(args: argparse.Namespace, out: str):
    """The configuration of a new run in folder out that _add_train_options' options ask for."""
    import dataclasses

    from dacoop.learning.runs import GENERALIST, RECIPES, TrainConfig

    implied = GENERALIST if args.recipe == "generalist" else {}
    given = {"action_space": args.action_space, "observation": args.observation,
             "generated_arenas": args.generated_arenas, "teams": tuple(args.teams or ()) or None}
    return TrainConfig(out=out, arena=args.arena, n_pursuers=args.pursuers, seed=args.seed,
                       recipe=dataclasses.replace(RECIPES[args.recipe], **_recipe_changes(args)),
                       train_arenas=tuple(args.train_arenas or ()), init=args.init, shield=args.shield,
                       checkpoint_every=args.checkpoint_every, eval_episodes=args.eval_episodes,
                       **{**implied, **{k: v for k, v in given.items() if v is not None}})


def _train_settings(args: argparse.Namespace) -> dict:
    """train()'s keyword arguments that the options set besides the configuration."""
    return {"compile": not args.no_compile, "threads": args.threads}


def _train_job(args: argparse.Namespace, out: str) -> tuple:
    """A sweep's trial: its run's configuration and train()'s settings, as `dacoop train` makes them."""
    return _train_config(args, out), _train_settings(args)


def _sweep(args: argparse.Namespace) -> int:
    from dacoop.learning.sweep import load_sweep, run_sweep

    # A grid may set every option that _add_train_options declares, parsed as on the command
    # line; a bad one raises ArgumentError (to name the spec's field) rather than exiting.
    options = argparse.ArgumentParser(prog="dacoop train", add_help=False, exit_on_error=False)
    _add_train_options(options)
    sweep = load_sweep(args.spec, args.out, options, _train_job)
    if args.check:
        print(sweep.describe())
        return 0
    return run_sweep(sweep, args.address)


def _average(args: argparse.Namespace) -> int:
    from dacoop.control.policy import average_policies, save_checkpoint

    policy = average_policies(args.checkpoints)
    save_checkpoint(args.out, policy.network, policy.metadata)
    print(f"wrote {args.out}: {policy.metadata.recipe}")
    return 0


def _arena_names(text: str) -> tuple[str, ...]:
    names = tuple(part.strip() for part in text.split(","))
    if not all(names):
        raise argparse.ArgumentTypeError(f"arenas must be names or files separated by commas, got {text!r}")
    return names


def _add_train_options(tr: argparse.ArgumentParser) -> None:
    """The options of `dacoop train` that make a run and say how it trains: all but --out,
    --resume, --view and --quiet. A sweep's grid may set any of them."""
    add_shared(tr, "--arena", "--pursuers", pursuers=3, help_arena="checkpoints are evaluated in it")
    tr.add_argument("--recipe", choices=("fast", "paper", "smoke", "generalist"), default="fast",
                    help="fast: about an hour on two cores; paper: the authors' settings; smoke: a first try in "
                         "minutes; generalist: generated arenas and teams of 3-6, with the scan and side actions")
    tr.add_argument("--action-space", choices=("dacoop", "heading", "dacoop-side"),
                    help="dacoop (the default): (eta, lambda) pairs; heading: the paper's D3QN baseline; "
                         "dacoop-side: the pairs and the wall-following side (generalist's default)")
    tr.add_argument("--observation", choices=("paper", "scan"),
                    help="paper (the default): the spec's numbers; scan: with a 16-ray range scan and the team "
                         "size (generalist's default)")
    tr.add_argument("--generated-arenas", type=count, metavar="N",
                    help="play each episode in one of the generator's first N training arenas, checkpoints "
                         "scored on its selection arenas (generalist's default: 1000)")
    tr.add_argument("--episodes", type=int,
                    help="override the recipe's number of episodes (with --resume: train a run further)")
    tr.add_argument("--updates-per-step", type=float,
                    help="override the recipe's updates per step of all environments (also with --resume)")
    tr.add_argument("--epsilon-start", type=float,
                    help="override the recipe's first epsilon (lower it to fine-tune with --init)")
    tr.add_argument("--lr", type=float, help="override the recipe's learning rate (Adam)")
    tr.add_argument("--lr-end", type=float,
                    help="decay the learning rate linearly to this over the training episodes")
    tr.add_argument("--value-warmup", type=int, metavar="UPDATES",
                    help="the first UPDATES updates train the value stream only, so that a policy "
                         "fine-tuned with --init keeps its choices while its values adapt")
    tr.add_argument("--gamma", type=float,
                    help="override the recipe's discount (the reward's potential shaping keeps the spec's 0.99)")
    tr.add_argument("--checkpoint-every", type=int, default=500,
                    help="episodes between checkpoints (each evaluated greedily as training goes)")
    tr.add_argument("--eval-episodes", type=integer_at_least(0), default=100,
                    help="greedy evaluation episodes of each checkpoint (default 100; 0: none, and no best.pt)")
    tr.add_argument("--teams", type=team_sizes, metavar="N,N,...",
                    help="train for several team sizes: the environments get these sizes in turn "
                         "(e.g. 3,4,5,6; checkpoints are evaluated with --pursuers)")
    tr.add_argument("--train-arenas", type=_arena_names, metavar="ARENA,ARENA,...",
                    help="train in several arenas: the environments get these in turn (shipped names or "
                         "files; checkpoints are evaluated in --arena)")
    tr.add_argument("--init", metavar="POLICY",
                    help="start from this policy's weights (a checkpoint or 'default') instead of fresh ones")
    tr.add_argument("--shield", action="store_true",
                    help="act through the safety shield (dacoop.control.shield) while training and evaluating checkpoints")
    add_shared(tr, "--seed")
    tr.add_argument("--threads", type=int, default=1,
                    help="torch threads for the learner's update; 2 pays only on an otherwise idle machine")
    tr.add_argument("--no-compile", action="store_true",
                    help="do not torch.compile the learner's update (which needs a C++ compiler)")


def build_parser() -> argparse.ArgumentParser:
    from dacoop.control.controllers import add_controller_arguments
    from dacoop.learning.report import add_report_parser
    from dacoop.robots.cli import add_calibrate_parser, add_robots_parser, add_tags_parser
    from dacoop.viewer.cli import add_replay_parser, add_view_arguments, add_view_parser

    parser = argparse.ArgumentParser(prog="dacoop", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    add_view_parser(sub)
    add_replay_parser(sub)

    arena = sub.add_parser("arena", help="arena files").add_subparsers(dest="arena_command", required=True)
    check = arena.add_parser("check", help="validate arena JSON files, one summary line each")
    check.add_argument("files", nargs="+")
    check.set_defaults(run=_arena_check)
    from dacoop.sim.generate import FAMILIES

    generate = arena.add_parser("generate", help="write a procedural arena (valid, reproducible from its seed)")
    generate.add_argument("--seed", type=seed, required=True, help="the same seed gives the same arena")
    generate.add_argument("--family", choices=FAMILIES, help="kind of obstacles (default: drawn from the seed)")
    generate.add_argument("--out", type=output_file, required=True, help="arena JSON file to write")
    generate.set_defaults(run=_arena_generate)
    schema = arena.add_parser("schema", help="write the arena files' JSON Schema, for editors")
    schema.add_argument("--out", type=output_file, default="arena.schema.json",
                        help="file to write (default: arena.schema.json here)")
    schema.set_defaults(run=_arena_schema)

    ev = sub.add_parser("eval", help="evaluate a controller or a learned policy over many episodes")
    add_controller_arguments(ev, "policy", "default: the learned policy given by --policy")
    add_shared(ev, "--arena", "--pursuers", "--episodes", "--seed", episodes=None, seed=None,
               help_episodes="default 1000, or the suite's", help_seed="default 0, or the suite's")
    ev.add_argument("--suite", metavar="FILE", help="play a suite of (arena, team size) cases (suites/*.json) as one table")
    ev.add_argument("--workers", type=count, default=1, help="worker processes (with --ray: the local Ray's cores)")
    ev.add_argument("--ray", action="store_true",
                    help="play the episodes as Ray tasks (pip install 'dacoop[ray]'): the same numbers as --workers")
    ev.add_argument("--address", help="with --ray: the Ray cluster to join (as `ray start` prints it, or auto)")
    add_shared(ev, "--json", "--quiet")
    add_view_arguments(ev)
    ev.set_defaults(run=_eval)

    tr = sub.add_parser("train", help="train a DACOOP (or D3QN baseline) policy")
    _add_train_options(tr)
    tr.add_argument("--out", help="run folder (created)")
    tr.add_argument("--resume", metavar="RUN", help="continue the run in this folder")
    add_view_arguments(tr)
    add_shared(tr, "--quiet")
    tr.set_defaults(run=_train)

    sw = sub.add_parser("sweep", help="train a grid of runs on Ray (any `dacoop train` option as a list), "
                                      "evaluate each, and tabulate them over their seeds")
    sw.add_argument("spec", metavar="SPEC.json", help="the sweep's spec (docs/sweeps.md; sweeps/*.json)")
    sw.add_argument("--out", type=output_folder,
                    help="sweep folder (default runs/sweep-SPEC); the same command again resumes the sweep in it")
    sw.add_argument("--address", help="the Ray cluster to join (as `ray start` prints it, or auto); "
                                      "default: a local Ray on this machine's cores")
    sw.add_argument("--check", action="store_true", help="check the spec and list its trials; start nothing")
    sw.set_defaults(run=_sweep)

    av = sub.add_parser("average", help="average the weights of checkpoints (late ones of one run) into one")
    av.add_argument("checkpoints", nargs="+", help="checkpoint files of one action space")
    av.add_argument("--out", type=output_file, required=True, help="the averaged checkpoint to write")
    av.set_defaults(run=_average)

    add_report_parser(sub)
    add_robots_parser(sub)
    add_tags_parser(sub)
    add_calibrate_parser(sub)
    return parser


def _refuse_unknown(parser: argparse.ArgumentParser, args: argparse.Namespace, unknown: list[str]) -> None:
    """Exit with the subcommand's usage and, for a misspelt option, the nearest ones it has
    (argparse would print the top-level usage and no hint)."""
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices[args.command]
    options = [o for action in sub._actions for o in action.option_strings]
    hints = []
    for word in unknown:
        close = difflib.get_close_matches(word.split("=")[0], options, n=2, cutoff=0.6)
        if word.startswith("-") and close:
            hints.append(f"{word} (did you mean {' or '.join(close)}?)")
    sub.error(f"unrecognized arguments: {' '.join(unknown)}" + (f"; {', '.join(hints)}" if hints else ""))


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args, unknown = parser.parse_known_args(argv)
    if unknown:
        _refuse_unknown(parser, args, unknown)
    # SIGTERM (`kill`, `timeout`, a batch scheduler) stops a command as Ctrl-C does: an
    # evaluation reports what it played, training says how to resume, robots stop. Only for
    # the command's time: a program that calls main() keeps its own handler afterwards.
    previous = signal.signal(signal.SIGTERM, signal.default_int_handler)
    try:
        return args.run(args)
    except (ValueError, OSError, RuntimeError) as e:
        print(f"dacoop {args.command}: error: {e}", file=sys.stderr)
        return 1
    finally:
        signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
