"""`lisan-sweep`: run a grid of lisan-train trials on Ray, and continue it when started again."""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Sequence

from . import command_parser, count, flag_hints, real, run_main
from lisan_deploy.errors import LisanError, shorten

from . import parse_seeds

from lisan_deploy.training.sweep import (Grid, NoSweepYet, OtherSeedBatching, OtherTrials, Task, check_trials,
                                         make_tasks,
                                        open_sweep, read_status, save_sweep, write_status)


def build_parser() -> argparse.ArgumentParser:
    p = command_parser(
        "lisan-sweep",
        "Train a grid of lisan-train runs (environments x presets x seeds x any other flag) on Ray: "
        "one trial per core of a local Ray by default, or on an existing Ray cluster. Each trial is a "
        "lisan-train run directory SWEEP_DIR/<env>/<model>/s<seed>. Started again on the same "
        "directory, the sweep skips finished trials and resumes interrupted ones from resume.pt.",
        "lisan-sweep runs/table2 --env hopper --preset lisan popsan dan --seeds 0-1 --set steps=300000",
        "lisan-sweep runs/codings --env hopper --preset lisan --seeds 0-4 --axis coding=pop-det,pop-poisson",
        "lisan-sweep runs/table2 --grid examples/sweeps/table2-hopper.toml",
        "lisan-sweep runs/table2                       # continue the sweep stored there")
    p.add_argument("sweep_dir", help="the sweep's directory (holds sweep.json and one run directory per trial)")
    p.add_argument("--grid", metavar="FILE", help="the grid as a TOML or JSON file (see training/sweep.py); the "
                                                  "flags below extend or override it")
    p.add_argument("--env", nargs="+", default=None, help="environments (short names or Gymnasium ids)")
    p.add_argument("--preset", nargs="+", default=None, help="actor presets")
    p.add_argument("--seeds", default=None, help="seeds: a range 0-9 or a list 0,3,5")
    p.add_argument("--set", action="append", default=[], metavar="FLAG=VALUE",
                   help="a lisan-train flag for every trial (steps=300000, actor-lr=1e-4, hidden=64 64, "
                        "no-obs-norm=true); repeatable")
    p.add_argument("--axis", action="append", default=[], metavar="FLAG=V1,V2",
                   help="another grid axis: a lisan-train flag and its comma-separated values; repeatable")
    p.add_argument("--batch-seeds", action="store_true",
                   help="train each configuration's seeds together in one process (lisan-train --seeds: one "
                        "task per configuration, its networks batched) instead of one task per seed")
    p.add_argument("--extend", action="store_true",
                   help="add this grid's trials to the sweep already in SWEEP_DIR (otherwise a different grid "
                        "is refused)")
    p.add_argument("--address", default=None,
                   help="an existing Ray cluster: from one of its nodes its GCS address (host:6379) or auto, from "
                        "elsewhere ray://host:10001 (Ray Client: pip install 'ray[client]'); SWEEP_DIR must be a path "
                        "every node sees, with lisan-deploy installed on each. Default: a local Ray on this machine")
    p.add_argument("--cpus", type=count(1), default=None,
                   help="local Ray: CPUs it may use (default: all of this machine's)")
    p.add_argument("--cpus-per-trial", type=count(1), default=1,
                   help="CPUs each trial reserves (and its torch threads, unless the grid sets threads)")
    p.add_argument("--refresh", type=real(0.1), default=None,
                   help="seconds between progress tables (default 5 on a terminal, 60 otherwise)")
    p.add_argument("--quiet", action="store_true", help="no progress table; only the final summary")
    return p


def value_of(text: str):
    """A --set/--axis value as the grid file would hold it: int, float, bool, list (spaces) or string."""
    if " " in text.strip():
        return [value_of(t) for t in text.split()]
    if text.lower() in ("true", "false"):
        return text.lower() == "true"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def split_assignment(text: str, flag: str) -> tuple[str, str]:
    name, eq, value = text.partition("=")
    if not eq or not name.strip():
        raise LisanError(f"{flag} {text!r}: write FLAG=VALUE (a lisan-train flag without its --)")
    return name.strip().lstrip("-"), value


