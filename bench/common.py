"""Helpers shared by the bench scripts: machine description, results files, peak memory."""

from __future__ import annotations

import importlib.machinery
import importlib.util
import json
import os
import platform
import re
import resource
import shlex
import socket
import subprocess
import sys
import time
from datetime import date
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
#: the shared data folder beside the repository, recorded as ``shared/...``
SHARED = ROOT.parent / "shared"
RESULTS = ROOT / "bench" / "results"
PY = ".venv/bin/python"

# an absolute path of two components or more inside a string (a recorded command, a message)
_ABSOLUTE = re.compile(r"(?<![\w.~/])(?:/[^\s'\"`/,;:()\[\]{}=]+){2,}/?")
#: the top folders of a machine's files: an absolute name under another (a ROS topic such as
#: ``/pf/pose`` or ``/muqi/events``, a figure's key or value) is not a path and stays as it is
_MACHINE_TOPS = frozenset(
    {"tmp", "var", "work", "home", "root", "mnt", "media", "opt", "srv", "data", "scratch", "usr"}
    | {"Users", "private", "Volumes", *ROOT.parts[1:2], *SHARED.parts[1:2], *Path.home().parts[1:2]}
)


def repo_path(path: str | os.PathLike[str]) -> str:
    """``path`` as a results file records it: relative to the repository (``bench/out/x``), under
    the shared data folder as ``shared/...``, and anywhere else (a ``/tmp`` work folder) only its
    name: never an absolute path of the machine the bench ran on. A relative path is taken from the
    current directory (the repository root, where the benches run)."""
    p = Path(path).expanduser()
    # as written first (a link inside the repository, like .venv/bin/python, stays there), then resolved
    for candidate in (Path(os.path.abspath(p)), p.resolve()):
        for base, prefix in ((ROOT, ""), (SHARED.resolve(), "shared")):
            try:
                rel = candidate.relative_to(base)
            except ValueError:
                continue
            return str(Path(prefix) / rel) if prefix or rel.parts else "."
    return p.name or str(p)


def portable(value: Any) -> Any:
    """``value`` (figures: dicts, lists, strings, paths) with every path made :func:`repo_path`,
    inside strings too (a recorded command line, a message): there an absolute name is taken for a
    path only under a top folder of a machine's files (``/tmp``, ``/home``, the repository's), so
    that ROS topics (``/pf/pose``) stay. Dict keys are kept."""
    if isinstance(value, os.PathLike):
        return repo_path(value)
    if isinstance(value, str):
        return _ABSOLUTE.sub(
            lambda m: repo_path(m[0]) if m[0].split("/")[1] in _MACHINE_TOPS else m[0], value
        )
    if isinstance(value, dict):
        return {k: portable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [portable(v) for v in value]
    return value


def bench_command(name: str, argv: list[str] | None = None) -> str:
    """The command line that ran bench ``name`` from the repository root (``argv``: its arguments,
    default this process's), its paths made :func:`repo_path`."""
    args = sys.argv[1:] if argv is None else argv
    return portable(" ".join([PY, "-m", f"bench.{name}", *(shlex.quote(a) for a in args)]))


def import_checkout(code: str | os.PathLike[str], package: str = "muqi_graph") -> Any:
    """Import ``package`` from the checkout ``code`` (another clone's tree, to measure its revision)
    in place of this repository's, without touching ``sys.path`` (which would also move ``bench``
    and ``cli``): its submodules then load from ``code`` too. Call it before anything imports
    ``package``; with ``code`` this repository it is a plain import."""
    where = Path(code).resolve() / package
    loaded = sys.modules.get(package)
    if loaded is not None:
        if Path(loaded.__file__ or "").resolve().parent != where:
            raise RuntimeError(f"{package} is already imported from {loaded.__file__}, not {where}")
        return loaded
    spec = importlib.machinery.PathFinder.find_spec(package, [str(where.parent)])
    if spec is None or spec.loader is None:
        raise ModuleNotFoundError(f"no {package} package in {where.parent}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[package] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        del sys.modules[package]
        raise
    return module


def machine() -> dict[str, Any]:
    """What the figures were measured on."""
    cpu = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "host": socket.gethostname(),
        "cpu": cpu,
        "cores": os.cpu_count(),
        "python": platform.python_version(),
    }


def peak_rss_mb(children: bool = False) -> float:
    """Peak resident memory of this process (or of its finished children), MB."""
    who = resource.RUSAGE_CHILDREN if children else resource.RUSAGE_SELF
    return resource.getrusage(who).ru_maxrss / 1024.0


def git_revision() -> str:
    """This checkout's short revision, "unknown" without git."""
    try:
        return subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            cwd=ROOT,
        ).stdout.strip()
    except OSError:
        return "unknown"


