"""``muqi batch BAG... -o RUNS``: process many missions at once on a Dask cluster.

Each mission becomes the run folder ``RUNS/<bag stem>``, written by the same code as
``muqi process`` (``cli.main._run_process``), so a batch run folder is the one a sequential
``muqi process`` writes, byte for byte except the timing and memory figures. Missions are isolated:
a mission that fails (bad input, a bug, even a worker killed for memory) becomes a ``failed`` row of
``RUNS/batch_summary.csv`` with its error, and the others go on. Exit code 1 when any failed.
"""

from __future__ import annotations

import csv
import json
import logging
import sys
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import click

from muqi_graph.errors import ExitCode, InputError, MuqiError, OutputError

SUMMARY_NAME = "batch_summary.csv"
SUMMARY_FIELDS = (
    "bag",
    "run_dir",
    "status",
    "error",
    "duration_s",
    "wall_s",
    "scans",
    "sweeps",
    "loops_accepted",
    "ate_cm",
    "points",
    "triangles",
)
"""Columns of ``batch_summary.csv``: ``duration_s`` is the mission's length (s of data), ``wall_s``
the time its worker took to process it (s); ``ate_cm`` the per-scan trajectory ATE (RMSE, cm) when
the bag has ground truth; ``points``/``triangles`` of the cloud and mesh (empty with --no-recon)."""

VOLATILE_KEYS = frozenset({"timings_s", "peak_memory_mb"})
"""Keys of metrics.json / recon.json that differ from one run of the same mission to the next (wall
times, s; peak memory, MB); everything else in a run folder is reproducible."""

BAG_SUFFIXES = frozenset({".mcap", ".db3", ".bag"})

# Dask's nanny sets OMP/MKL/OPENBLAS_NUM_THREADS=1 in every worker by default. `muqi process` sets
# no thread limit (neither cli/main.py nor the package does), so the workers must not either: None
# unsets Dask's default and the worker inherits this process's environment, as `muqi process` would.
_THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


def run_name(bag: Path) -> str:
    """The run folder name of ``bag``: its stem for a bag file (``x.mcap`` -> ``x``), its name for a
    bag folder (``mission_3`` -> ``mission_3``)."""
    return bag.stem if bag.suffix.lower() in BAG_SUFFIXES else bag.name


def plan_runs(bags: Sequence[Path], runs_dir: Path, force: bool) -> list[tuple[Path, Path]]:
    """Pair every bag with its run folder ``runs_dir/<run_name>``, before any work is done.

    Raises:
        InputError: two bags would write the same run folder (both are named), or no bag.
        OutputError: a run folder exists already and ``force`` is not set.
    """
    if not bags:
        raise InputError("batch: no bag given")
    seen: dict[str, Path] = {}
    plan: list[tuple[Path, Path]] = []
    for bag in bags:
        name = run_name(bag)
        if not name or name in {".", ".."}:
            raise InputError(f"{bag}: cannot name a run folder after this path")
        if name in seen:
            raise InputError(
                f"{seen[name]} and {bag}: both would write the run folder {runs_dir / name}; "
                "rename one of the bags"
            )
        seen[name] = bag
        plan.append((bag, runs_dir / name))
    for _, out in plan:  # after the names: a duplicate is reported whatever exists already
        if out.exists() and not force:
            raise OutputError(f"{out}: exists already; use --force to overwrite")
    return plan


def run_fingerprint(run_dir: Path) -> dict[str, str]:
    """SHA-256 of every file of a run folder by name, the JSON files without their
    :data:`VOLATILE_KEYS` (at any depth): two runs of the same mission have the same fingerprint."""
    import hashlib

    def strip(v: Any) -> Any:
        if isinstance(v, dict):
            return {k: strip(x) for k, x in v.items() if k not in VOLATILE_KEYS}
        if isinstance(v, list):
            return [strip(x) for x in v]
        return v

    out: dict[str, str] = {}
    for p in sorted(run_dir.rglob("*")):
        if not p.is_file():
            continue
        data = p.read_bytes()
        if p.suffix == ".json":
            data = json.dumps(strip(json.loads(data)), sort_keys=True).encode()
        out[p.relative_to(run_dir).as_posix()] = hashlib.sha256(data).hexdigest()
    return out


def _row(bag: str, out: str, metrics: dict[str, Any] | None, wall: float, err: str) -> dict:
    row: dict[str, Any] = dict.fromkeys(SUMMARY_FIELDS, "")
    row.update(bag=bag, run_dir=out, status="failed" if err else "ok", error=err, wall_s=wall)
    if metrics is None:
        return row
    for key in ("duration_s", "scans", "sweeps", "loops_accepted"):
        row[key] = metrics.get(key, "")
    acc = metrics.get("accuracy")
    if isinstance(acc, dict) and "scan_ate_optimized" in acc:
        row["ate_cm"] = 100.0 * float(acc["scan_ate_optimized"]["rmse"])
    if "recon" in metrics:
        row["points"] = metrics["recon"]["points"]
        row["triangles"] = metrics["recon"]["mesh_triangles"]
    return row