def grid_from_args(args) -> Grid | None:
    d: dict = {}
    if args.grid:
        d = Grid.from_file(args.grid).to_dict()
    for key, value in (("envs", args.env), ("presets", args.preset), ("seeds", args.seeds)):
        if value is not None:
            d[key] = parse_seeds(value) if key == "seeds" else value
    for text in args.set:
        name, value = split_assignment(text, "--set")
        d.setdefault("flags", {})[name] = value_of(value)
    for text in args.axis:
        name, values = split_assignment(text, "--axis")
        d.setdefault("axes", {})[name] = [value_of(v) for v in values.split(",")]
    if not d:
        return None
    if args.batch_seeds:
        d["batch_seeds"] = True
    d.setdefault("flags", {}).setdefault("threads", args.cpus_per_trial)
    return Grid.from_dict(d, args.grid or "the grid")


# -- the progress table ------------------------------------------------------------------------------
def fmt(value, spec: str) -> str:
    return "" if value is None else format(value, spec)


def progress_table(trials: list[Task], sweep_dir: Path, totals: dict[str, int] | None = None,
                   at_a_time: int | None = None) -> str:
    """One line per trial; with `totals` (each trial's steps) and `at_a_time` (trials in parallel), a
    last line estimating the time left."""
    width = max(len(t.name) for t in trials)
    lines = [f"{'trial':<{width}}  {'state':<8} {'step':>9} {'of':>9} {'last eval':>10} {'best eval':>10} "
             f"{'steps/s':>8}"]
    statuses = [read_status(sweep_dir / t.name) for t in trials]
    for t, s in zip(trials, statuses):
        lines.append(f"{t.name:<{width}}  {s['state']:<8} {fmt(s.get('step'), 'd'):>9} {fmt(s.get('total'), 'd'):>9} "
                     f"{fmt(s.get('last'), '.1f'):>10} {fmt(s.get('best'), '.1f'):>10} "
                     f"{fmt(s.get('steps_per_s'), '.1f'):>8}")
    if totals and at_a_time:
        left = time_left(trials, statuses, totals, at_a_time)
        if left is not None:
            lines.append(left)
    return "\n".join(lines)


RATE_AFTER_S = 30.0  # a trial's steps/s counts for the estimate once it has trained this long


def measured_rate(status: dict) -> float | None:
    """A status's steps/s where it is a measurement: steps trained, for RATE_AFTER_S at least (a trial's
    first seconds, its random-action warm-up without updates, are no guide to the rest)."""
    rate = status.get("steps_per_s")
    if not rate:
        return None
    elapsed = status.get("elapsed_s")
    return rate if elapsed is None or elapsed >= RATE_AFTER_S or status["state"] == "done" else None


def duration(seconds: float) -> str:
    """`2.3 h` from an hour on, `25 min` below it (at least `1 min`)."""
    return f"{seconds / 3600:.1f} h" if seconds >= 3600 else f"{max(1, round(seconds / 60))} min"


def time_left(trials: list[Task], statuses: list[dict], totals: dict[str, int], at_a_time: int) -> str | None:
    """`N steps left in M trials, about 2.3 h (or 25 min) ...`: the steps left at the running trials' median
    measured rate (every measured trial's where none runs), `at_a_time` trials at once. None with nothing
    measured yet."""
    left = [totals[t.name] - (s.get("step") or 0) for t, s in zip(trials, statuses)
            if s["state"] != "done" and t.name in totals]
    left = [steps for steps in left if steps > 0]
    running = [r for s in statuses if s["state"] == "running" and (r := measured_rate(s))]
    rates = running or [r for s in statuses if (r := measured_rate(s))]
    if not left or not rates:
        return None
    rate, parallel = statistics.median(rates), min(at_a_time, len(left))
    seconds = sum(left) / rate / parallel
    return (f"{sum(left):,} steps left in {len(left)} trial{'s' * (len(left) > 1)}: about {duration(seconds)} at "
            f"{rate:.0f} steps/s a trial, {parallel} at a time (an estimate)")


