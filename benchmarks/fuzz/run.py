"""Fuzz a real target at scale and write ``benchmarks/fuzz/results.md``.

    .venv/bin/python benchmarks/fuzz/run.py --count 100000            # per entry
    .venv/bin/python benchmarks/fuzz/run.py --count 2000 --entries deploy command --seed 7

One target (daemon, loop process, node on a loopback port) serves the three queryables for
the whole run, in a process of its own (``--in-process``: in this one, as the CI slice runs it),
so the RSS of the harness, of the daemon and of the loop process are measured apart; the
decoders and the TOML decoder are fuzzed directly. See ``harness.py`` for the input classes
and the checks. Exit status 0 when every check held, 1 otherwise.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent


def _table(rows: list[list[str]], head: list[str]) -> list[str]:
    return ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)] + [
        "| " + " | ".join(r) + " |" for r in rows
    ]


def main(argv: Sequence[str] | None = None) -> int:
    sys.path.insert(0, str(HERE))
    import harness as H

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--count", type=int, default=100_000, help="inputs per entry (default 100000)")
    p.add_argument("--entries", nargs="+", default=list(H.ENTRIES), choices=H.ENTRIES)
    p.add_argument("--seed", type=int, default=20261216, help="hypothesis seed")
    p.add_argument("--out", type=Path, default=HERE / "results.md")
    p.add_argument(
        "--in-process",
        action="store_true",
        help="run the target (daemon, node) in this process, as the CI slice does; by default it "
        "runs in a process of its own, so its RSS and the harness's are measured apart",
    )
    p.add_argument(
        "--tracemalloc",
        type=int,
        default=0,
        metavar="FRAMES",
        help="trace the daemon process's Python allocations (tracemalloc, FRAMES frames each; "
        "slower) and print what its heap grew by over each entry, with the top allocation sites",
    )
    args = p.parse_args(argv)
    if args.tracemalloc and args.in_process:
        p.error("--tracemalloc traces the daemon's own process: not with --in-process")

    started = time.strftime("%Y-%m-%d %H:%M:%S")
    results = []
    t0 = time.monotonic()
    traced: dict[str, Any] = {}
    with H.FuzzRig() if args.in_process else H.SplitRig(trace_frames=args.tracemalloc) as rig:
        rss0, ticks0 = rig.rss(), rig.ticks()
        for entry in args.entries:
            print(f"fuzz: {entry}: {args.count} inputs ...", flush=True)
            if args.tracemalloc:
                rig.traced()  # the baseline for this entry
            r = H.fuzz_entry(entry, args.count, rig=rig if entry in H.WIRE_ENTRIES else None, seed=args.seed)
            results.append(r)
            print(
                f"fuzz: {entry}: {r.examples} inputs in {r.seconds:.0f} s, {r.violation_count} violations"
                + (f"; RSS KiB {r.rss_before} -> {r.rss_after}" if entry in H.WIRE_ENTRIES else ""),
                flush=True,
            )
            if args.tracemalloc:
                traced[entry] = t = rig.traced()
                print(
                    f"fuzz: {entry}: daemon Python heap {t['growth_kib']:+d} KiB (traced {t['traced_kib']} "
                    f"KiB, peak {t['peak_kib']} KiB); top growth:\n  " + "\n  ".join(t["top"]),
                    flush=True,
                )
        rss1, ticks1 = rig.rss(), rig.ticks()
        tracebacks = rig.tracebacks()
        known_logged = rig.known_logged()
        stalls = list(rig.stalls)
        torque = rig.torque_check()
        max_tau = rig.max_abs_tau()
        limits = dict(rig.limits)
        rows, running = rig.rows, rig.running_rows
        loop_alive = rig.loop_alive()
    total = time.monotonic() - t0

    failures = sum(r.violation_count for r in results) + len(tracebacks) + len(stalls) + len(torque)
    failures += 0 if loop_alive else 1
    lines = [
        '# Fuzzing a real target (issue 14, BENCHMARKS.md "Robustness")',
        "",
        f"Run {started}, {total:.0f} s: `benchmarks/fuzz/run.py --count {args.count} --seed {args.seed}"
        f"{' --entries ' + ' '.join(args.entries) if list(args.entries) != list(H.ENTRIES) else ''}`.",
        "One target (TargetDaemon, its loop in its own process, TargetNode on a loopback port, "
        "multicast scouting off"
        + (
            ", both in the harness's process"
            if args.in_process
            else "; daemon and node in a process of their own, apart from the harness's"
        )
        + ") served the queryables through a real zenoh `get` from a second session "
        "for the whole run; a keeper thread sent heartbeats and restarted the loop whenever it stopped, so "
        "the torque path was live (baseline set: a spring pulling 100 rad away, torque at the limit).",
        "",
        f"**Result: {'PASS' if failures == 0 else 'FAIL'}**: {failures} failures in total.",
        "",
        "## Inputs and outcomes per entry",
        "",
    ]
    classes = list(H.CLASSES)
    head = ["entry", "inputs", "s", *classes, "outcomes", "violations", "known bugs"]
    rows_md = []
    for r in results:
        rows_md.append(
            [
                f"`{r.entry}`",
                str(r.examples),
                f"{r.seconds:.0f}",
                *[str(r.per_class.get(c, 0)) for c in classes],
                ", ".join(f"{k} {v}" for k, v in sorted(r.outcomes.items())),
                str(r.violation_count),
                ", ".join(f"{k}: {v}" for k, v in r.known_bugs.items()) or "0",
            ]
        )
    lines += _table(rows_md, head)
    lines += [
        "",
        "`decoders`: each input went to every message class's `decode` and to `decode_any`, so "
        "its outcomes count decodes, not inputs.",
        "",
        "## The target throughout",
        "",
        *_table(
            [
                [
                    "crashes (loop process died, a get failed or got other than one reply)",
                    str(
                        sum(1 for r in results for v in r.violations if "replies" in v or "raised" in v)
                        + (0 if loop_alive else 1)
                    ),
                ],
                ["tracebacks in the target's log (logging, thread exceptions, fd 2)", str(len(tracebacks))],
                [
                    "refused sets applied / revision changes not explained by an accepted set",
                    str(sum(1 for r in results for v in r.violations if "revision" in v or "deployed" in v)),
                ],
                ["loop stalls (no tick for > 1.5 s)", str(len(stalls))],
                ["ticks, start -> end", f"{ticks0} -> {ticks1} (+{ticks1 - ticks0})"],
                ["telemetry rows checked (running)", f"{rows} ({running})"],
                ["max abs(tau_out), N·m", f"{max_tau:.6g}"],
                ["torque-limit violations", str(len(torque))],
                [
                    "parameter revisions accepted (limits seen)",
                    f"{len(limits)} "
                    f"(torque_limit {min(limits.values()):.3g} .. {max(limits.values()):.3g} N·m)",
                ],
                [
                    "RSS harness+target process, KiB, start -> end"
                    if args.in_process
                    else "RSS harness process (hypothesis, inputs, host session), KiB, start -> end",
                    f"{rss0[0]} -> {rss1[0]} ({rss1[0] - rss0[0]:+d})",
                ],
                *(
                    []
                    if args.in_process
                    else [
                        [
                            "RSS daemon process (TargetDaemon, TargetNode, keeper), KiB, start -> end",
                            f"{rss0[2]} -> {rss1[2]} ({rss1[2] - rss0[2]:+d})",
                        ]
                    ]
                ),
                ["RSS loop process, KiB, start -> end", f"{rss0[1]} -> {rss1[1]} ({rss1[1] - rss0[1]:+d})"],
            ],
            ["check", "value"],
        ),
        "",
        "RSS per entry ("
        + ("harness+target / loop" if args.in_process else "harness / loop / daemon")
        + ", KiB, before -> after):",
        "",
    ]
    for r in results:
        if r.entry in H.WIRE_ENTRIES:
            before, after = r.rss_before, r.rss_after
            lines.append(
                f"- `{r.entry}`: " + " / ".join(f"{b} -> {a}" for b, a in zip(before, after, strict=True))
            )
    if traced:
        lines += ["", "## The daemon's Python heap (tracemalloc) per entry", ""]
        for entry, t in traced.items():
            lines += [
                f"- `{entry}`: {t['growth_kib']:+d} KiB (traced at the end {t['traced_kib']} KiB, "
                f"peak {t['peak_kib']} KiB); top growth sites:",
                "",
                "```",
                *t["top"],
                "```",
            ]
    known = {k: v for r in results for k, v in r.known_bugs.items()}
    for k, v in known_logged.items():
        known[k + " (tracebacks logged)"] = v
    if known:
        lines += ["", "## Known bugs met (counted apart)", ""]
        lines += [f"- {k}: {v} inputs" for k, v in known.items()]
    # the first ones of each kind: a run with many request violations still shows its torque ones
    kinds = {
        "requests": [v for r in results for v in r.violations],
        "tracebacks": tracebacks,
        "loop stalls": stalls,
        "torque": torque,
    }
    if any(kinds.values()):
        lines += ["", "## Violations (the first ones of each kind)", ""]
        for kind, problems in kinds.items():
            if problems:
                first = [p[:2000] for p in problems[:20]]
                lines += [f"{kind} ({len(problems)}):", "", "```", *first, "```", ""]
    args.out.write_text("\n".join(lines) + "\n", encoding="utf-8")
    print(f"fuzz: wrote {args.out}: {'PASS' if failures == 0 else 'FAIL'} ({failures} failures)", flush=True)
    return 0 if failures == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
