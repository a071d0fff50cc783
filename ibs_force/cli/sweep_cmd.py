"""``ibs-force sweep SWEEP.toml``: error budgets over grids and Monte Carlo draws, on Dask.

Everything a user can get wrong is refused before any work, in one line, exit status 2,
nothing written: the sweep file (its types, and every task's values through the checks
its run makes), the options, a sweep of more tasks than ``TASKS_WITHOUT_CONFIRM`` without
``--yes`` or ``--max-tasks``, and a scheduler that does not answer within
``--connect-timeout``.
"""

from __future__ import annotations

import itertools
import math
import os
import sys
from pathlib import Path

from ibs_force.cli.common import console, print_json
from ibs_force.cli.errors import UserError

#: a sweep of more tasks than this is refused without --yes or a --max-tasks that covers it:
#: one list too many in [grid] or a zero too many in draws multiplies a sweep, and a budget
#: of more tasks is a decision to state on the command line
TASKS_WITHOUT_CONFIRM = 10_000
#: the most worker processes of a local cluster
WORKERS_MAX = 256


def _duration(s: float) -> str:
    """Seconds as a person reads them: "40 s", "12 min", "3.5 h", "6.2 days"."""
    for unit, size in (("days", 86400.0), ("h", 3600.0), ("min", 60.0)):
        if s >= 2 * size:
            return f"{s / size:.2g} {unit}"
    return f"{s:.2g} s"


def _check_args(args) -> int:
    """The options, checked before any work; the number of local workers."""
    from ibs_force.outputs import check_output_path

    check_output_path(args.out, "--out", inputs=[args.file])
    if args.plot is not None:
        check_output_path(args.plot, "--plot", inputs=[args.file])
        if os.path.abspath(args.plot) == os.path.abspath(args.out):
            raise UserError("--plot and --out name the same file")
    workers = os.cpu_count() or 1 if args.workers is None else args.workers
    if not 0 <= workers <= WORKERS_MAX:
        raise UserError(f"--workers must lie between 0 (serial, in this process) and {WORKERS_MAX}, got {workers}")
    if args.scheduler is not None and args.workers is not None:
        raise UserError("--scheduler runs on that cluster's workers: leave out --workers")
    if not (math.isfinite(args.connect_timeout) and args.connect_timeout > 0):
        raise UserError(f"--connect-timeout takes seconds > 0, got {args.connect_timeout:g}")
    if args.max_tasks is not None and args.max_tasks < 1:
        raise UserError(f"--max-tasks takes a whole number >= 1, got {args.max_tasks}")
    return workers


def _check_count(args, spec) -> None:
    """Refuse a sweep of more tasks than allowed, with its count and an estimate of its time
    from its first tasks (``sweep.timed_tasks``, run here, their rows not kept)."""
    from ibs_force import sweep

    n = sweep.task_count(spec)
    limit = sweep.MAX_TASKS if args.yes else args.max_tasks or TASKS_WITHOUT_CONFIRM
    if n <= limit:
        return
    first = list(itertools.islice(sweep.iter_tasks(spec), sweep.TIMED_TASKS))
    sweep.check_tasks(first, spec)
    _, task_s = sweep.timed_tasks(first)
    raise UserError(
        f"sweep file {args.file}: {n} tasks, more than {limit} (--max-tasks; default {TASKS_WITHOUT_CONFIRM}): "
        f"at {task_s:.2g} s a task here, about {_duration(n * task_s)} of one worker's time; "
        f"give --max-tasks {n} or --yes to run them"
    )


def _pending(tasks: list[dict], parts: Path) -> int:
    """The tasks already done in ``parts``; a warning line for files there under a task's id
    that are no finished row (they run again)."""
    from ibs_force import sweep

    if parts.exists() and not parts.is_dir():
        raise UserError(f"--out: {parts} (its finished tasks' folder) is a file")
    done, foreign = sweep.scan_parts(parts)
    ids = {t["task_id"] for t in tasks}
    foreign = [p for p in foreign if p.stem in ids]
    if foreign:
        names = ", ".join(p.name for p in foreign[:2]) + (", ..." if len(foreign) > 2 else "")
        print(
            f"warning: {parts}: {len(foreign)} file(s) under a task's id that are no finished row (unreadable or "
            f"of another schema: {names}); their tasks run again",
            file=sys.stderr,
        )
    return len(done & ids)


def _run(args, tasks: list[dict], parts: Path, workers: int) -> dict:
    """The tasks not done yet, with a progress bar on a terminal and, before the bulk, one
    line with the task count and an estimate of the time from a task timed here
    (``sweep.timed_tasks``)."""
    from rich.progress import Progress

    from ibs_force import sweep

    have = _pending(tasks, parts)
    err = console(stderr=True)

    def announce(task_s: float, left: int, n_workers: int) -> None:
        rest = f", the other {left} about {_duration(task_s * left / n_workers)} on {n_workers} worker(s)"
        err.print(
            f"{len(tasks)} tasks, {have} already done: {task_s:.2g} s a task here" + (rest if left else ""),
            markup=False,
            highlight=False,
        )

    with Progress(console=err, transient=True, disable=not sys.stderr.isatty()) as prog:
        bar = prog.add_task("tasks", total=len(tasks), completed=have)
        return sweep.run_sweep(
            tasks,
            parts,
            workers=workers,
            scheduler=args.scheduler,
            progress=lambda: prog.advance(bar),
            connect_timeout_s=args.connect_timeout,
            announce=announce,
        )


