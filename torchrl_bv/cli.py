r"""``torchrl-bv``: collect datasets, train, sweep and report, configured by Hydra recipes.

Every sub-command except ``report`` takes Hydra overrides (``key=value``), the same style
everywhere::

    torchrl-bv collect lunar_lander out=data/ll size=5000 seed=1 operator=keyboard
    torchrl-bv collect predator_prey --out data/pp --size 3000     # the same, as flags
    torchrl-bv train recipe=lunar_lander/spmo_mo meta_objective=open_loop \
        meta_objective.horizon=10 seed=3
    torchrl-bv train profile=quick                      # the README's few-minute run
    torchrl-bv train recipe=lunar_lander/spmo_mo seed=3 resume=true   # continue a killed run
    torchrl-bv train runs/lunar_lander/spmo_mo/seed=3   # the same, from the run directory
    torchrl-bv sweep study=lunar_lander_weighted        # a preset grid of the reference study
    torchrl-bv sweep recipe=lunar_lander/mean,lunar_lander/spmo_mo seed=0,1 hydra/launcher=ray_local
    torchrl-bv report sweeps/lunar_lander_weighted
    torchrl-bv evaluate sweeps/lunar_lander_open_loop planner=cem episodes=20 \
        yardsticks=[heuristic,random]          # closed-loop MPC with every trained model
    torchrl-bv mbrl recipe=lunar_lander/spmo_mo mbrl.iterations=10 mbrl.episodes=5 \
        mbrl.epochs=10                         # online model-based RL (MPC, append, train on)

``train --cfg job`` prints the composed configuration, ``train --help`` lists the config
groups (Hydra's own flags). User errors end with one line on stderr and exit status 2
(``HYDRA_FULL_ERROR=1`` shows the traceback instead); ``python -m torchrl_bv`` is the same
program.

Examples:
    >>> main(["--version"])
    torchrl-bv 0.1.0
    0
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import signal
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from torchrl_bv.environments import ENV_NAMES

__all__ = ["main"]

PROG = "torchrl-bv"  # the same as torchrl_bv.experiment.hydra_glue.PROG
COMMANDS = ("collect", "train", "sweep", "tune", "evaluate", "mbrl", "report")
USAGE = f"""usage: {PROG} {{collect,train,sweep,tune,evaluate,mbrl,report}} [ARGS...]

  collect ENV [key=value ...]   collect a dataset (ENV: {" | ".join(ENV_NAMES)});
                                --out DIR, --size N, --seed S, --operator scripted|keyboard,
                                --overwrite are shorthands for out=DIR size=N ...
  train [RUN_DIR] [key=value ...]
                                train one model (RUN_DIR: continue that run)
  sweep [key=a,b ...]           Hydra multirun over the given grid (resumable)
  tune DIR [--trials N ...] [key=value ...]
                                Optuna (TPE + median pruner) over loss.alpha, one
                                fixed-alpha run per trial (needs torchrl_bv[optuna])
  report DIR [--out OUT]        figures and tables of a run or sweep directory
  evaluate DIR [key=value ...]  closed-loop episodes with MPC on every trained model of DIR
                                (planner=cem|mppi|cem_warm, episodes=N, yardsticks=[...])
  mbrl [RUN_DIR] [key=value ...]
                                online model-based RL: MPC episodes, append, train on
                                (mbrl.iterations=N, mbrl.episodes=M, mbrl.epochs=E)

