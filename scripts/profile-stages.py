#!/usr/bin/env python3
"""Shares of the inference service's CPU time by stage, from collapsed stacks.

    scripts/profile-stages.py COLLAPSED [--bench-table BENCH_MD]

COLLAPSED is `perf script | inferno-collapse-perf --all` output (one line per
distinct stack: `thread;root;...;leaf WEIGHT`; with perf's cpu-clock event the
weight is the samples' period, ns of CPU). Each sample goes to the stage
of the FIRST rule in STAGES (in order) that matches ANY frame of its stack,
so the order matters: the specific stages (model, STFT, decode, ...) come
before the ones that contain them (the worker loop, Zenoh's receive threads).
A pattern is a regular expression searched in each frame's name; thread
patterns (`thread:`) match the stack's first element, perf's thread name.
What no rule matches is "other", whose largest leaf frames are listed.

With --bench-table, the "cores" column is the share times the service CPU
(cores) of the bench's own table (the last row), measured over the same
phase. Prints markdown. Standard library only (scripts/profile.sh runs it).
"""

import argparse
import collections
import re
import sys

# (stage, [patterns]); first matching stage wins. Kernel frames end in `_[k]`.
# `(^|<)` anchors a path at a frame's start or after `<` (`<x::T as y::Tr>::f`,
# `poll<x::F>`). The resonance tracker comes before the STFT: its own FFTs
# (realfft) count as the tracker's. Inlined frames carry short names without
# their module (`decode<pour_proto::v1::AudioFrame, ..>`), hence the `^name<`
# patterns; the bench's subscriber is a callback's type argument.
STAGES = [
    (
        "bench subscriber (latency tally; not the service)",
        [r"[<, ]capacity::measure::", r"^capacity::"],
    ),
    (
        "model step (ONNX Runtime)",
        [r"libonnxruntime", r"onnxruntime::", r"(^|<)Ort", r"(^|<)ort::", r"(^|<)pour_inference::runner::"],
    ),
    ("resonance tracker", [r"(^|<)pour_features::resonance::"]),
    ("STFT", [r"(^|<)pour_features::stft::", r"(^|<)realfft::", r"(^|<)rustfft::", r"(^|<)pour_features::frames::"]),
    (
        "estimate encode and publish",
        [
            r"(^|<)pour_inference::publish::",
            r"(^|<)prost::message::Message::encode",
            r"::encode_raw$",
            r"(^|<)prost::encoding::.*::encode",
            r"(^|<)zenoh::api::publisher::",
            r"(^|<)zenoh::api::builders::publisher::",
            r"^(encode_to_vec|encode_raw|encode)(<|$)",
        ],
    ),
    (
        "protobuf decode",
        [
            r"(^|<)prost::message::Message::decode",
            r"::merge_field$",
            r"(^|<)prost::encoding::.*(merge|decode)",
            r"(^|<)pour_zenoh::decode",
            r"^(decode|merge|merge_loop|merge_repeated|decode_varint)(<|$)",
        ],
    ),
    ("alignment", [r"(^|<)pour_inference::align::"]),
    (
        "fusion, height filter, controller",
        [
            r"(^|<)pour_inference::cell::CellPipeline::on_estimate",
            r"(^|<)pour_inference::cell::CellPipeline::tick",
            r"(^|<)pour_inference::cell::[a-z_]+::",
            r"(^|<)pour_inference::height::",
            r"(^|<)pour_inference::controller::",
            r"(^|<)pour_inference::engine::Engine<.*>::apply",
            r"(^|<)pour_inference::engine::Engine<.*>::tick",
        ],
    ),
    (
        "statistics",
        [
            r"(^|<)pour_inference::stats::",
            r"(^|<)pour_inference::report::",
            r"(^|<)pour_inference::metrics::",
            r"(^|<)pour_inference::worker::snapshot_of",
        ],
    ),
    (
        "Zenoh receive and routing (and the service's router)",
        [
            r"(^|<)zenoh",
            r"(^|<)pour_inference::ingest::",
            r"(^|<)pour_inference::router::",
            r"thread:^(rx|net|acc|tx|app)-\d+$",
        ],
    ),
    (
        "worker loop and engine bookkeeping",
        [r"(^|<)pour_inference::worker::", r"(^|<)pour_inference::engine::", r"(^|<)pour_inference::cell::"],
    ),
]

OTHER = "other"


def compile_rules():
    rules = []
    for stage, patterns in STAGES:
        frame_res, thread_res = [], []
        for p in patterns:
            if p.startswith("thread:"):
                thread_res.append(re.compile(p[len("thread:") :]))
            else:
                frame_res.append(re.compile(p))
        rules.append((stage, frame_res, thread_res))
    return rules


def stage_of(rules, frames):
    thread, stack = frames[0], frames[1:]
    for stage, frame_res, thread_res in rules:
        if any(r.search(thread) for r in thread_res):
            return stage
        for f in stack:
            if any(r.search(f) for r in frame_res):
                return stage
    return OTHER