class Display:
    """The table redrawn in place on a terminal, printed anew elsewhere (a log file)."""

    def __init__(self, quiet: bool, refresh: float | None):
        self.tty = sys.stderr.isatty()
        self.quiet = quiet
        self.refresh = refresh if refresh is not None else (5.0 if self.tty else 60.0)
        self.lines = 0
        self.shown = -float("inf")

    def show(self, table, force: bool = False) -> None:
        """`table`: a function returning the table, called only when it is shown (it reads every status)."""
        if self.quiet or (not force and time.monotonic() - self.shown < self.refresh):
            return
        self.shown = time.monotonic()
        table = table()
        if self.tty and self.lines:
            sys.stderr.write(f"\x1b[{self.lines}F\x1b[J")  # back to the table's first line, clear below
        sys.stderr.write(table + "\n" + ("" if self.tty else "\n"))
        sys.stderr.flush()
        self.lines = table.count("\n") + 1


# -- running -----------------------------------------------------------------------------------------
CONNECT_TIMEOUT_S = 5.0  # how long --address may take to accept a TCP connection


def check_address(address: str | None) -> None:
    """Refuse an --address that cannot work, in one line and before anything is written: a ray:// address
    without Ray Client's package, a malformed one, or one where nothing accepts a connection within
    CONNECT_TIMEOUT_S (Ray itself would wait for it without end)."""
    if address is None or address in ("auto", "local"):
        return
    import importlib.util
    import socket

    client = address.startswith("ray://")
    if client and importlib.util.find_spec("grpc") is None:
        raise LisanError(f"--address {address}: a ray:// address needs Ray Client, which plain ray lacks: "
                         "pip install 'ray[client]' (or, on a node of the cluster, give its GCS address "
                         "host:6379 or auto)")
    host, colon, port = address.removeprefix("ray://").rpartition(":")
    host = host.strip("[]")  # [::1]:6379
    if not colon or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise LisanError(f"--address {address}: write host:port (a GCS address, e.g. 10.0.0.1:6379), "
                         "ray://host:port or auto")
    try:
        socket.create_connection((host, int(port)), timeout=CONNECT_TIMEOUT_S).close()
    except socket.timeout:
        raise LisanError(f"--address {address}: no answer within {CONNECT_TIMEOUT_S:g} s; is a Ray cluster "
                         "running there (ray start --head) and reachable from here?") from None
    except OSError as exc:
        raise LisanError(f"--address {address}: cannot connect ({exc.strerror or exc}); is a Ray cluster running "
                         "there (ray start --head)?") from None


def start_ray(args):
    try:
        import ray
    except ImportError:
        raise LisanError("lisan-sweep needs Ray: pip install 'lisan-deploy[sweep]'") from None
    os.environ.setdefault("RAY_DEDUP_LOGS", "0")
    kwargs = dict(include_dashboard=False, log_to_driver=False, logging_level="ERROR")
    try:
        if args.address:
            # Ray retries a cluster that does not answer for about 20 attempts of 40 s: 2 attempts, unless set.
            os.environ.setdefault("RAY_gcs_server_port_wait_time_s", "2")
            ray.init(address=args.address, **kwargs)
        else:
            # A small object store: the trials exchange only their summaries.
            ray.init(num_cpus=args.cpus or os.cpu_count(), object_store_memory=100 * 2**20, **kwargs)
    except (ConnectionError, ValueError, RuntimeError, TimeoutError) as exc:
        where = f"the Ray cluster at {args.address}" if args.address else "a local Ray"
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise LisanError(f"cannot start or join {where}: {shorten(first, 300)}") from None
    return ray


def failure_line(exc: BaseException) -> str:
    """One line for a trial that raised: the trial's own exception where Ray wraps it."""
    cause = getattr(exc, "cause", None) or exc
    text = (str(cause).strip().splitlines() or [""])[0]
    return shorten(f"{type(cause).__name__}: {text}", 200)


def mark_interrupted(sweep_dir: Path, tasks: list[Task]) -> None:
    """Every trial still `running` once the sweep is stopped (Ctrl-C, SIGTERM) is `interrupted`: its workers
    are gone, and the next lisan-sweep resumes it from its resume.pt."""
    for t in tasks:
        status = read_status(sweep_dir / t.name)
        if status["state"] == "running":
            try:
                write_status(sweep_dir / t.name, **dict(status, state="interrupted"))
            except (OSError, LisanError):
                pass