Run `{PROG} COMMAND --help` for the options of a command (Hydra's help for
collect/train/sweep/evaluate/mbrl: config groups and their choices).
"""
ENV_CHOICES = ENV_NAMES  # the registry's names (torchrl_bv.environments)
USER_ERROR_STATUS = 2  # a user error (one line on stderr); 3: a run diverged (RunDivergedError)
_INTERRUPTED = {  # what Ctrl-C leaves behind, per command
    "train": "finished epochs are checkpointed, continue with resume=true",
    "sweep": "finished runs and epochs are kept, run the same sweep again to continue",
    "collect": "no dataset was written (it is written whole at the end), run it again",
    "tune": "finished trials are kept, run the same command again to continue",
    "report": "the report was not completed, run it again",
    "evaluate": "finished episodes are kept in evaluation.json, run it again to continue",
    "mbrl": "appended episodes and finished epochs are kept, continue with resume=true",
}


def _group_options(config_path: str) -> list[str]:
    """The choices of the config group of ``config_path`` (e.g. ``recipe/lunar_lander/foo``)."""
    from torchrl_bv.recipes import RECIPES_DIR

    group = config_path.split("/", 1)[0]
    root = RECIPES_DIR / group
    if not root.is_dir():
        return []
    return sorted(str(p.relative_to(root).with_suffix("")) for p in root.rglob("*.yaml"))


_LAUNCHER_PLUGINS = {
    "ray": "pip install 'torchrl_bv[ray]'",
    "submitit_slurm": "pip install 'torchrl_bv[slurm]'",
    "joblib": "pip install hydra-joblib-launcher",
}
# The launchers of recipes/hydra/launcher/ and the plugin (module, _LAUNCHER_PLUGINS key)
# each needs; ray.yaml is the project's own config of the Ray launcher, so a missing plugin
# shows as a missing module, not as a missing config.
_RECIPE_LAUNCHERS = {
    "local": ("hydra_plugins.hydra_joblib_launcher", "joblib"),
    "ray": ("hydra_plugins.hydra_ray_launcher", "ray"),
    "ray_local": ("hydra_plugins.hydra_ray_launcher", "ray"),
    "slurm": ("hydra_plugins.hydra_submitit_launcher", "submitit_slurm"),
}
_NOISE = ("object_type=", "reference_type=", "Set the environment variable", "provider=")


_NEEDS_QUOTES = re.compile(r"""[\s'"#;\\]|[^\x00-\x7f]""")


def _parse_error_line(err: Any) -> str | None:
    """A Hydra override that did not parse because it needs quoting: say how to quote it.

    Hydra's grammar takes an unquoted value with a space in some cases and not in others
    (``a b'c``, ``a b#c``, ``é``...); a shell that split ``key=/my data`` into two
    arguments leaves a bare ``data``. Other parse errors keep Hydra's message.
    """
    override = str(getattr(err, "override", "") or "")
    reason = " ".join(str(err).split("See https://")[0].split())
    key, eq, value = override.partition("=")
    if override and not eq:
        return (
            f"{override!r} is not a key=value override ({reason}); if it is the rest of a value "
            "with a space, pass the whole override as one argument with the value quoted for "
            "Hydra inside the shell's quotes, e.g. \"dataset.path='/data/my runs'\"."
        )
    if eq and _NEEDS_QUOTES.search(value):
        return (
            f"cannot parse {key}={value} ({reason}): quote a value holding spaces, quotes, "
            "#, ;, backslashes or non-ASCII letters for Hydra, inside the shell's quotes: "
            f"{_shell_override(key, value)}"
        )
    return None


def _one_line(err: BaseException) -> str:
    """Hydra and OmegaConf messages span lines; keep their content on one line."""
    from hydra.errors import MissingConfigException, OverrideParseException

    if isinstance(err, OSError) and err.filename and err.strerror:
        return f"{err.filename}: {err.strerror}."
    if isinstance(err, OverrideParseException):
        line = _parse_error_line(err)
        if line is not None:
            return line
    if isinstance(err, MissingConfigException) and err.missing_cfg_file:
        missing = err.missing_cfg_file
        if missing.startswith("hydra/launcher/"):
            name = missing.rsplit("/", 1)[-1]
            if name in _LAUNCHER_PLUGINS:
                return (
                    f"launcher {name!r} is not installed: {_LAUNCHER_PLUGINS[name]} "
                    "(hydra/launcher=local, ray_local, ray and slurm need a Hydra plugin)."
                )
            return (
                f"unknown launcher {name!r}; available: local, ray_local, ray, slurm "
                "(and those of other installed Hydra launcher plugins)."
            )
        options = _group_options(missing)
        group, _, name = missing.partition("/")
        if options:
            return f"unknown {group} {name!r}; available: {', '.join(options)}."
    parts: list[str] = []
    seen: set[str] = set()
    chain: list[BaseException] = [err]
    if err.__cause__ is not None and type(err.__cause__).__module__.startswith(
        ("omegaconf", "hydra")
    ):
        chain.append(err.__cause__)
    for e in chain:
        for line in str(e).split("\nConfig search path:")[0].splitlines():
            line = line.strip()
            if not line or line.startswith(_NOISE):
                continue
            if line not in seen:
                seen.add(line)
                parts.append(line)
    return " ".join(parts) if parts else type(err).__name__


def _glue() -> Any:
    """:mod:`torchrl_bv.experiment.hydra_glue`, imported when a command needs it."""
    from torchrl_bv.experiment import hydra_glue

    return hydra_glue


def _train_task(cfg: Any) -> Any:
    from torchrl_bv.experiment.train import train_task

    return _glue().guard(train_task, cfg)


def _collect_task(cfg: Any) -> Any:
    from torchrl_bv.experiment.collect import collect_task

    return _glue().guard(collect_task, cfg)


def _evaluate_task(cfg: Any) -> Any:
    from torchrl_bv.experiment.evaluate import evaluate_task

    return _glue().guard(evaluate_task, cfg)


def _mbrl_task(cfg: Any) -> Any:
    from torchrl_bv.experiment.mbrl import mbrl_task

    return _glue().guard(mbrl_task, cfg)


def _run_hydra(
    command: str, config_name: str, task: Callable[[Any], Any], args: Sequence[str]
) -> int:
    return _glue().run_hydra(command, config_name, task, args)


def _mbrl(args: list[str]) -> int:
    """``mbrl [RUN_DIR] [overrides]``: ``mbrl.yaml`` composed with its schema (then restored)."""
    from torchrl_bv.experiment.mbrl_schema import mbrl_schema, register_mbrl_schema

    with mbrl_schema():
        return _glue().run_hydra(
            "mbrl", "mbrl", _mbrl_task, _train_args(args), schemas=register_mbrl_schema
        )


class _Terminated(KeyboardInterrupt):
    """SIGTERM (``kill``, a scheduler's preemption), stopping the command like Ctrl-C."""


@contextlib.contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    """SIGTERM unwinds like Ctrl-C (one line, status 143) instead of killing silently.

    Only in the main thread (where Python delivers signals); the previous handler is
    restored afterwards.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def terminate(signum: int, frame: Any) -> None:
        raise _Terminated

    previous = signal.signal(signal.SIGTERM, terminate)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def has_module(name: str) -> bool:
    """Whether ``name`` is importable (False also when a parent package is missing).

    Examples:
        >>> has_module("hydra"), has_module("no_such_package.sub")
        (True, False)
    """
    from importlib.util import find_spec

    try:
        return find_spec(name) is not None
    except ModuleNotFoundError:
        return False


def hydra_quote(value: str, quote: str = "'") -> str:
    r"""``value`` as a quoted Hydra override value (any character allowed inside).

    :func:`torchrl_bv.experiment.hydra_glue.hydra_quote`, kept here for its old import path.

    Examples:
        >>> print(hydra_quote("it's\\"))
        'it\'s\\'
    """
    return _glue().hydra_quote(value, quote)


def _shell_override(key: str, value: str) -> str:
    r"""``key=value`` quoted for Hydra and then for a POSIX shell, as a user would type it.

    Examples:
        >>> print(_shell_override("dataset.path", "/my data"))
        'dataset.path="/my data"'
        >>> print(_shell_override("dataset.path", "/bob's data"))
        "dataset.path='/bob\'s data'"
    """
    import shlex

    if "'" not in value:
        return f"'{key}={hydra_quote(value, chr(34))}'"
    override = f"{key}={hydra_quote(value)}"
    if not re.search(r'[$`"\\!]', override.replace("\\'", "")):
        return f'"{override}"'
    return shlex.quote(override)


def _is_run_dir_argument(arg: str) -> bool:
    """``train``'s first argument names a run directory rather than an override.

    Auto-named run directories contain ``=`` (``runs/lunar_lander/mean/profile=smoke``), so
    an existing directory wins; a word without ``=``, or a path whose folder exists
    (``runs/lunar_lander/mean/profile=smok``, mistyped), is taken as a directory too.
    """
    if arg.startswith("-"):
        return False
    key = arg.split("=", 1)[0]
    return "=" not in arg or Path(arg).is_dir() or ("/" in key and Path(key).parent.is_dir())


def _train_args(args: list[str]) -> list[str]:
    """``train RUN_DIR [overrides]``: re-run that directory's overrides with ``resume=true``."""
    if not args or not _is_run_dir_argument(args[0]):
        return args
    from omegaconf import OmegaConf

    from torchrl_bv.experiment.errors import RunDirectoryError

    run_dir = Path(args[0])
    overrides_file = run_dir / ".hydra" / "overrides.yaml"
    if not overrides_file.is_file():
        raise RunDirectoryError(
            f"{run_dir}: not a torchrl-bv run directory (no .hydra/overrides.yaml); "
            "arguments of `train` are key=value overrides or a run directory."
        )
    try:
        saved = [str(o) for o in OmegaConf.load(overrides_file)]
    except Exception as err:  # YAML errors of every kind, or not a list
        reason = " ".join(str(err).split())
        raise RunDirectoryError(
            f"{overrides_file}: not a readable list of overrides ({reason})."
        ) from None
    saved = [o for o in saved if not o.split("=", 1)[0].lstrip("+~").startswith("resume")]
    return [
        *saved,
        "resume=true",
        f"hydra.run.dir={hydra_quote(str(run_dir.resolve()))}",
        *args[1:],
    ]


_INSPECT_FLAGS = (  # Hydra's flags that show something instead of running
    *("--cfg", "-c", "--info", "-i"),
    *("--help", "-h", "--hydra-help", "--shell-completion"),
)


def _sweep_args(args: list[str]) -> list[str]:
    """Multirun with local parallel processes unless a launcher is named; resume by default.

    The added overrides go before the first of the user's (after flags such as ``--help``),
    so that the overrides stay one group for Hydra's parser; ``--help`` shows the sweep's
    help (``hydra/help=sweep``) and ``--hydra-help``, which composes no run configuration,
    gets no ``resume=true``.

    Examples:
        >>> _sweep_args(["seed=0,1", "hydra/launcher=basic"])
        ['--multirun', 'resume=true', 'seed=0,1', 'hydra/launcher=basic']
        >>> _sweep_args(["--hydra-help", "hydra/launcher=basic"])
        ['--hydra-help', 'hydra/launcher=basic']
    """
    flags = [a for a in args if a in _INSPECT_FLAGS]
    extra = [] if flags else ["--multirun"]
    named = any(a.split("=", 1)[0].lstrip("+") == "hydra/launcher" for a in args)
    if not named and has_module("hydra_plugins.hydra_joblib_launcher"):
        extra.append("hydra/launcher=local")
    if any(f in ("--help", "-h") for f in flags):
        extra.append("hydra/help=sweep")
    if "--hydra-help" not in flags and not any(a.split("=", 1)[0] == "resume" for a in args):
        extra.append("resume=true")
    from torchrl_bv.experiment.errors import ConfigError

    launcher = next(
        (a.split("=", 1)[1] for a in args if a.split("=", 1)[0].lstrip("+") == "hydra/launcher"),
        None,
    )
    if launcher in _RECIPE_LAUNCHERS and not has_module(_RECIPE_LAUNCHERS[launcher][0]):
        plugin = _RECIPE_LAUNCHERS[launcher][1]
        raise ConfigError(
            f"launcher {launcher!r} is not installed: {_LAUNCHER_PLUGINS[plugin]} "
            "(hydra/launcher=local, ray_local, ray and slurm need a Hydra plugin)."
        )
    if launcher == "slurm" and not shutil.which("sbatch"):
        raise ConfigError(
            "hydra/launcher=slurm: no SLURM on this machine (sbatch is not on PATH); run the "
            "sweep from a login node of the cluster, or use hydra/launcher=local or ray_local."
        )
    first = next((i for i, a in enumerate(args) if not a.startswith("-") and "=" in a), len(args))
    if "--multirun" in extra:  # a flag: first, whatever the user's order
        return [extra[0], *args[:first], *extra[1:], *args[first:]]
    return [*args[:first], *extra, *args[first:]]


def _evaluate_args(args: list[str]) -> list[str]:
    """``evaluate DIR [overrides]``: the directory as the ``dir=`` override.

    Examples:
        >>> _evaluate_args(["runs/mine", "episodes=3"])
        ["dir='runs/mine'", 'episodes=3']
    """
    if not args or not _is_run_dir_argument(args[0]) or args[0].startswith("dir="):
        return args
    return [f"dir={hydra_quote(args[0])}", *args[1:]]


_COLLECT_OPTIONS = ("out", "size", "seed", "operator")


def _collect_args(args: list[str]) -> list[str]:
    """``collect ENV [--out DIR] ...``: shorthands for ``env=ENV out=DIR ...``.

    Examples:
        >>> _collect_args(["lunar_lander", "--out", "d", "--size=50", "--overwrite", "seed=1"])
        ['env=lunar_lander', 'out=d', 'size=50', 'overwrite=true', 'seed=1']
    """
    from torchrl_bv.experiment.errors import ConfigError

    args = list(args)
    if args and "=" not in args[0] and not args[0].startswith("-"):
        if args[0] not in ENV_CHOICES:
            raise ConfigError(
                f"unknown environment {args[0]!r}; expected one of {', '.join(ENV_CHOICES)}."
            )
        args[0] = f"env={args[0]}"
    out: list[str] = []
    while args:
        arg = args.pop(0)
        name, eq, value = arg[2:].partition("=")
        if arg == "--overwrite":
            out.append("overwrite=true")
        elif arg.startswith("--") and name in _COLLECT_OPTIONS:
            if not eq:
                if not args:
                    raise ConfigError(f"--{name}: expected a value (--{name} VALUE).")
                value = args.pop(0)
            out.append(f"{name}={value}")
        else:
            out.append(arg)
    return out


def _one_line_parser() -> type:
    """An ``argparse.ArgumentParser`` whose errors are one line, not the usage text."""
    import argparse

    class Parser(argparse.ArgumentParser):
        def error(self, message: str) -> None:
            self.exit(
                USER_ERROR_STATUS, f"{self.prog}: error: {message} (see {self.prog} --help)\n"
            )

    return Parser


def _report(args: list[str]) -> int:
    import argparse

    def positive_int(text: str) -> int:
        if not text.isdigit() or int(text) < 1:
            raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}")
        return int(text)

    parser = _one_line_parser()(
        prog=f"{PROG} report",
        description="PNG figures and a Markdown table (report.md) of a run or sweep directory.",
    )
    parser.add_argument("directory", help="a run directory or a sweep directory")
    parser.add_argument("--out", default=None, help="output directory (default: DIRECTORY/report)")
    parser.add_argument(
        "--last-epochs",
        type=positive_int,
        default=5,
        help="final epochs summarised by the box plots and tables (default: 5)",
    )
    ns = parser.parse_args(args)
    from torchrl_bv.report import make_report

    out = make_report(ns.directory, out_dir=ns.out, last_epochs=ns.last_epochs)
    print(f"report written to {out / 'report.md'}")
    return 0