def write_results(name: str, figures: dict[str, Any]) -> Path:
    """Write ``bench/results/<name>.json`` with the figures, the machine and the revision; paths in
    the figures are recorded relative to the repository (:func:`portable`)."""
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / f"{name}.json"
    payload = {
        "bench": name,
        "date": date.today().isoformat(),
        "revision": git_revision(),
        "machine": machine(),
        "figures": portable(figures),
    }
    from muqi_graph.io.atomic import atomic_path

    with atomic_path(path) as tmp:  # a killed bench leaves the last complete file
        tmp.write_text(json.dumps(payload, indent=2, default=str) + "\n")
    return path


def run_muqi(args: list[str]) -> tuple[str, float]:
    """Run ``muqi ARGS`` in a fresh process from the repository root: (stdout, wall s); a failure
    ends the bench with the command and the tail of its stderr."""
    t0 = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-m", "cli.main", *args],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(
            f"muqi {' '.join(args)} failed ({proc.returncode}): {proc.stderr.strip()[-2000:]}"
        )
    return proc.stdout, wall


class StageFailed(Exception):
    """A command ended with an error (its error line is the message)."""


class Runner:
    """Runs ``muqi`` commands under nice, logs them, records each one's wall time and outcome."""

    def __init__(self, work: Path, reuse: bool, nice: int = 10) -> None:
        self.work = work
        self.nice = nice
        self.reuse = reuse
        self.logs = work / "logs"
        self.logs.mkdir(parents=True, exist_ok=True)
        self.n = 0
        self.commands: list[dict[str, Any]] = []

    def muqi(self, args: list[str], label: str, output: Path | None = None) -> str:
        """Run ``muqi ARGS``; return its stdout. With ``--reuse`` and ``output`` present, skip it
        (returns the stdout logged by the earlier run). Raises :class:`StageFailed`."""
        self.n += 1
        log = self.logs / f"{self.n:02d}-{label}"
        # paths inside the work folder shown as WORK/...
        shown = ("muqi " + " ".join(args)).replace(str(self.work), "WORK")
        if self.reuse and output is not None and output.exists():
            print(f"  [{time.strftime('%H:%M:%S')}] reuse  {shown}", flush=True)
            old = log.with_suffix(".out")
            self.commands.append({"command": shown, "reused": True})
            return old.read_text() if old.exists() else ""
        print(f"  [{time.strftime('%H:%M:%S')}] run    {shown}", flush=True)
        t0 = time.perf_counter()
        proc = subprocess.run(
            ["nice", "-n", str(self.nice), sys.executable, "-m", "cli.main", *args],
            capture_output=True,
            text=True,
            cwd=ROOT,
        )
        wall = time.perf_counter() - t0
        log.with_suffix(".out").write_text(proc.stdout)
        log.with_suffix(".err").write_text(proc.stderr)
        entry = {"command": shown, "rc": proc.returncode, "wall_s": round(wall, 1)}
        self.commands.append(entry)
        print(f"             {wall:6.1f} s, exit {proc.returncode}", flush=True)
        if proc.returncode != 0:
            lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
            errs = [ln for ln in lines if "error" in ln.lower()]
            line = (errs or lines or [f"exit {proc.returncode}, no message"])[-1].strip()
            entry["error"] = line
            print(f"             FAILED: {line}", flush=True)
            raise StageFailed(f"{shown}: {line}")
        return proc.stdout


def json_out(text: str) -> dict[str, Any]:
    """The JSON document a ``--json`` command printed (progress lines before it are skipped)."""
    start = text.find("{")
    if start < 0:
        raise StageFailed(f"no JSON in the output: {text.strip()[-200:]!r}")
    return json.loads(text[start:])