def _interrupt(signum, frame):
    raise KeyboardInterrupt


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    check_address(args.address)
    sweep_dir = Path(args.sweep_dir)
    grid = grid_from_args(args)
    with flag_hints({NoSweepYet: lambda exc: f"{exc} (--grid FILE, or --env/--preset/--seeds)",
                     OtherSeedBatching: lambda exc: f"{exc} (--batch-seeds; lisan-sweep {sweep_dir} alone "
                                                    "continues it)",
                     OtherTrials: lambda exc: f"{exc} (--extend)"}):
        grid, all_trials = open_sweep(sweep_dir, grid, args.extend)
    trials = make_tasks(all_trials, grid.batch_seeds)
    totals = check_trials(trials, sweep_dir)
    pending = [t for t in trials if read_status(sweep_dir / t.name)["state"] != "done"]
    # Ray first: a cluster that cannot be joined leaves no sweep folder behind.
    ray = start_ray(args) if pending else None
    save_sweep(sweep_dir, grid, all_trials)
    # Seed by seed: a sweep cut short has every model at its first seeds rather than some at all of theirs.
    seed_rank = {s: i for i, s in enumerate(grid.seeds)}
    pending.sort(key=lambda t: seed_rank.get(t.trials[0].seed, len(seed_rank)))
    what = "tasks (each a configuration, its seeds batched)" if grid.batch_seeds else "trials"
    print(f"lisan-sweep: {len(trials)} {what} in {sweep_dir}: {len(trials) - len(pending)} done, "
          f"{len(pending)} to run", file=sys.stderr)
    display = Display(args.quiet, args.refresh)
    failures: dict[str, str] = {}
    if pending:
        import signal

        # `kill` (a scheduler's stop) ends the sweep as Ctrl-C does; set after Ray's own handler.
        signal.signal(signal.SIGTERM, _interrupt)
        from lisan_deploy.training.sweep import run_task

        remote = ray.remote(num_cpus=args.cpus_per_trial, max_retries=0)(run_task)
        at_a_time = max(1, int(ray.cluster_resources().get("CPU", 1) // args.cpus_per_trial))
        for t in pending:  # an earlier sweep's failed or cut trial: pending again until it starts
            status = read_status(sweep_dir / t.name)
            if status["state"] in ("failed", "running", "interrupted"):  # running: a driver that died left it
                try:
                    write_status(sweep_dir / t.name, **dict(status, state="pending"))
                except (OSError, LisanError):
                    pass
        refs = {remote.remote(t.to_dict(), str(sweep_dir / t.name)): t for t in pending}
        try:
            while refs:
                done, _ = ray.wait(list(refs), num_returns=1, timeout=1.0)
                for ref in done:
                    trial = refs.pop(ref)
                    try:
                        ray.get(ref)
                    except Exception as exc:  # one trial's failure stops no other
                        failures[trial.name] = failure_line(exc)
                        status = dict(read_status(sweep_dir / trial.name), state="failed", error=failures[trial.name])
                        try:
                            write_status(sweep_dir / trial.name, **status)
                        except (OSError, LisanError):  # its directory is what failed
                            pass
                display.show(lambda: progress_table(trials, sweep_dir, totals, at_a_time), force=bool(done))
        except KeyboardInterrupt:
            ray.shutdown()
            mark_interrupted(sweep_dir, pending)
            print(f"lisan-sweep: interrupted; start it again (lisan-sweep {sweep_dir}) to resume", file=sys.stderr)
            return 130
        ray.shutdown()
    elif not args.quiet:
        display.show(lambda: progress_table(trials, sweep_dir), force=True)
    ok = len(trials) - len(failures)
    print(f"lisan-sweep: {ok} of {len(trials)} {'tasks' if grid.batch_seeds else 'trials'} done in {sweep_dir}",
          file=sys.stderr)
    for name, line in failures.items():
        print(f"  failed: {name}: {line}", file=sys.stderr)
    return 1 if failures else 0


def entry() -> int:
    return run_main("lisan-sweep", main)


if __name__ == "__main__":
    sys.exit(entry())