def process_one(
    bag: str, out: str, config_path: str | None, force: bool, reconstruct: bool
) -> dict[str, Any]:
    """Process one mission as ``muqi process BAG -o OUT [--no-recon]`` does, in a Dask worker.

    Never raises: a failure (a MuqiError, or any other exception) is returned as a ``failed`` row
    with its error text. Returns a row of :data:`SUMMARY_FIELDS` (``wall_s``: s in this worker).
    """
    t0 = time.perf_counter()
    try:
        # imported here, not at module level: cli.main imports this module to register `batch`
        from cli.main import _Context, _run_process

        ctx = _Context(False, Path(config_path) if config_path else None)
        metrics = _run_process(ctx, Path(bag), Path(out), force, {}, True, reconstruct=reconstruct)
    except MuqiError as exc:
        return _row(bag, out, None, time.perf_counter() - t0, str(exc))
    except Exception as exc:  # a bug in one mission must not end the batch
        first = str(exc).splitlines()[0] if str(exc) else ""
        return _row(bag, out, None, time.perf_counter() - t0, f"{type(exc).__name__}: {first}")
    return _row(bag, out, metrics, time.perf_counter() - t0, "")


@contextmanager
def dask_client(workers: int, threads: int, scheduler: str | None) -> Iterator[Any]:
    """A ``distributed.Client``: of the cluster at ``scheduler``, else of a new LocalCluster of
    ``workers`` processes with ``threads`` threads each (memory split evenly between them, no
    dashboard, only errors logged). A mission that kills its worker is not retried elsewhere."""
    import dask
    from distributed import Client, LocalCluster

    if scheduler:
        try:
            client = Client(scheduler, timeout="10s")
        except (OSError, ValueError) as exc:
            raise InputError(f"--scheduler {scheduler}: cannot connect: {exc}") from exc
        with client:
            yield client
        return
    with dask.config.set(
        {
            "distributed.nanny.pre-spawn-environ": {
                "MALLOC_TRIM_THRESHOLD_": 65536,  # Dask's default: memory back to the OS
                **dict.fromkeys(_THREAD_VARS),
            },
            "distributed.scheduler.allowed-failures": 0,
        }
    ):
        with (
            LocalCluster(
                n_workers=workers,
                threads_per_worker=threads,
                processes=True,
                memory_limit="auto",
                host="127.0.0.1",
                dashboard_address=None,
                # no dashboard, but the scheduler's HTTP server still binds 8787 unless told
                # otherwise: a free port instead, so that two batches do not warn of a clash
                scheduler_kwargs={"dashboard": False, "dashboard_address": "127.0.0.1:0"},
                silence_logs=logging.ERROR,
            ) as cluster,
            Client(cluster) as client,
        ):
            yield client


def run_batch(
    plan: Sequence[tuple[Path, Path]],
    client: Any,
    config_path: Path | None,
    force: bool,
    reconstruct: bool,
    report: Any = None,
) -> list[dict[str, Any]]:
    """Process every (bag, run folder) of ``plan`` on ``client``'s cluster; rows in plan order.

    ``report(done, total, failed, row)`` is called as each mission finishes. A mission whose
    worker died is a ``failed`` row too.
    """
    from distributed import as_completed

    futures = {
        client.submit(
            process_one,
            str(bag.absolute()),  # a worker may run elsewhere (--scheduler): no relative paths
            str(out.absolute()),
            str(config_path.absolute()) if config_path else None,
            force,
            reconstruct,
            key=f"muqi-batch-{i}-{run_name(bag)}",
            pure=False,
        ): i
        for i, (bag, out) in enumerate(plan)
    }
    rows: list[dict[str, Any] | None] = [None] * len(plan)
    failed = 0
    for done, fut in enumerate(as_completed(futures), start=1):
        i = futures[fut]
        try:
            row = {**fut.result(), "bag": str(plan[i][0]), "run_dir": str(plan[i][1])}
        except Exception as exc:  # the worker died (memory, a crash): KilledWorker
            bag, out = plan[i]
            row = _row(str(bag), str(out), None, float("nan"), f"{type(exc).__name__}: {exc}")
        rows[i] = row
        failed += row["status"] != "ok"
        if report is not None:
            report(done, len(plan), failed, row)
    return [r for r in rows if r is not None]