def _outputs(args, spec, table) -> dict:
    """Every output file's bytes, all made before any is written."""
    from ibs_force import sweep

    outputs = {args.out: sweep.table_bytes(table)}
    if args.plot is not None:
        varied = [
            k
            for k in list(spec["grid"]) + list(spec["monte_carlo"])
            if len({str(v) for v in table.column(k).to_pylist()}) > 1
        ]
        outputs[args.plot] = sweep.factors_png(table, varied)
    return outputs


def _print_summary(args, summary: dict) -> None:
    con = console()
    err, missed = summary["rel_error"], summary["beam_misses"]
    con.print(
        f"{summary['tasks']} tasks: {summary['run']} run, {summary['skipped (already done)']} already done, "
        f"{summary['failed']} failed ({summary['seconds']:.1f} s); wrote {args.out}"
        + (f" and {args.plot}" if args.plot else "")
    )
    if err["max"] is not None:
        con.print(f"error / |F|: median {err['median']:.2e}, 95 % {err['p95']:.2e}, worst {err['max']:.2e}")
    n = missed["tasks"]
    if n:
        con.print(
            f"{n} task{'s' if n != 1 else ''} where the beam misses the target "
            f"(its force below a millionth of the thrust): worst |error| {missed['max_abs_error_N']:.2e} N"
        )


def cmd_sweep(args) -> int:
    from ibs_force import sweep
    from ibs_force.outputs import write_all

    spec = sweep.load_sweep(args.file)
    workers = _check_args(args)
    _check_count(args, spec)
    tasks = sweep.expand_tasks(spec)
    sweep.check_tasks(tasks, spec)
    parts = Path(str(args.out) + ".parts")
    info = _run(args, tasks, parts, workers)
    table = sweep.collect(parts, tasks)
    write_all(_outputs(args, spec, table))
    s = sweep.summarise(table)
    summary = {
        "tasks": len(tasks),
        "run": info["done"],
        "skipped (already done)": info["skipped"],
        "failed": s["failed"],
        "seconds": info["seconds"],
        "workers": 0 if args.scheduler is None and workers == 0 else (args.scheduler or workers),
        "out": str(args.out),
        "rel_error": s["rel_error"],
        "beam_misses": s["beam_misses"],
    }
    if args.json:
        print_json(summary)
    else:
        _print_summary(args, summary)
    return 0


def add_parsers(sub) -> None:
    from ibs_force.sweep.cluster import CONNECT_TIMEOUT_S
    from ibs_force.sweep.spec import MAX_TASKS

    p = sub.add_parser(
        "sweep",
        help="an error budget: a grid and Monte Carlo draws of targets, cameras, sensors, "
        "calibration errors and camera offsets, each rendered, estimated and compared with mesh "
        "truth, on Dask",
        description="Every task's values are checked before any runs. The first two tasks run here first: the "
        "second's time (the first's includes the start-up) gives one line on stderr with the task count and an "
        "estimate of the rest's time. A file in OUT.parts that is no finished row runs its task again (a warning "
        "line). OUT and the plot are both made before either is written.",
    )
    p.add_argument("file", help="the sweep file (TOML: seed, [grid], [monte_carlo]; mesh paths relative to its folder)")
    p.add_argument(
        "--out",
        required=True,
        help="Parquet file of the results, one row per task (finished "
        "tasks are kept in OUT.parts: a re-run skips them)",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        help="worker processes of a local Dask cluster (default: one per core); 0: serially in this process",
    )
    p.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="an existing Dask scheduler, e.g. tcp://10.0.0.5:8786 (its workers need ibs-force)",
    )
    p.add_argument(
        "--connect-timeout",
        type=float,
        default=CONNECT_TIMEOUT_S,
        metavar="S",
        help=f"seconds for --scheduler to answer before the sweep is refused (default {CONNECT_TIMEOUT_S:g})",
    )
    p.add_argument(
        "--max-tasks",
        type=int,
        default=None,
        metavar="N",
        help=f"run a sweep of up to N tasks (default {TASKS_WITHOUT_CONFIRM}); a larger sweep is refused, "
        "with its count and an estimate of its time from its first tasks",
    )
    p.add_argument(
        "--yes",
        action="store_true",
        help=f"run a sweep of any number of tasks (up to {MAX_TASKS}, the most a sweep file holds)",
    )
    p.add_argument("--plot", default=None, metavar="PNG", help="the error's distribution against each factor")
    p.add_argument("--json", action="store_true", help="a JSON summary on stdout")
    p.set_defaults(func=cmd_sweep)
