"""`pacnav-sim tune`: a parameter search over the onboard config with Optuna's TPE sampler.

What is searched: the keys that declare `search=(lo, hi)` in their `param(...)`, in the config sections
that are the navigator's own (`NavigatorEntry.sections` of the registry: planner and tracker for PACNav,
`[boids]` or `[couzin]` for a baseline, so that one budget tunes each), or the subset `--keys` names.
Integer keys are searched as integers; booleans are never searched.

Each trial flies `--runs-per-trial` episodes per scenario on the training seeds (`--train-seeds` on) and
scores them with `objective_value`: success first, then time to goal. The first trial of a new study is
the starting config itself (the defaults), so the best is never worse than it on the training seeds.
The best trial is then flown, with the defaults, on validation seeds that no trial has seen, and both
success rates are printed with their Wilson 95 % intervals; the best is written as an onboard config
(only the keys that differ from the built-in defaults). A study lives in its storage (`--storage`,
e.g. sqlite): the same `--study-name` continues it, with the same scenarios, controller, keys, training
seeds and runs per trial, or is refused.
"""

from __future__ import annotations

import contextlib
import dataclasses
import difflib
import json
import signal
import sys
import time
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import optuna
import sqlalchemy.exc
import tomli_w

from pacnav_onboard.config.schema import SettingsError, replace_from_mapping, to_mapping
from pacnav_onboard.config.settings import OnboardConfig, load_config
from pacnav_onboard.core.planning.navigators import NAVIGATORS

from .metrics import wilson_interval
from .executor import Backend, Outcome, backend, batch, execute, report
from .runner import controller_name
from .scenario import Scenario, load_scenario

SOURCE = "pacnav-sim tune"


@dataclass(frozen=True)
class SearchKey:
    """One searched key: its dotted path in the onboard config and the range tried."""

    key: str          # e.g. "planner.switching_margin"
    integer: bool
    low: float
    high: float


def search_space(sections: Sequence[str], config_type: type = OnboardConfig) -> tuple[SearchKey, ...]:
    """Every key of `sections` (top-level sections of `config_type`) that declares a search range, in
    declaration order. A range on a key that is neither a number nor an integer (a boolean, a string) is
    a mistake in the declarations and raises TypeError."""
    section_types = typing.get_type_hints(config_type)
    space = []
    for section in sections:
        cls = section_types[section]
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            search = f.metadata.get("search")
            if search is None:
                continue
            key, kind = f"{section}.{f.name}", hints[f.name]
            if kind not in (int, float):
                raise TypeError(f"{key}: only numbers and integers can be searched, not {kind!r}")
            low, high = search
            if low >= high or (kind is int and not (isinstance(low, int) and isinstance(high, int))):
                raise TypeError(f"{key}: bad search range {search!r}")
            space.append(SearchKey(key, kind is int, low, high))
    return tuple(space)


def restrict(space: Sequence[SearchKey], keys: Sequence[str] | None) -> tuple[SearchKey, ...]:
    """The keys of `space` that `keys` (the --keys flag) names, or all of them when it is None; an
    unknown or unsearched key raises `SettingsError` naming it."""
    if keys is None:
        return tuple(space)
    known = {k.key: k for k in space}
    errors = []
    for key in keys:
        if key not in known:
            close = difflib.get_close_matches(key, known, n=1)
            hint = f"did you mean '{close[0]}'?" if close else f"searched keys: {', '.join(known) or 'none'}"
            errors.append(f"--keys {key}: not a searched key of this controller ({hint})")
    if errors:
        raise SettingsError(errors, SOURCE)
    return tuple(known[key] for key in dict.fromkeys(keys))


def configure(base: OnboardConfig, params: Mapping[str, Any]) -> OnboardConfig:
    """`base` with the dotted keys of `params` set, validated like a config file (so a combination that
    breaks a cross-field rule raises `SettingsError`)."""
    overrides: dict[str, dict[str, Any]] = {}
    for key, value in params.items():
        section, name = key.split(".")
        overrides.setdefault(section, {})[name] = value
    return replace_from_mapping(base, overrides)


def value_of(config: OnboardConfig, key: str) -> Any:
    """The value of a dotted key ("planner.switching_margin") in `config`."""
    section, name = key.split(".")
    return getattr(getattr(config, section), name)


def objective_value(successes: int, runs: int, mean_time_fraction: float) -> float:
    """Success first, then time to goal: the success rate, less the mean time to goal of the successful
    runs as a fraction of the timeout (1 when none succeeded) divided by runs + 1. That penalty is below
    one run's step 1/runs of the success rate, so one more run at the goal always scores higher, and
    among trials with equal success the quicker swarm does."""
    return successes / runs - mean_time_fraction / (runs + 1)