def write_summary(rows: Sequence[dict[str, Any]], path: Path) -> None:
    """Write the rows (:data:`SUMMARY_FIELDS`) as CSV at ``path``, atomically."""
    from muqi_graph.io.atomic import atomic_path

    with atomic_path(path) as tmp, tmp.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=SUMMARY_FIELDS)
        w.writeheader()
        for r in rows:
            w.writerow({k: _cell(r[k]) for k in SUMMARY_FIELDS})


def _cell(v: Any) -> Any:
    return f"{v:.4g}" if isinstance(v, float) else v


def _progress_line(done: int, total: int, failed: int, row: dict[str, Any]) -> None:
    what = "ok" if row["status"] == "ok" else f"FAILED: {row['error']}"
    click.echo(
        f"[{done}/{total}] {run_name(Path(row['bag']))}: {what} ({row['wall_s']:.1f} s); "
        f"{failed} failed",
        err=True,
    )


def _print_table(rows: Sequence[dict[str, Any]], wall: float, busy: float) -> None:
    head = ("run", "status", "wall s", "scans", "sweeps", "loops", "ATE cm", "points", "triangles")
    lines: list[tuple[str, ...]] = [head]
    for r in rows:
        lines.append(
            (
                run_name(Path(r["bag"])),
                r["status"],
                f"{r['wall_s']:.1f}",
                *(str(r[k]) for k in ("scans", "sweeps", "loops_accepted")),
                f"{r['ate_cm']:.2f}" if r["ate_cm"] != "" else "",
                str(r["points"]),
                str(r["triangles"]),
            )
        )
    widths = [max(len(line[c]) for line in lines) for c in range(len(head))]
    for line in lines:
        click.echo("  ".join(cell.ljust(w) for cell, w in zip(line, widths, strict=True)).rstrip())
    for r in rows:
        if r["status"] != "ok":
            click.echo(f"failed {run_name(Path(r['bag']))}: {r['error']}")
    ratio = busy / wall if wall > 0 else float("nan")
    click.echo(
        f"batch wall time {wall:.1f} s for {busy:.1f} s of mission processing ({ratio:.2f} x)"
    )


@click.command("batch")
@click.argument("bags", metavar="BAG...", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option(
    "-o",
    "--out",
    "runs_dir",
    type=click.Path(path_type=Path),
    required=True,
    help="Folder of the run folders (RUNS/<bag stem>) and batch_summary.csv.",
)
@click.option(
    "--workers",
    type=click.IntRange(min=1),
    default=2,
    show_default=True,
    help="Worker processes of the local cluster (memory split evenly between them).",
)
@click.option(
    "--threads-per-worker",
    type=click.IntRange(min=1),
    default=1,
    show_default=True,
    help="Missions at a time in each worker process.",
)
@click.option(
    "--scheduler",
    default=None,
    help="Address of a running Dask scheduler (tcp://host:8786) instead of a local cluster; "
    "its workers need this package and the bags' and RUNS' paths.",
)
@click.option("--force", is_flag=True, help="Replace existing run folders.")
@click.option("--no-recon", is_flag=True, help="Trajectory only: skip the clouds and meshes.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
@click.pass_obj
def batch(
    obj: Any,
    bags: tuple[Path, ...],
    runs_dir: Path,
    workers: int,
    threads_per_worker: int,
    scheduler: str | None,
    force: bool,
    no_recon: bool,
    as_json: bool,
) -> None:
    """Process many mission bags in parallel, as `muqi process` would one by one: one run folder
    per bag in RUNS (-o), a summary table and RUNS/batch_summary.csv. A mission that fails is
    reported and the others go on; the exit code is 1 when any failed."""
    plan = plan_runs(list(bags), runs_dir, force)
    runs_dir.mkdir(parents=True, exist_ok=True)
    config_path = getattr(obj, "config_path", None)
    t0 = time.perf_counter()
    with dask_client(workers, threads_per_worker, scheduler) as client:
        rows = run_batch(plan, client, config_path, force, not no_recon, _progress_line)
    wall = time.perf_counter() - t0
    write_summary(rows, runs_dir / SUMMARY_NAME)
    busy = sum(r["wall_s"] for r in rows if r["wall_s"] == r["wall_s"])  # NaN: worker died
    failed = sum(r["status"] != "ok" for r in rows)
    if as_json:
        doc = {"runs": rows, "wall_s": wall, "missions_wall_s": busy, "failed": failed}
        click.echo(json.dumps(doc, indent=2, default=str))
    else:
        _print_table(rows, wall, busy)
        click.echo(f"summary: {runs_dir / SUMMARY_NAME}")
    if failed:
        sys.exit(ExitCode.ESTIMATION)  # 1: some missions could not be processed
