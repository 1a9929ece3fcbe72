"""SIGKILL the recorder at 20 seeded random moments of a mission; every bag must open or be
recovered by `muqi bag repair`, losing at most the last second.

Each kill: a child process records a corridor mission (default 120 s of mission time, seed 0);
the parent draws a kill moment from a seeded generator (uniform over the mission time), polls the
mission time the child reports after each control step and sends SIGKILL as soon as it passes the
moment; the child runs on between its report and the signal, so kills land anywhere, inside
writes and chunk flushes too. "reached" is the last mission time the child reported. The partial bag is recovered with the real
`muqi bag repair` command and compared message by message with the uninterrupted run. Prints one
line per kill and the summary, writes bench/results/kill_recorder.json.

    .venv/bin/python -m bench.kill_recorder [--kills 20] [--seed 0] [--duration 120]
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import tempfile
from dataclasses import asdict
from pathlib import Path

import numpy as np

from bench.common import write_results
from tests.kill_harness import kill_once, reference_run


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kills", type=int, default=20)
    ap.add_argument(
        "--seed", type=int, default=0, help="seed of the kill moments (the mission's seed is 0)"
    )
    ap.add_argument(
        "--duration", type=float, default=120.0, help="mission length, s of mission time"
    )
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="muqi-kill-"))
    try:
        reference, wall = reference_run(tmp, args.duration, 0)
        rng = np.random.default_rng(args.seed)
        print(
            f"reference mission: {args.duration:g} s, {len(reference)} messages, {wall:.1f} s wall; "
            f"kill moments uniform in [0, {args.duration:g}] s of mission time"
        )
        print(
            f"{'kill':>4s} {'target s':>8s} {'reached s':>9s} {'state':14s} {'messages':>8s} {'last s':>7s} "
            f"{'lost s':>6s} {'differ':>6s}"
        )
        results = []
        k = 0
        while sum(not r.finished_first for r in results) < args.kills and k < 3 * args.kills:
            at = float(rng.uniform(0.0, args.duration))
            r = kill_once(
                tmp / f"kill{k}", 0.0, args.duration, 0, reference, repair_with_cli=True, at_s=at
            )
            k += 1
            results.append(r)
            state = "finished first" if r.finished_first else r.state
            print(
                f"{k - 1:4d} {at:8.3f} {r.reached_s:9.2f} {state[:14]:14s} {r.messages:8d} {r.last_s:7.2f} "
                f"{r.loss_s:6.3f} {r.mismatched:6d}"
            )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    killed = [r for r in results if not r.finished_first]
    recovered = [r for r in killed if r.state in ("repaired", "complete bag")]
    losses = [r.loss_s for r in killed if not r.state.startswith("not recoverable")]
    figures = {
        "kills": len(killed),
        "finished_before_the_kill": len(results) - len(killed),
        "recovered": len(recovered),
        "repaired": sum(r.state == "repaired" for r in recovered),
        "complete_bags": sum(r.state == "complete bag" for r in recovered),
        "killed_before_the_first_flush": sum(r.state == "nothing flushed yet" for r in killed),
        "not_recoverable": sum(r.state.startswith("not recoverable") for r in killed),
        "max_loss_s": max(losses) if losses else None,
        "mean_loss_s": statistics.mean(losses) if losses else None,
        "messages_differing_from_the_uninterrupted_run": sum(r.mismatched for r in recovered),
        "mission_duration_s": args.duration,
        "seed": args.seed,
        "runs": [asdict(r) for r in results],
    }
    print(
        f"killed {len(killed)} (finished before the kill: {len(results) - len(killed)}); recovered {len(recovered)} "
        f"({figures['repaired']} by `muqi bag repair`, {figures['complete_bags']} complete); killed before the first "
        f"flush (nothing on disk yet): {figures['killed_before_the_first_flush']}; not recoverable: "
        f"{figures['not_recoverable']}; "
        f"loss max {figures['max_loss_s']:.3f} s, mean {figures['mean_loss_s']:.3f} s (mission time reached at the "
        f"kill minus the last recovered message; +-1 control step of 0.02 s); "
        f"{figures['messages_differing_from_the_uninterrupted_run']} recovered messages differ from the uninterrupted run"
    )
    print(f"wrote {write_results('kill_recorder', figures)}")


if __name__ == "__main__":
    main()