@dataclass(frozen=True)
class Evaluation:
    """A config flown on every scenario: the metrics JSON of each (`executor.report`), and the pooled score."""

    metrics: tuple[dict, ...]
    timeouts_s: tuple[float, ...]

    @property
    def successes(self) -> int:
        return sum(run["success"] for m in self.metrics for run in m["per_run"])

    @property
    def runs(self) -> int:
        return sum(m["runs"] for m in self.metrics)

    @property
    def mean_time_fraction(self) -> float:
        """Mean time to goal of the successful runs as a fraction of their scenario's timeout; 1 if none."""
        fractions = [run["time_to_goal_s"] / timeout for m, timeout in zip(self.metrics, self.timeouts_s)
                     for run in m["per_run"] if run["success"]]
        return float(np.mean(fractions)) if fractions else 1.0

    @property
    def value(self) -> float:
        return objective_value(self.successes, self.runs, self.mean_time_fraction)

    def scenario(self, i: int) -> Evaluation:
        """The runs of scenario `i` alone."""
        return Evaluation(self.metrics[i:i + 1], self.timeouts_s[i:i + 1])

    def success(self) -> str:
        """The success rate with its Wilson 95 % interval."""
        lo, hi = wilson_interval(self.successes, self.runs)
        return f"{self.successes / self.runs:.0%} [{lo:.0%}, {hi:.0%}]"

    def median_time(self) -> str:
        times = [run["time_to_goal_s"] for m in self.metrics for run in m["per_run"] if run["success"]]
        return f"{np.median(times):.1f} s" if times else "-"

    def row(self, scenario: str, label: str) -> str:
        """A Markdown table row: success with its Wilson interval, median time to goal, collisions."""
        collisions = [sum(m["collisions"][kind] for m in self.metrics) for kind in ("uav_uav", "uav_tree")]
        return (f"| {scenario} | {label} | {self.success()} | {self.median_time()} | "
                f"{collisions[0]} / {collisions[1]} |")


def evaluate(scenarios: Sequence[Scenario], config: OnboardConfig, controller: str, seed: int, runs: int,
             where: Backend) -> Evaluation:
    """Fly `config` on seeds seed … seed+runs−1 of every scenario, all of them through one `execute`;
    an interruption is re-raised once the workers have stopped."""
    batches = [batch(s, runs, seed, controller, config) for s in scenarios]
    outcome = execute([e for b in batches for e in b], where, progress=False)
    if outcome.interrupted:
        raise KeyboardInterrupt
    metrics = tuple(report(Outcome(b, outcome.summaries[i * runs:(i + 1) * runs], False, outcome.wall_time_s), seed)
                    for i, b in enumerate(batches))
    return Evaluation(metrics, tuple(s.run.timeout_s for s in scenarios))


def changed_keys(config: OnboardConfig, reference: OnboardConfig = OnboardConfig()) -> dict:
    """The keys of `config` whose values differ from `reference`'s, as a nested TOML mapping."""
    def diff(a: dict, b: dict) -> dict:
        out = {}
        for key, value in a.items():
            if isinstance(value, dict):
                if inner := diff(value, b.get(key, {})):
                    out[key] = inner
            elif b.get(key) != value:
                out[key] = value
        return out
    return diff(to_mapping(config), to_mapping(reference))


def best_toml(config: OnboardConfig, header: str) -> str:
    """An onboard config document (loadable by --config) of the keys that differ from the built-in
    defaults, under a comment header."""
    comments = "".join(f"# {line}".rstrip() + "\n" for line in header.splitlines())
    return comments + "\n" + tomli_w.dumps(changed_keys(config))


# --------------------------------------------------------------------------------------------------
# the command


def _study_attributes(scenarios: Sequence[Scenario], controller: str, space: Sequence[SearchKey], args,
                      base: OnboardConfig) -> dict[str, Any]:
    """What makes the trials of a study comparable; a study is continued only with the same values.
    JSON round-tripped, as the storage keeps them."""
    return json.loads(json.dumps({
        "--scenario": [to_mapping(s) for s in scenarios], "--controller": controller,
        "--keys": [k.key for k in space], "--train-seeds": args.train_seeds,
        "--runs-per-trial": args.runs_per_trial, "--config": to_mapping(base)}))


def _check_flags(args) -> list[str]:
    errors = []
    for flag, value, least in (("--trials", args.trials, 1), ("--runs-per-trial", args.runs_per_trial, 1),
                               ("--validation-runs", args.validation_runs, 1), ("--workers", args.workers, 0)):
        if value < least:
            errors.append(f"{flag}: must be >= {least}, got {value}")
    train = range(args.train_seeds, args.train_seeds + args.runs_per_trial)
    validation = range(args.validation_seed, args.validation_seed + args.validation_runs)
    if train and validation and max(train.start, validation.start) < min(train.stop, validation.stop):
        errors.append(f"--validation-seed: seeds {validation.start}-{validation.stop - 1} overlap the training "
                      f"seeds {train.start}-{train.stop - 1}")
    if not args.storage.strip():
        errors.append("--storage: empty URL (e.g. sqlite:///out/tune.db)")
    return errors


