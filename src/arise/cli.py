"""`arise train|evaluate|random|explore|render|export|walk|sweep|tune|plot|milestones|status|envs`: the command line.

User errors (AriseError) print one line and exit with code 2; `--debug` shows the traceback.
"""

from __future__ import annotations

import argparse
import math
import os
import re
import sys
from pathlib import Path
from typing import TYPE_CHECKING, NoReturn

from arise.errors import AriseError

if TYPE_CHECKING:
    from arise.config import RunConfig
    from arise.training.evaluation import Evaluation

EXIT_USER_ERROR = 2
RUNS_DIR = "runs"  # where `arise train` puts run directories unless told
PLOT_TABLE_MARK = "<!-- arise plot's table: the next plot to this name rewrites it -->"  # never another file
OLD_PLOT_TABLE = "| configuration | seeds |"  # how tables began before the mark


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1 (got {value})")
    return value


def seed_int(text: str) -> int:
    """argparse type: an integer >= 0 (Gymnasium refuses negative seeds)."""
    value = int(text)
    if not 0 <= value < 2**32:
        raise argparse.ArgumentTypeError(f"must be from 0 to 2**32 - 1 (got {value})")
    return value


def count_int(text: str) -> int:
    """argparse type: an integer >= 0."""
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be 0 or more (got {value})")
    return value


def finite_float(text: str) -> float:
    """argparse type: a finite number."""
    value = float(text)
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number (got {text})")
    return value


def positive_hours(text: str) -> float:
    """argparse type: a number of hours > 0."""
    value = float(text)
    if not 0 < value < float("inf"):
        raise argparse.ArgumentTypeError(f"must be a number of hours above 0 (got {text})")
    return value


def given(text: str) -> str:
    """argparse type: a path or name that is not empty (`--resume "$RUN"` with RUN unset must not
    quietly mean "no --resume")."""
    if not text.strip():
        raise argparse.ArgumentTypeError("must not be empty")
    return text


def checkpoint_file(args: argparse.Namespace, default: str) -> str:
    """The checkpoint of a run directory that --checkpoint names; refused with a file, which has no choice."""
    if args.checkpoint is not None and Path(args.run).is_file():
        raise AriseError(f"--checkpoint picks a checkpoint of a run directory, and '{args.run}' is a file: "
                         "drop --checkpoint, or give the run directory")
    return f"{args.checkpoint or default}.pt"


def _train(args: argparse.Namespace) -> None:
    from arise import config as cfg
    if args.help_config:
        if args.resume:
            raise AriseError("--help-config shows the values of a preset or config file: drop --resume (the run's "
                             "values are in its config.json)")
        from arise.config_reference import help_config

        print(help_config(args.config, args.set))
        return
    from arise.training.run import resume, train

    if args.resume:
        if args.config:
            raise AriseError("--resume takes its config from the run directory: drop CONFIG")
        if args.name or args.runs_dir:  # a resume writes where the run already is
            raise AriseError("--resume continues the run in its own directory: drop --name and --runs-dir")
        result = resume(Path(args.resume), args.set)
    else:
        result = train(cfg.load(args.config, args.set), Path(args.runs_dir or RUNS_DIR), args.name)
    final = result.evaluations[-1][1] if result.evaluations else None
    print(f"run saved in {result.run_dir}" + (f"; final {final.summary()}" if final else ""))


def play_episodes(source: str | Path, which: str, episodes: int, seed: int | None) -> tuple[RunConfig, Evaluation]:
    """The saved agent's config and its deterministic episodes (reset seeds from `seed`, default the run's)."""
    from arise.envs.bodies import EpisodeTracker, make_probe
    from arise.envs.registry import make_env
    from arise.runtime import ACTING_THREADS, configure
    from arise.training.evaluation import evaluate
    from arise.training.policy import load_agent

    config, agent = load_agent(source, which)
    configure(ACTING_THREADS)
    env = make_env(config.env)
    try:
        return config, evaluate(agent, env, episodes, seed if seed is not None else config.seed,
                                EpisodeTracker(make_probe(env)))
    finally:
        env.close()


def _evaluate(args: argparse.Namespace) -> None:
    config, result = play_episodes(args.run, checkpoint_file(args, "latest"), args.episodes, args.seed)
    print(f"{config.algorithm} on {config.env}: {result.summary()}")