def _tune(args: list[str]) -> int:
    from torchrl_bv.experiment.tune import TuneSettings, run_train_trial, tune

    defaults = TuneSettings()
    parser = _one_line_parser()(
        prog=f"{PROG} tune",
        description="Optuna's TPE sampler and median pruner over one fixed loss coefficient: "
        "every trial is a `torchrl-bv train` run (the key=value overrides) with the value "
        "fixed, scored by the mean val_meta of its final epochs. Resumable.",
    )
    parser.add_argument("directory", help="study directory (optuna.db, trial_<n>/, tune.json)")
    for flag, kind in (
        ("trials", int),
        ("param", str),
        ("low", float),
        ("high", float),
        ("sampler_seed", int),
        ("startup_trials", int),
        ("warmup_epochs", int),
        ("last_epochs", int),
    ):
        parser.add_argument(
            f"--{flag.replace('_', '-')}",
            type=kind,
            default=getattr(defaults, flag),
            help=f"(default: {getattr(defaults, flag)})",
        )
    ns, overrides = parser.parse_known_args(args)
    for arg in overrides:
        if arg.startswith("-") or "=" not in arg:
            parser.error(f"unrecognised argument {arg!r}; training settings are key=value")
    settings = TuneSettings(**{k: v for k, v in vars(ns).items() if k != "directory"})

    summary = tune(ns.directory, overrides, run_train_trial, settings, verbose=True)
    best = summary["best"]
    where = Path(ns.directory) / "tune.json"
    if best is None:
        print(f"no trial finished with a finite score; see {where}")
    else:
        print(
            f"best: {settings.param}={best[settings.param]:.6g}, val_meta={best['value']:.6g} "
            f"(trial {best['number']}); {summary['model_epochs']} model-epochs; {where}"
        )
    return 0