def _controller(scenarios: Sequence[Scenario], args, base: OnboardConfig) -> str:
    names = {s.name: controller_name(s, args.controller, base) for s in scenarios}
    if len(set(names.values())) > 1:
        listed = ", ".join(f"{s}: {c}" for s, c in names.items())
        raise SettingsError([f"--controller: the scenarios fly different controllers ({listed}); choose one"],
                            SOURCE)
    return next(iter(names.values()))


def _open_study(args, study_name: str, attributes: dict[str, Any], sampler_seed: int) -> optuna.Study:
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    try:
        study = optuna.create_study(study_name=study_name, storage=args.storage, direction="maximize",
                                    load_if_exists=True)
    except (ValueError, ImportError, sqlalchemy.exc.SQLAlchemyError) as exc:
        raise SettingsError([f"--storage {args.storage}: {exc}"], SOURCE) from None
    stored = study.user_attrs
    if stored:
        errors = [f"--study-name {study_name}: the study in {args.storage} was made with another {flag}; "
                  f"continue it with the same one or give another --study-name"
                  for flag, value in attributes.items() if stored.get(flag) != value]
        if errors:
            raise SettingsError(errors, SOURCE)
    else:
        for flag, value in attributes.items():
            study.set_user_attr(flag, value)
    # Seeded by the trials already there too, so that a continued study draws new points rather than
    # the ones its first invocation drew, and the same commands always give the same study.
    study.sampler = optuna.samplers.TPESampler(seed=sampler_seed + len(study.trials))
    return study


def _seeds(first: int, count: int) -> str:
    return str(first) if count == 1 else f"{first}-{first + count - 1}"


def _verdict(best: Evaluation, defaults: Evaluation) -> str:
    (b_lo, b_hi), (d_lo, d_hi) = (wilson_interval(e.successes, e.runs) for e in (best, defaults))
    if b_lo <= d_hi and d_lo <= b_hi:
        return "the 95 % intervals overlap: no difference in success shown"
    better = "better" if best.successes / best.runs > defaults.successes / defaults.runs else "worse"
    return f"the 95 % intervals do not overlap: the best is {better} than the defaults"


class _BetweenTrials:
    """Ctrl-C and SIGTERM during a study: inside a trial's evaluation (`raising`) they raise
    KeyboardInterrupt, which stops the workers and fails that trial, as Optuna expects of an objective;
    in Optuna's own bookkeeping between trials, which an exception would leave half-written, they ask the
    study to stop after it."""

    def __init__(self, study: optuna.Study) -> None:
        self.study, self.requested, self._raising, self._previous = study, False, False, {}

    def _handler(self, signum, frame) -> None:
        self.requested = True
        if self._raising:
            raise KeyboardInterrupt
        self.study.stop()

    @contextlib.contextmanager
    def raising(self):
        if self.requested:   # asked between trials: no new evaluation starts
            raise KeyboardInterrupt
        self._raising = True
        try:
            yield
        finally:
            self._raising = False

    def __enter__(self) -> None:
        self._previous = {s: signal.signal(s, self._handler) for s in (signal.SIGINT, signal.SIGTERM)}

    def __exit__(self, *exc) -> None:
        for s, handler in self._previous.items():
            signal.signal(s, handler)