def _milestones(args: argparse.Namespace) -> None:
    from arise.studies.milestones import NotEvaluatedError, check_held_out, run_milestones, table
    from arise.studies.sweep import runs_named_by

    runs = []
    for path in map(Path, args.runs):
        for run in runs_named_by(path):
            try:
                runs.append(run_milestones(run, args.threshold))
            except NotEvaluatedError:
                if run == path:  # a run given by name must have evaluated
                    raise
                print(f"{run.name}: not evaluated yet, left out")  # a sweep's run that has just started
    if not runs:
        raise AriseError(f"no run in {', '.join(args.runs)} has evaluated yet")
    held_out = None
    if args.episodes:
        for run in runs:  # every run's seeds checked before any plays
            check_held_out(run, args.seed, args.episodes)
        held_out = [play_episodes(run.run_dir, "best.pt", args.episodes, args.seed)[1] for run in runs]
    print(table(runs, held_out, args.max_falls))


def _random(args: argparse.Namespace) -> None:
    from arise.studies.random_policy import run_random, save

    result = run_random(args.env, args.episodes, args.seed)
    out = Path(args.out) if args.out else Path("runs") / f"random-{args.env}"
    figure = save(result, out)
    print(result.summary())
    print(f"saved {out / 'random.json'} and {figure}")


def _explore(args: argparse.Namespace) -> None:
    from arise.studies.random_policy import explore

    out = Path(args.out) if args.out else Path("runs") / f"explore-{args.env}"
    table, figure = explore(args.env, args.episodes, args.seed, out)
    print(f"saved {table} and {figure}")


def _record(args: argparse.Namespace, source: str | Path, which: str = "latest.pt") -> None:
    """`render` and `walk`: one recorded episode of the agent in `source` (run, checkpoint or policy)."""
    from arise.runtime import ACTING_THREADS, configure
    from arise.training.policy import load_agent
    from arise.training.video import record_episode

    config, agent = load_agent(source, which)
    configure(ACTING_THREADS)
    recording = record_episode(agent, config.env, Path(args.out), seed=args.seed if args.seed is not None
                               else config.seed, fps=args.fps, max_steps=args.max_steps,
                               frame_skip=args.frame_skip, size=args.size)
    print(recording.summary())


def _render(args: argparse.Namespace) -> None:
    _record(args, args.run, checkpoint_file(args, "latest"))


def _export(args: argparse.Namespace) -> None:
    from arise.training.policy import export

    out = Path(args.out)
    policy = export(args.run, out, checkpoint_file(args, "best"))
    trained = policy["trained"]
    best = trained["best_eval"]
    evaluated = (f"best.pt's score so far {best:.1f}" if isinstance(best, int | float) and math.isfinite(best)
                 else "not evaluated yet")
    steps = f"{trained['env_steps']:,}" if isinstance(trained["env_steps"], int) else "?"
    print(f"policy {out} ({out.stat().st_size / 1e3:.0f} kB): {policy['config']['algorithm']} on "
          f"{policy['config']['env']} after {steps} env steps ({evaluated})")


def _walk(args: argparse.Namespace) -> None:
    from arise.training.policy import shipped

    _record(args, shipped(args.body))


def _sweep(args: argparse.Namespace) -> None:
    from arise.studies.sweep import Study, load_study, run_sweep

    study = load_study(args.study)
    out = Path(args.out) if args.out else Path("runs") / "sweeps" / study.name
    executor = None  # local processes
    if args.ray is not None:
        from arise.studies.sweep_ray import run_on_ray

        def executor(study: Study, sweep_dir: Path, workers: int | None) -> list[str]:
            return run_on_ray(study, sweep_dir, args.ray, workers)

    outcomes = run_sweep(study, out, args.workers, executor)
    counts = {o: list(outcomes.values()).count(o) for o in sorted(set(outcomes.values()))}
    print(f"sweep {study.name}: {len(outcomes)} runs in {out} ({', '.join(f'{n} {o}' for o, n in counts.items())}); "
          f"summary {out / 'summary.csv'}")


def _tune(args: argparse.Namespace) -> None:
    from arise.studies.tune import load_search, run_search

    search = load_search(args.search)
    out = Path(args.out) if args.out else Path("runs") / "tune" / search.name
    study = run_search(search, out, args.storage, args.trials)
    states = [t.state.name.lower() for t in study.trials]
    counts = ", ".join(f"{states.count(s)} {s}" for s in sorted(set(states)))
    print(f"tune {search.name}: {len(states)} trials in the study ({counts}); run directories in {out}")
    if any(t.state.name == "COMPLETE" for t in study.trials):
        best = study.best_trial
        print(f"best: trial {best.number}, {search.objective} eval return {best.value:.4g}; "
              f"config {out / 'best-config.json'} (arise train {out / 'best-config.json'})")


