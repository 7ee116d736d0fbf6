#!/usr/bin/env python3
"""Scores the pour lines of the embedded demo (scripts/demo-score.sh) as
Markdown: pours, how many ended Done, the share within 5 mm by the
simulator's truth, and per container the mean |error|, the bias (reached -
target; positive: stopped early) and the worst miss."""
import collections
import re
import sys

LINE = re.compile(r"^(?P<cell>\S+/\S+)\s+(?P<container>\d+ [^\s].*?)\s{2,}(?P<outcome>\w+)\s+target")
ERROR = re.compile(r"error\s+(?P<e>[-+]?\d+(\.\d+)?) mm")


def main(log, seconds):
    pours = []
    for line in open(log, encoding="utf-8"):
        m = LINE.match(line)
        if not m:
            continue
        e = ERROR.search(line)
        pours.append((m["container"].strip(), m["outcome"], float(e["e"]) if e else None, line.rstrip()))
    done = [p for p in pours if p[1] == "done" and p[2] is not None]
    within = sum(1 for p in done if abs(p[2]) <= 5.0)
    print("# The live demo, scored\n")
    print(f"Made by `scripts/demo-score.sh {seconds}`: the embedded demo (`make demo`: four simulated")
    print("cells, the inference service and the autopilot over Zenoh on loopback, in real time)")
    print(f"for {seconds} s; every pour line it printed is in [live-demo/pours.txt](live-demo/pours.txt).\n")
    share = 100.0 * within / max(1, len(pours))
    print(f"{len(pours)} pours, {len(done)} done, {within} within 5 mm of the target by the simulator's truth ({share:.1f} %).\n")
    print("| container | pours | within 5 mm | mean \\|error\\| mm | bias mm | worst \\|error\\| mm |")
    print("|---|---|---|---|---|---|")
    by = collections.defaultdict(list)
    for c, _, e, _ in done:
        by[c].append(e)
    for c in sorted(by):
        e = by[c]
        n = len(e)
        print(f"| {c} | {n} | {sum(1 for x in e if abs(x) <= 5.0)} | {sum(abs(x) for x in e) / n:.2f} "
              f"| {sum(e) / n:+.2f} | {max(abs(x) for x in e):.1f} |")
    others = [p[3] for p in pours if p[1] != "done"]
    if others:
        print("\nPours that did not end Done:\n")
        for line in others:
            print(f"- `{line}`")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2] if len(sys.argv) > 2 else "?")