def _dispatch(argv: list[str]) -> int:
    command, args = argv[0], argv[1:]
    if command == "train":
        return _run_hydra("train", "train", _train_task, _train_args(args))
    if command == "sweep":
        return _run_hydra("sweep", "train", _train_task, _sweep_args(args))
    if command == "collect":
        return _run_hydra("collect", "collect", _collect_task, _collect_args(args))
    if command == "tune":
        return _tune(args)
    if command == "evaluate":
        return _run_hydra("evaluate", "evaluate", _evaluate_task, _evaluate_args(args))
    if command == "mbrl":
        return _mbrl(args)
    return _report(args)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``torchrl-bv``; returns the exit status.

    Args:
        argv (sequence of str, optional): the arguments after the program name; defaults to
            ``sys.argv[1:]``.
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(USAGE, end="")
        return 0 if argv else USER_ERROR_STATUS
    if argv[0] == "--version":
        from torchrl_bv import __version__

        print(f"{PROG} {__version__}")
        return 0
    if argv[0] not in COMMANDS:
        print(
            f"{PROG}: error: unknown command {argv[0]!r}; expected one of {', '.join(COMMANDS)}",
            file=sys.stderr,
        )
        return USER_ERROR_STATUS
    glue = _glue()
    user_errors = glue.user_error_types()
    debug = os.environ.get("HYDRA_FULL_ERROR") == "1"  # the user asked for tracebacks
    try:
        with _sigterm_as_interrupt():
            return _dispatch(argv)
    except glue.UserAbort as abort:
        if debug:
            raise abort.error from None
        where = f"{abort.job}: " if abort.job else ""
        print(f"{PROG} {argv[0]}: error: {where}{_one_line(abort.error)}", file=sys.stderr)
        return getattr(abort.error, "exit_status", USER_ERROR_STATUS)
    except user_errors as err:
        if debug:
            raise
        print(f"{PROG} {argv[0]}: error: {_one_line(err)}", file=sys.stderr)
        return getattr(err, "exit_status", USER_ERROR_STATUS)
    except KeyboardInterrupt as stop:
        terminated = isinstance(stop, _Terminated)
        how = "terminated (SIGTERM)" if terminated else "interrupted"
        print(f"{PROG} {argv[0]}: {how}; {_INTERRUPTED[argv[0]]}", file=sys.stderr)
        return 128 + signal.SIGTERM if terminated else 130
    except SystemExit as exc:  # argparse and Hydra's own flag errors
        return exc.code if isinstance(exc.code, int) else USER_ERROR_STATUS


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