def _plot(args: argparse.Namespace) -> None:
    from arise.studies.aggregate import figure, load_groups, table

    paths = [Path(p) for p in args.paths]
    groups = load_groups(paths, args.seeds_of, args.hours)
    title = args.title or args.seeds_of or Path(os.path.abspath(paths[0])).name
    # the title names the default file: a title holding a path ("plots/learning_curve") must not reach one
    file_name = re.sub(r'[/\\:*?"<>|]+', "_", title).strip(" ._") or "plot"
    out = Path(args.out) if args.out else paths[0] / f"{file_name}.png"
    if out.suffix.lower() not in (".png", ".pdf", ".svg"):
        raise AriseError(f"--out '{out}': give a .png, .pdf or .svg file")
    notes = out.with_suffix(".md")
    if notes.is_file() and not notes.read_text(errors="replace").startswith((PLOT_TABLE_MARK, OLD_PLOT_TABLE)):
        raise AriseError(f"'{notes}' exists and arise plot did not write it (the table goes beside the figure): "
                         "give --out another name")
    figure(groups, out, title, against_hours=args.x == "hours")
    markdown = table(groups)
    notes.write_text(f"{PLOT_TABLE_MARK}\n{markdown}\n")
    print(markdown)
    print(f"saved {out} and {notes}")


def _status(args: argparse.Namespace) -> None:
    from arise.studies.sweep import runs_named_by, sweep_status
    from arise.training.status import run_status

    path = Path(args.run)
    print(run_status(path) if runs_named_by(path) == [path] else sweep_status(path))


def _envs(args: argparse.Namespace) -> None:
    from arise.envs.bodies import component_names, make_probe
    from arise.envs.registry import REGISTRY, make_env, space_dims

    print(f"{'name':18} {'Gymnasium id':22} {'obs':>4} {'act':>4}  preset / description")
    for name, body in REGISTRY.items():
        components: tuple[str, ...] = ()
        try:
            env = make_env(name)
            obs, act = (str(d) for d in space_dims(env))
            components = component_names(make_probe(env))
            env.close()
        except AriseError as error:  # a missing simulator: say so, list the rest
            obs, act = "?", "?"
            body_text = str(error)
        else:
            body_text = body.description
        print(f"{name:18} {body.env_id:22} {obs:>4} {act:>4}  ddpg/{name}: {body_text}")
        if components:
            print(f"{'':52}reward components (reward_weights): {', '.join(components)}")


def recording_options(parser: argparse.ArgumentParser, frame_skip: int, fps: int, size: int | None) -> None:
    parser.add_argument("--max-steps", type=positive_int, default=1000)
    parser.add_argument("--frame-skip", type=positive_int, default=frame_skip,
                        help=f"keep every Nth frame (default {frame_skip}; higher: smaller files)")
    parser.add_argument("--fps", type=positive_int, default=fps, help=f"frames per second (default {fps})")
    parser.add_argument("--size", type=positive_int, default=size, help="longer side of the frames in pixels, rendered "
                        f"without shadows (default: {size or 'the simulator size'})")


