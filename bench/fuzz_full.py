"""Full fuzzing of every reader: many seeded cases per reader, counts of cases and failures.

Runs the same cases as the quick tests (``tests/fuzz/cases.py``), with parameters from a seeded
numpy generator instead of hypothesis, and keeps going after a failure so that every distinct
failure is counted. Prints, per reader, the cases tried, how many the reader accepted, how many
ended in a clean MuqiError, and the failures (with up to three distinct examples), and writes
bench/results/fuzz_full.json. Exit status 1 when any case failed.

    .venv/bin/python -m bench.fuzz_full [--cases 1000] [--seed 0] [--readers carmen,g2o,...]
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np

from bench.common import write_results
from tests.fuzz import cases as C

# reader -> (number of parameters, how many cases relative to --cases: the bag cases are slow)
READERS = {
    "bag_bytes": (5, 0.5),
    "bag_topics": (4, 0.3),
    "carmen": (4, 1.0),
    "g2o": (5, 1.0),
    "route": (4, 1.0),
    "config": (4, 1.0),
    "mesh": (5, 1.0),
    "bag_metadata": (4, 0.3),
    "tum": (4, 1.0),
    "cloud_ply": (5, 1.0),
}


def _case(name: str, corpora: dict, params: tuple[int, ...], tmp: Path) -> str:
    if name == "g2o":  # first parameter: SE(2) or SE(3) file
        corpus = corpora["g2o_se3"] if params[0] % 2 else corpora["g2o"]
        return C.case_g2o(corpus, params[1:], tmp)
    return getattr(C, f"case_{name}")(corpora[name], params, tmp)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--cases",
        type=int,
        default=1000,
        help="cases per text/mesh reader (bags: fewer, see READERS)",
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--readers", default=",".join(READERS))
    args = ap.parse_args()
    names = [n for n in args.readers.split(",") if n]
    root = Path(tempfile.mkdtemp(prefix="muqi-fuzz-"))
    corpora: dict = {
        "carmen": C.carmen_corpus(),
        "g2o": C.g2o_corpus(),
        "g2o_se3": C.g2o_corpus_se3(),
        "route": C.route_corpus(),
        "config": C.config_corpus(),
        "mesh": C.mesh_corpus(),
        "tum": C.tum_corpus(),
        "cloud_ply": C.cloud_corpus(),
    }
    if any(n.startswith("bag") for n in names):
        bag = C.make_bag_corpus(root / "corpus")
        corpora["bag_bytes"] = corpora["bag_topics"] = corpora["bag_metadata"] = bag
    figures: dict = {"seed": args.seed, "readers": {}}
    failed_any = False
    print(
        f"{'reader':11s} {'cases':>6s} {'accepted':>8s} {'errors':>7s} {'failures':>8s} {'s':>6s}"
    )
    try:
        for name in names:
            n_params, share = READERS[name]
            n = max(1, int(round(args.cases * share)))
            rng = np.random.default_rng([args.seed, list(READERS).index(name)])
            outcomes: Counter = Counter()
            failures: Counter = Counter()
            examples: dict[str, str] = {}
            t0 = time.perf_counter()
            for i in range(n):
                params = tuple(int(v) for v in rng.integers(0, 2**31 - 1, n_params))
                tmp = root / f"{name}-{i}"
                tmp.mkdir()
                try:
                    outcomes[_case(name, corpora, params, tmp)] += 1
                except C.FuzzFailure as exc:
                    text = str(exc)
                    key = text.split(": ", 1)[-1][
                        :80
                    ]  # same exception at the same place = one failure
                    failures[key] += 1
                    examples.setdefault(key, text)
                finally:
                    shutil.rmtree(tmp, ignore_errors=True)
            dt = time.perf_counter() - t0
            n_fail = sum(failures.values())
            failed_any |= n_fail > 0
            print(
                f"{name:11s} {n:6d} {outcomes['ok']:8d} {outcomes['error']:7d} {n_fail:8d} {dt:6.1f}"
            )
            for key, count in failures.most_common(3):
                print(f"    {count} x {examples[key][:240]}")
            figures["readers"][name] = {
                "cases": n,
                "accepted": outcomes["ok"],
                "clean_errors": outcomes["error"],
                "failures": n_fail,
                "distinct_failures": len(failures),
                "examples": [examples[k] for k, _ in failures.most_common(5)],
                "seconds": round(dt, 2),
            }
    finally:
        shutil.rmtree(root, ignore_errors=True)
    path = write_results("fuzz_full", figures)
    print(f"wrote {path}")
    sys.exit(1 if failed_any else 0)


if __name__ == "__main__":
    main()
