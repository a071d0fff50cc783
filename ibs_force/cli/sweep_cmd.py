"""``ibs-force sweep SWEEP.toml``: error budgets over grids and Monte Carlo draws, on Dask."""
from __future__ import annotations

import os
import sys

from ibs_force.cli.common import console, print_json
from ibs_force.cli.errors import UserError


def cmd_sweep(args) -> int:
    from pathlib import Path

    from rich.progress import Progress

    from ibs_force import sweep
    from ibs_force.estimator.io import check_output_path

    spec = sweep.load_sweep(args.file)
    check_output_path(args.out, "--out", inputs=[args.file])
    if args.plot is not None:
        check_output_path(args.plot, "--plot", inputs=[args.file])
        if os.path.abspath(args.plot) == os.path.abspath(args.out):
            raise UserError("--plot and --out name the same file")
    workers = os.cpu_count() or 1 if args.workers is None else args.workers
    if not 0 <= workers <= 256:
        raise UserError(f"--workers must lie between 0 (serial, in this process) and 256, got {workers}")
    if args.scheduler is not None and args.workers is not None:
        raise UserError("--scheduler runs on that cluster's workers: leave out --workers")
    tasks = sweep.expand_tasks(spec)
    parts = Path(str(args.out) + ".parts")
    if parts.exists() and not parts.is_dir():
        raise UserError(f"--out {args.out}: {parts} (its finished tasks' folder) is a file")
    with Progress(console=console(stderr=True), transient=True, disable=not sys.stderr.isatty()) as prog:
        have = len(sweep.done_ids(parts) & {t["task_id"] for t in tasks})
        bar = prog.add_task("tasks", total=len(tasks), completed=have)
        info = sweep.run_sweep(tasks, parts, workers=workers, scheduler=args.scheduler,
                               progress=lambda: prog.advance(bar))
    table = sweep.collect(parts, tasks)
    import io

    import pyarrow.parquet as pq

    buf = io.BytesIO()
    pq.write_table(table, buf)
    outputs = {args.out: buf.getvalue()}
    varied = [k for k in list(spec["grid"]) + list(spec["monte_carlo"])
              if len({str(v) for v in table.column(k).to_pylist()}) > 1]
    if args.plot is not None:
        outputs[args.plot] = sweep.factors_png(table, varied)
    from ibs_force.estimator.io import write_all

    write_all(outputs)
    import numpy as np

    rows = table.select(["rel_error", "F_image_N", "F_truth_N"]).to_pylist()
    missed = sweep.beam_misses(rows)  # their error is absolute: summed up apart
    err = np.array([r["rel_error"] for r, m in zip(rows, missed) if not m and r["rel_error"] == r["rel_error"]])
    missed_abs = [sweep.abs_error_N(r) for r, m in zip(rows, missed) if m]
    failed = sum(1 for e in table.column("error").to_pylist() if e)
    summary = {"tasks": len(tasks), "run": info["done"], "skipped (already done)": info["skipped"], "failed": failed,
               "seconds": info["seconds"], "workers": 0 if args.scheduler is None and workers == 0 else
               (args.scheduler or workers), "out": str(args.out),
               "rel_error": {"median": float(np.median(err)) if err.size else None,
                             "p95": float(np.percentile(err, 95)) if err.size else None,
                             "max": float(err.max()) if err.size else None},
               "beam_misses": {"tasks": len(missed_abs), "max_abs_error_N": max(missed_abs) if missed_abs else None}}
    if args.json:
        print_json(summary)
    else:
        con = console()
        con.print(f"{len(tasks)} tasks: {info['done']} run, {info['skipped']} already done, {failed} failed "
                  f"({info['seconds']:.1f} s); wrote {args.out}" + (f" and {args.plot}" if args.plot else ""))
        if err.size:
            con.print(f"error / |F|: median {np.median(err):.2e}, 95 % {np.percentile(err, 95):.2e}, "
                      f"worst {err.max():.2e}")
        if missed_abs:
            con.print(f"{len(missed_abs)} task{'s' if len(missed_abs) != 1 else ''} where the beam misses the target "
                      f"(its force below a millionth of the thrust): worst |error| {max(missed_abs):.2e} N")
    return 0


def add_parsers(sub) -> None:
    p = sub.add_parser("sweep", help="an error budget: a grid and Monte Carlo draws of targets, cameras, sensors, "
                       "calibration errors and camera offsets, each rendered, estimated and compared with mesh "
                       "truth, on Dask")
    p.add_argument("file", help="the sweep file (TOML: seed, [grid], [monte_carlo]; see the README)")
    p.add_argument("--out", required=True, help="Parquet file of the results, one row per task (finished "
                   "tasks are kept in OUT.parts: a re-run skips them)")
    p.add_argument("--workers", type=int, default=None,
                   help="worker processes of a local Dask cluster (default: one per core); 0: serially in this process")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="an existing Dask scheduler, e.g. tcp://10.0.0.5:8786 (its workers need ibs-force)")
    p.add_argument("--plot", default=None, metavar="PNG", help="the error's distribution against each factor")
    p.add_argument("--json", action="store_true", help="a JSON summary on stdout")
    p.set_defaults(func=cmd_sweep)