def run_tune(args) -> int:
    """The `pacnav-sim tune` command (arguments as `sim_bridge.cli` parses them)."""
    errors = _check_flags(args)
    if errors:
        raise SettingsError(errors, SOURCE)
    scenarios = [load_scenario(path) for path in args.scenario]
    base = load_config(args.config) if args.config else OnboardConfig()
    controller = _controller(scenarios, args, base)
    entry = NAVIGATORS[controller]
    space = restrict(search_space(entry.sections), args.keys)
    if not space:
        raise SettingsError([f"--controller {controller}: nothing to search (its own config sections: "
                             f"{', '.join(entry.sections) or 'none'})"], SOURCE)
    base = dataclasses.replace(base, planner=dataclasses.replace(base.planner, navigator=controller))
    where = backend(args.workers, args.scheduler)
    study_name = args.study_name or "+".join(s.name for s in scenarios) + "-" + controller
    study = _open_study(args, study_name, _study_attributes(scenarios, controller, space, args, base),
                        args.sampler_seed)
    earlier = len(study.trials)
    earlier_complete = len(study.get_trials(states=(optuna.trial.TrialState.COMPLETE,)))
    if not earlier:
        study.enqueue_trial({k.key: value_of(base, k.key) for k in space}, user_attrs={"defaults": True})
    train_seeds = _seeds(args.train_seeds, args.runs_per_trial)
    print(f"study {study_name!r} in {args.storage}: {earlier} trial(s) so far; {controller} on "
          f"{', '.join(s.name for s in scenarios)}, training seeds {train_seeds}, searching "
          f"{', '.join(k.key for k in space)}", flush=True)

    def objective(trial: optuna.Trial) -> float:
        try:
            with interrupts.raising():
                return flown(trial)
        except KeyboardInterrupt:
            # a failed trial would be logged with its traceback; an interrupted one is pruned, and the
            # study stops after it
            study.stop()
            raise optuna.TrialPruned("interrupted") from None

    def flown(trial: optuna.Trial) -> float:
        params = {k.key: trial.suggest_int(k.key, int(k.low), int(k.high)) if k.integer
                  else trial.suggest_float(k.key, k.low, k.high) for k in space}
        try:
            config = configure(base, params)
        except SettingsError as exc:
            print(f"trial {trial.number}: not flown, {'; '.join(exc.errors)}", flush=True)
            raise optuna.TrialPruned() from None
        started = time.perf_counter()
        e = evaluate(scenarios, config, controller, args.train_seeds, args.runs_per_trial, where)
        trial.set_user_attr("successes", e.successes)
        trial.set_user_attr("runs", e.runs)
        trial.set_user_attr("mean_time_fraction", e.mean_time_fraction)
        label = " (defaults)" if trial.user_attrs.get("defaults") else ""
        print(f"trial {trial.number}{label}: success {e.successes}/{e.runs}, median time to goal "
              f"{e.median_time()}, value {e.value:.4f} ({time.perf_counter() - started:.0f} s)", flush=True)
        return e.value

    interrupts = _BetweenTrials(study)
    try:
        with interrupts:
            study.optimize(objective, n_trials=args.trials)
    except KeyboardInterrupt:
        interrupts.requested = True
    if interrupts.requested:
        done = len(study.get_trials(states=(optuna.trial.TrialState.COMPLETE,))) - earlier_complete
        print(f"interrupted: {done} of {args.trials} trials finished; they are kept in {args.storage}, and the "
              "same command continues the study", file=sys.stderr, flush=True)
        return 130
    complete = study.get_trials(states=(optuna.trial.TrialState.COMPLETE,))
    if not complete:
        raise SettingsError([f"--study-name {study_name}: no trial completed"], SOURCE)
    best = study.best_trial
    best_config = configure(base, best.params)

    validation_seeds = _seeds(args.validation_seed, args.validation_runs)
    default_eval = evaluate(scenarios, base, controller, args.validation_seed, args.validation_runs, where)
    best_eval = (default_eval if best_config == base else
                 evaluate(scenarios, best_config, controller, args.validation_seed, args.validation_runs, where))
    label = f"best (trial {best.number})"
    print(f"\nbest: trial {best.number} of {len(study.trials)}, value {best.value:.4f} on the training seeds "
          f"(success {best.user_attrs['successes']}/{best.user_attrs['runs']})")
    for key in (k.key for k in space):
        if value_of(best_config, key) != value_of(base, key):
            print(f"  {key} = {value_of(best_config, key):.6g}   (default {value_of(base, key):.6g})")
    print(f"\nvalidation: {args.validation_runs} runs per scenario, seeds {validation_seeds}\n")
    print("| scenario | config | success [95 % CI] | median time to goal | collisions UAV-UAV / UAV-tree |")
    print("|---|---|---|---:|---:|")
    for i, scenario in enumerate(scenarios):
        print(default_eval.scenario(i).row(scenario.name, "defaults"))
        print(best_eval.scenario(i).row(scenario.name, label))
    if len(scenarios) > 1:
        print(default_eval.row("all", "defaults"))
        print(best_eval.row("all", label))
    print(f"\n{_verdict(best_eval, default_eval)}")

    header = (f"pacnav-sim tune: study {study_name!r} ({args.storage}), best of {len(study.trials)} trials: "
              f"trial {best.number}\n"
              f"controller {controller} on {', '.join(s.name for s in scenarios)}; searched "
              f"{', '.join(k.key for k in space)}\n"
              f"training seeds {train_seeds} per scenario: value {best.value:.4f}, success "
              f"{best.user_attrs['successes']}/{best.user_attrs['runs']}\n"
              f"validation seeds {validation_seeds} per scenario: success "
              f"{best_eval.success()}, defaults {default_eval.success()}\n"
              "Only the keys that differ from the built-in defaults; use with --config.")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(best_toml(best_config, header))
    print(f"wrote {out}")
    return 0
