#!/usr/bin/env python3
"""Where a benchmark's time goes, per class of operation, in posekit and in PyTorch.

Requirements: Linux `perf` (permission to profile: `perf_event_paranoid` at
most 1, or root), Python 3.10+, torch; the benches built
(`scripts/bench_all.py` builds them, or `cargo bench --no-run`).

For one workload of scripts/bench_all.py's table (its key, criterion's
`group/name`):
- posekit: `perf record` with DWARF call stacks of the bench process
  running that workload alone; each sample goes to the class of the first
  frame, from the leaf up, that names one (a `memcpy` inside the gemm's
  packing counts as convolution; a thread waiting in the kernel under
  rayon's scheduler as thread synchronisation);
- PyTorch: `torch.profiler` over the twin's timed calls
  (`POSEKIT_BENCH_PROFILE`, scripts/benchutil.py), each operator's self CPU
  time to its class.
Both are shares of CPU time (both threads), printed as a Markdown table
with each share's part of the side's wall time per call (share × time a
call, in ms: what that class would cost a call if both threads were busy
alike throughout).

Usage: python3 scripts/profile_ops.py KEY [KEY ...] [--seconds S]
"""
import argparse
import collections
import json
import os
import re
import subprocess
import sys
import tempfile

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_all import ROOT, SCRIPTS, bench_executables, rows  # noqa: E402

# (class, pattern on a posekit frame's symbol), tried from the leaf frame up.
POSEKIT_CLASSES = [
    ("convolution", r"conv_kernels|gemm|im2col|col2im|conv2d|conv_transpose|depthwise|burn_flex::ops::conv|matmul"),
    ("batch norm", r"norm_kernels|batch_norm"),
    ("resize / upsampling", r"ops::resize|interpolate"),
    ("pooling", r"max_pool|avg_pool|adaptive_avg|ops::pool"),
    ("gather / scatter / select", r"gather_scatter|select|gather|scatter|index_|ops::mask"),
    ("concatenation / slices / copies", r"ops::cat|burn_flex::ops::slice|to_contiguous|repeat_dim|expand|ops::flip"),
    ("element-wise", r"ops::binary|ops::unary|ops::activation|ops::silu|ops::comparison|burn_flex::zip|burn_flex::simd"),
    ("reduction", r"ops::reduce|argmax|argmin|cumulative"),
    ("optimizer", r"burn_optim|optim::|adam|rmsprop|sgd"),
    ("allocation / page faults", r"\bmi_|mimalloc|clear_page|page_fault|handle_mm_fault|__rust_alloc|alloc::alloc|raw_vec|do_anonymous_page|memset"),
    ("autodiff bookkeeping", r"burn_autodiff"),
    ("thread synchronisation", r"rayon_core|rayon::|sched_yield|futex|__schedule|finish_task_switch|try_to_wake_up"),
]

# (class, pattern on a PyTorch operator's name).
TORCH_CLASSES = [
    ("convolution", r"conv|mkldnn|addmm|^aten::mm$|bmm|matmul|linear|einsum"),
    ("batch norm", r"batch_norm"),
    ("resize / upsampling", r"upsample|interpolate"),
    ("pooling", r"pool"),
    ("gather / scatter / select", r"gather|scatter|index|select|masked|take|embedding|where"),
    ("concatenation / slices / copies", r"cat|copy|clone|contiguous|stack|slice|narrow|expand|repeat|view|reshape|permute|transpose|unsqueeze|squeeze|split|chunk"),
    ("element-wise", r"add|sub|mul|div|relu|threshold|sigmoid|silu|tanh|exp|log|sqrt|rsqrt|abs|pow|neg|clamp|square|sign|softmax|smooth_l1|cross_entropy|nll|ne$|eq$|lt$|gt$|ge$|le$"),
    ("reduction", r"sum|mean|argmax|argmin|max|min|norm|var|std"),
    ("optimizer", r"Optimizer|_foreach|adam|sgd|rmsprop|lerp"),
    ("allocation / page faults", r"empty|zeros|ones|fill|full|resize_|new_"),
]