def read_collapsed(path):
    with open(path, encoding="utf-8", errors="replace") as fh:
        for line in fh:
            line = line.rstrip("\n")
            stack, _, count = line.rpartition(" ")
            if stack and count.isdigit():
                yield stack.split(";"), int(count)


def service_cpu(bench_md):
    """The service CPU (cores) of the last row of the bench's table."""
    header, last = None, None
    with open(bench_md, encoding="utf-8") as fh:
        for line in fh:
            cols = [c.strip() for c in line.strip().strip("|").split("|")]
            if header is None and "service CPU (cores)" in cols:
                header = cols
            elif header and len(cols) == len(header) and not cols[0].startswith("-"):
                last = cols
    if not (header and last):
        return None, None, None
    cpu = float(last[header.index("service CPU (cores)")])
    rt = re.match(r"(\d+) of (\d+)", last[header.index("cells at >= 95 % of 62.5 Hz")])
    return cpu, last[0], rt and (int(rt.group(1)), int(rt.group(2)))


def thread_kind(name):
    return re.sub(r"[-_]?\d+$", "-N", name)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("collapsed")
    ap.add_argument("--bench-table")
    ap.add_argument("--other-frames", type=int, default=12)
    args = ap.parse_args()

    rules = compile_rules()
    by_stage = collections.Counter()
    by_thread = collections.Counter()
    other_leaf = collections.Counter()
    leaf_all = collections.Counter()
    other_incl = collections.Counter()
    total = 0
    for frames, n in read_collapsed(args.collapsed):
        total += n
        by_thread[thread_kind(frames[0])] += n
        stage = stage_of(rules, frames)
        by_stage[stage] += n
        leaf_all[(frames[-1], stage)] += n
        if stage == OTHER:
            other_leaf[frames[-1]] += n
            for f in set(frames[1:]):
                other_incl[f] += n
    if total == 0:
        sys.exit("profile-stages.py: no samples")

    cpu, cells, rt = (None, None, None)
    if args.bench_table:
        cpu, cells, rt = service_cpu(args.bench_table)
    out = print
    out(f"{total / 1e9:.2f} s of CPU sampled in the bench process (the service and the bench's subscriber).")
    if cpu is not None:
        out(f"Cores = share x the service CPU the bench measured over the same phase ({cpu:.2f} cores at {cells} cells).")
    if rt is not None and rt[0] < rt[1]:
        out("")
        out(f"**The service did not keep up in this run** ({rt[0]} of {rt[1]} cells in real time):")
        out("it was short of CPU, so queueing and backlog shape these shares.")
    out("")
    out("| stage | CPU s (perf) | share | cores |")
    out("|---|---|---|---|")
    order = [s for s, _ in STAGES] + [OTHER]
    for s in order:
        n = by_stage.get(s, 0)
        cores = f"{n / total * cpu:.2f}" if cpu is not None else "-"
        out(f"| {s} | {n / 1e9:.2f} | {100 * n / total:.1f} % | {cores} |")
    out("")
    out("### The mapping (first matching stage wins, in this order)")
    out("")
    out("| stage | a frame of the stack matches (regex) |")
    out("|---|---|")
    for s, patterns in STAGES:
        pats = ", ".join(f"`{p}`" for p in patterns).replace("|", "\\|")
        out(f"| {s} | {pats} |")
    out("")
    out("### The largest leaf frames (self time), with their stage")
    out("")
    out("| leaf frame | stage | CPU s | share of all |")
    out("|---|---|---|---|")
    for (f, s), n in leaf_all.most_common(args.other_frames):
        out(f"| `{short(f)}` | {s} | {n / 1e9:.2f} | {100 * n / total:.1f} % |")
    out("")
    out(f'### "other": its largest leaf frames ({by_stage.get(OTHER, 0) / 1e9:.2f} CPU s)')
    out("")
    out("| leaf frame | CPU s | share of all |")
    out("|---|---|---|")
    for f, n in other_leaf.most_common(args.other_frames):
        out(f"| `{short(f)}` | {n / 1e9:.2f} | {100 * n / total:.1f} % |")
    out("")
    out('Frames most often on the stacks of "other" (inclusive):')
    out("")
    out("| frame | CPU s | share of all |")
    out("|---|---|---|")
    for f, n in other_incl.most_common(args.other_frames):
        out(f"| `{short(f)}` | {n / 1e9:.2f} | {100 * n / total:.1f} % |")
    out("")
    out("### By thread")
    out("")
    out("| thread (digits folded) | CPU s | share |")
    out("|---|---|---|")
    for t, n in by_thread.most_common():
        out(f"| {t} | {n / 1e9:.2f} | {100 * n / total:.1f} % |")


def short(frame, limit=110):
    frame = frame.replace("|", "\\|").replace("`", "'")
    return frame if len(frame) <= limit else frame[: limit - 3] + "..."


if __name__ == "__main__":
    main()