class OneLineParser(argparse.ArgumentParser):
    """Usage mistakes as one line, like every other error (argparse prints the usage first)."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USER_ERROR, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="arise", description="Teach simulated bodies to walk.")
    parser.add_argument("--debug", action="store_true", help="show full tracebacks on errors")
    sub = parser.add_subparsers(dest="command", required=True)

    train = sub.add_parser("train", help="train an agent (default: DDPG on Pendulum)",
                           description="Train from a params.json-style config or a preset name "
                           "(e.g. ddpg/pendulum, ddpg/report). Without CONFIG: the Pendulum preset.")
    train.add_argument("config", nargs="?", type=given, help="config file or preset name")
    train.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                       help="override a config key, e.g. --set tau=0.005 (repeatable; values are JSON)")
    train.add_argument("--name", type=given, help="run directory name (default: env-algo-seed-time)")
    train.add_argument("--runs-dir", type=given, help=f"where run directories go (default: {RUNS_DIR})")
    train.add_argument("--help-config", action="store_true", help="list every config key with the value CONFIG (and "
                       "--set) gives it, its type, range, default and meaning, and exit")
    train.add_argument("--resume", type=given, metavar="RUN_DIR", help="continue a run from its latest checkpoint "
                       "(--set may change epochs, logging, checkpointing and the few settings its error lists)")
    train.set_defaults(func=_train)

    ev = sub.add_parser("evaluate", help="evaluate a saved agent deterministically",
                        description="Print mean ± std return of a saved agent over N episodes.")
    ev.add_argument("run", type=given, help="run directory, checkpoint or policy file")
    ev.add_argument("--episodes", type=positive_int, default=10, help="default: 10")
    ev.add_argument("--checkpoint", choices=["latest", "best"],
                    help="which checkpoint of a run directory (default: latest)")
    ev.add_argument("--seed", type=seed_int, help="evaluation seed (default: the run's)")
    ev.set_defaults(func=_evaluate)

    for name, func, episodes, help_text, description in (
        ("random", _random, 500, "the report's random-policy benchmark (fig. 4)",
         "Best and average time alive and average reward of uniform random actions."),
        ("explore", _explore, 100, "the report's fig. 1: observations under random actions",
         "Box plot (PNG) and CSV of every observation dimension over N random episodes."),
    ):
        random_actions = sub.add_parser(name, help=help_text, description=description)
        random_actions.add_argument("env", type=given, help="short name (arise envs) or Gymnasium id")
        random_actions.add_argument("--episodes", type=positive_int, default=episodes, help=f"default: {episodes}")
        random_actions.add_argument("--seed", type=seed_int, default=0)
        random_actions.add_argument("--out", type=given, help=f"output directory (default: runs/{name}-ENV)")
        random_actions.set_defaults(func=func)

    ren = sub.add_parser("render", help="record a saved agent to a GIF or MP4, headless",
                         description="One deterministic episode from a fresh env; prints its return and distance.")
    ren.add_argument("run", type=given, help="run directory, checkpoint or policy file")
    ren.add_argument("--out", type=given, default="render.gif", help="output file, .gif or .mp4 (default: render.gif)")
    ren.add_argument("--checkpoint", choices=["latest", "best"],
                     help="which checkpoint of a run directory (default: latest)")
    ren.add_argument("--seed", type=seed_int, help="episode seed (default: the run's)")
    recording_options(ren, frame_skip=1, fps=30, size=None)
    ren.set_defaults(func=_render)

    exp = sub.add_parser("export", help="write a run's policy (actor only, 0.35-0.7 MB for a humanoid) to a file",
                         description="Keep only what acting needs (actor, observation statistics, temperature) "
                         "from a run's checkpoint; arise evaluate and render read the file like a run.")
    exp.add_argument("run", type=given, help="run directory or checkpoint file")
    exp.add_argument("--out", type=given, required=True, help="policy file to write (.pt)")
    exp.add_argument("--checkpoint", choices=["latest", "best"],
                     help="which of a run directory's checkpoints (default: best)")
    exp.set_defaults(func=_export)

    walk = sub.add_parser("walk", help="render the shipped humanoid policy to a GIF (no arguments needed)",
                          description="Record one deterministic episode of a policy shipped with arise.")
    walk.add_argument("--body", type=given, default="humanoid-mujoco",
                      help="which shipped policy (default: humanoid-mujoco)")
    walk.add_argument("--out", type=given, default="walk.gif", help="GIF or MP4 to write (default: walk.gif)")
    walk.add_argument("--seed", type=seed_int, default=0)
    recording_options(walk, frame_skip=3, fps=22, size=240)  # 22 fps x 3: real time on Humanoid-v5's 15 ms steps
    walk.set_defaults(func=_walk)

    swp = sub.add_parser("sweep", help="run a study: a grid of overrides x seeds, resumable",
                         description="Run every configuration of STUDY.json (base, set, grid, seeds) in its own "
                         "run directory; finished runs are skipped and unfinished ones resumed.")
    swp.add_argument("study", type=given, help="a bundled study by name (studies/batch-size) or a study file")
    swp.add_argument("--out", type=given, help="sweep directory (default: runs/sweeps/NAME)")
    swp.add_argument("--workers", type=positive_int,
                     help="parallel runs (default: the study's 'workers', else as many as the cores hold, a core "
                     "for each of a run's threads; with --ray: as many as the cluster has CPUs)")
    swp.add_argument("--ray", metavar="ADDRESS", help="run the trials with Ray Tune on the cluster at ADDRESS "
                     "(HOST:PORT, or 'auto' for a local one); needs pip install 'arise[ray]'; the sweep directory "
                     "must be on a filesystem every node shares")
    swp.set_defaults(func=_sweep)

    tun = sub.add_parser("tune", help="hyperparameter search with Optuna (TPE, median pruning)",
                         description="Search SEARCH.json's space (base, set, space, trials, objective, pruner); "
                         "each trial is a run directory; the study lives in a database several machines may share.")
    tun.add_argument("search", type=given, help="a bundled search by name (search/ddpg-pendulum) or a search file")
    tun.add_argument("--trials", type=positive_int, help="trials this call adds to the study (default: the file's)")
    tun.add_argument("--storage", type=given, metavar="URL", help="Optuna storage URL shared by every machine, e.g. "
                     "postgresql://user@host/db (default: sqlite:///OUT/study.db)")
    tun.add_argument("--out", type=given, help="where trial run directories go (default: runs/tune/NAME)")
    tun.set_defaults(func=_tune)

    plt_ = sub.add_parser("plot", help="curves with 95%% bootstrap bands, IQM table, across seeds",
                          description="Aggregate sweep directories or run directories: learning curves per "
                          "configuration with mean and 95% bootstrap CI over seeds, critic or value loss, and a "
                          "markdown table of the final return, its IQM, the largest drop after each run's best and "
                          "when its runs first stood.")
    plt_.add_argument("paths", type=given, nargs="+", help="sweep or run directories")
    plt_.add_argument("--out", type=given,
                      help="PNG path (default: FIRST_PATH/TITLE.png); the table goes beside it as .md")
    plt_.add_argument("--title", type=given, help="figure title (default: the first path's name)")
    plt_.add_argument("--seeds-of", type=given, metavar="LABEL",
                      help="pool the run directories as seeds of one configuration called LABEL (runs trained "
                      "apart; they must differ only in seed and resumable settings)")
    plt_.add_argument("--hours", type=positive_hours, help="each run's evaluations within this much training "
                      "wall-clock only (time/elapsed_s): compare at equal time")
    plt_.add_argument("--x", choices=["steps", "hours"], default="steps", help="the curves' x axis")
    plt_.set_defaults(func=_plot)

    mil = sub.add_parser("milestones", help="when walking runs stood, walked and reached their threshold",
                         description="A markdown row a run: the step and training hours of its first evaluation "
                         "without a fall, of its first without a fall that walked 10 m, and of its first without a "
                         "fall that scored the threshold; its best evaluation; with --episodes, best.pt over held-out "
                         "episodes and whether it passes (the threshold with at most --max-falls falls).")
    mil.add_argument("runs", type=given, nargs="+", help="run directories, or sweep directories (their runs)")
    mil.add_argument("--threshold", type=finite_float, help="return to reach (default: the body's, 6,000 on "
                     "Humanoid-v5 and 2,500 on the PyBullet humanoid)")
    mil.add_argument("--episodes", type=positive_int, help="play best.pt this many held-out episodes (default: none)")
    mil.add_argument("--seed", type=seed_int, default=1000,
                     help="first seed of the held-out episodes, as arise evaluate's (default: 1000)")
    mil.add_argument("--max-falls", type=count_int, default=1, help="falls a passing best.pt may have (default: 1)")
    mil.set_defaults(func=_milestones)

    status = sub.add_parser("status", help="where a run stands: progress, speed, evaluations, checkpoint",
                            description="Read a run directory (safe while it trains) and print its progress, "
                            "recent steps/s, last and best evaluation and its checkpoint files; of a sweep "
                            "directory, a line a run.")
    status.add_argument("run", type=given, help="run or sweep directory")
    status.set_defaults(func=_status)

    envs = sub.add_parser("envs", help="list the bodies arise knows by name")
    envs.set_defaults(func=_envs)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        args.func(args)
    except AriseError as error:
        if args.debug:
            raise
        print(f"arise: error: {error}", file=sys.stderr)
        return EXIT_USER_ERROR
    except BrokenPipeError:  # the reader went away (`arise status RUN | head -3`): stop quietly
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit's flush
        return 0
    except OSError as error:  # a path that cannot be read or written: the user's to fix, not a bug
        if args.debug or error.filename is None:
            raise
        print(f"arise: error: cannot use '{error.filename}': {error.strerror}; check that path (its folder must "
              "exist, and you must be allowed to read or write it)", file=sys.stderr)
        return EXIT_USER_ERROR
    except KeyboardInterrupt:
        print("arise: interrupted; the last checkpoint and all logs are kept", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