CLASS_ORDER = [c for c, _ in POSEKIT_CLASSES] + ["other"]


def classify(frames, classes):
    for sym in frames:
        for name, pattern in classes:
            if re.search(pattern, sym):
                return name
    return "other"


def posekit_profile(key, exe, seconds):
    env = dict(os.environ, POSEKIT_BENCH_ONLY=key, POSEKIT_BENCH_FULL="1")
    with tempfile.TemporaryDirectory(prefix="posekit-perf-") as tmp:
        data = os.path.join(tmp, "perf.data")
        env["CRITERION_HOME"] = tmp
        subprocess.run(["perf", "record", "-q", "-F", "499", "--call-graph", "dwarf,16384", "-o", data, exe,
                        "--bench", "--exact", key, "--noplot", "--warm-up-time", "1",
                        "--measurement-time", str(seconds)], env=env, check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=ROOT)
        group, name = key.split("/")
        with open(os.path.join(tmp, group, name, "new", "sample.json")) as f:
            sample = json.load(f)
        script = subprocess.run(["perf", "script", "--no-inline", "-i", data, "-F", "comm,ip,sym"], check=True,
                                stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True).stdout
    per_call = sorted(t / n for t, n in zip(sample["times"], sample["iters"]))[len(sample["times"]) // 2] * 1e-9
    counts = collections.Counter()
    frames = []
    for line in script.splitlines() + [""]:
        if line.strip() == "":
            if frames:
                counts[classify(frames[1:] or frames, POSEKIT_CLASSES)] += 1
            frames = []
        elif line.startswith((" ", "\t")):
            frames.append(line.strip().split(" ", 1)[-1])
        else:
            frames.append(line.strip())  # the sample's header line (the thread's name)
    return counts, per_call


def torch_profile(row):
    with tempfile.TemporaryDirectory(prefix="posekit-torchprof-") as tmp:
        out = os.path.join(tmp, "ops.json")
        env = dict(os.environ, POSEKIT_BENCH_ONLY=row.key, POSEKIT_BENCH_JSON="1", POSEKIT_BENCH_PROFILE=out)
        proc = subprocess.run([sys.executable, os.path.join(SCRIPTS, row.script), *row.args], env=env, cwd=SCRIPTS,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        if proc.returncode != 0:
            raise RuntimeError(proc.stderr[-2000:])
        with open(out) as f:
            prof = json.load(f)
    counts = collections.Counter()
    for op, us in prof["self_cpu_us"].items():
        counts[classify([op], TORCH_CLASSES)] += us
    return counts, prof["per_call_s"]


def shares(counts):
    total = sum(counts.values()) or 1
    return {c: 100.0 * counts.get(c, 0) / total for c in CLASS_ORDER}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("keys", nargs="+")
    ap.add_argument("--seconds", type=float, default=4.0, help="criterion's measurement time under perf")
    args = ap.parse_args()
    by_key = {r.key: r for r in rows()}
    exes = bench_executables()
    for key in args.keys:
        row = by_key[key]
        pk, pk_call = posekit_profile(key, exes[row.bench], args.seconds)
        tc, tc_call = torch_profile(row)
        ps, ts = shares(pk), shares(tc)
        print(f"\n{row.network}, {row.configuration}, {row.workload} (`{key}`): posekit {pk_call * 1e3:.1f} ms, "
              f"PyTorch {tc_call * 1e3:.1f} ms a call (under the profilers)\n")
        print("| op class | posekit: share of CPU time, ms a call | PyTorch: share of CPU time, ms a call |")
        print("|---|---:|---:|")
        for c in CLASS_ORDER:
            if ps[c] >= 0.5 or ts[c] >= 0.5:
                print(f"| {c} | {ps[c]:.0f} %, {ps[c] * pk_call * 10:.1f} | {ts[c]:.0f} %, {ts[c] * tc_call * 10:.1f} |")


if __name__ == "__main__":
    main()
