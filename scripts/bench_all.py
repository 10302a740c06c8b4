#!/usr/bin/env python3
"""Every network's benchmark against its PyTorch twin and ONNX Runtime, one command.

Requirements: Python 3.10+, torch and torchvision, onnx and onnxruntime
(`pip install torch torchvision onnx onnxruntime`), a Rust toolchain.

For each row of the table (a network, a configuration, a training step or
an inference), in `--rounds` interleaved rounds so that drift shows:
- posekit: its criterion benchmark on flex (`cargo bench`'s executable)
  in a process of its own (`POSEKIT_BENCH_ONLY=group/name`: only that
  workload is set up), ten samples of one call each after a warm-up;
- PyTorch: the twin in `scripts/bench_torch_*.py`, the same workload
  alone in its process, ten (twenty for the ResNet-18 and the classifier)
  timed calls after two (three) warm-ups;
- ONNX Runtime, for inference rows: the same PyTorch module exported with
  `torch.onnx.export` and run by ONNX Runtime's CPU provider on as many
  threads as PyTorch uses (rows whose workload is more than one module's
  forward pass have no ONNX column).
Each process reports its own peak resident memory (`VmHWM`) as it exits
(the kernel's `ru_maxrss` of a child spawned from Python would count the
parent's memory); the Python processes' figure includes the interpreter
and torch's libraries (`--baseline` prints what they take alone).

The table (min and median over the rounds of each side's median, the
ratio of the medians, the peak memory) goes to `docs/benchmarks.md` between
the `bench_all SIZES` markers (one table for each `--sizes`), with the
host, date, thread count, commit, the load before the run and the CPU time
the hypervisor took during it (`steal`); the raw figures to
`target/bench-all/results-SIZES.json`.

Usage: python3 scripts/bench_all.py [--rounds N] [--sizes tiny|paper|all]
       [--only SUBSTRING] [--no-onnx] [--no-docs] [--baseline]
"""
import argparse
import datetime
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCRIPTS = os.path.join(ROOT, "scripts")
DOC = os.path.join(ROOT, "docs", "benchmarks.md")


def markers(sizes):
    """The comment lines around the table of one `--sizes` in docs/benchmarks.md."""
    return f"<!-- bench_all {sizes}:begin -->", f"<!-- bench_all {sizes}:end -->"


@dataclass
class Row:
    network: str
    configuration: str
    workload: str  # "training step" or "inference"
    bench: str  # the cargo bench target
    key: str  # criterion's group/name, also the PyTorch script's key
    script: str
    paper: bool = False  # at the papers' sizes
    onnx: bool = True  # inference rows: the workload is one module's forward
    args: list = field(default_factory=list)

    @property
    def inference(self):
        return self.workload != "training step"


def rows():
    out = []

    def add(network, configuration, bench, script, train=None, infer=None, infer_name="inference",
            paper=False, onnx=True, args=()):
        if train:
            out.append(Row(network, configuration, "training step", bench, train, script, paper, False, list(args)))
        if infer:
            out.append(Row(network, configuration, infer_name, bench, infer, script, paper, onnx, list(args)))

    g = "resnet18_8x3x128x128_flex"
    add("ResNet-18 (backbone)", "8×3×128×128", "resnet18", "bench_torch_resnet18.py",
        f"{g}/forward_backward", f"{g}/forward", "inference, batch 8")
    for name, label in (("default", "default, b32"), ("spec_plain", "`spec_plain` (no batch norm), b32")):
        g = f"rgbd_classifier_{name}_64x64_flex"
        add("RGB-D classifier", label, "rgbd_classifier", "bench_torch_rgbd_classifier.py",
            f"{g}/train_step_b32", f"{g}/inference_b32", "inference, b32")
    for name, label, paper in (("cpu_tiny", "`cpu_tiny`, b8", False), ("paper", "paper, b8", True)):
        g = f"densefusion_{name}_b8_flex"
        add("DenseFusion", label, "densefusion", "bench_torch_densefusion.py",
            f"{g}/train_step", f"{g}/estimator_forward", "estimator, b8", paper)
        add("DenseFusion", label, "densefusion", "bench_torch_densefusion.py",
            None, f"{g}/refiner_iteration", "refiner iteration, b8", paper, onnx=False)
    for name, label, paper in (("cpu_tiny", "`cpu_tiny`, b8", False), ("full", "full width, b8", True)):
        g = f"ssd300_{name}"
        add("SSD300", label, "ssd", "bench_torch_ssd.py", f"{g}/train_step_batch8",
            f"{g}/tiled_detection_960x1280", "tiled 1280×960 (20 tiles)", paper,
            args=["--full"] if paper else [])
    for name, label, paper in (("cpu_tiny_b32", "`cpu_tiny`, b32", False), ("paper_640x480_b1", "paper, 640×480, b1", True)):
        add("multi-task VGG16", label, "multitask_vgg", "bench_torch_multitask_vgg.py",
            f"multitask_vgg_train_step_flex/{name}", f"multitask_vgg_inference_flex/{name}",
            "inference, one batch", paper)
    for name, label, size, paper in (("cpu_tiny", "`cpu_tiny`, b8", "160x120", False),
                                     ("full", "posekit's full, 320×240, b8", "320x240", True)):
        g = f"rgbd_unet_{name}"
        add("RGB-D segmentation U-Net", label, "rgbd_unet", "bench_torch_rgbd_unet.py",
            f"{g}/train_step_8x{size}", f"{g}/inference_1x{size}", "inference, one frame", paper,
            args=["--full"] if paper else [])
    f = "keypoint_voting_forward_480x640_flex"
    add("keypoint voting", "`cpu_tiny`, b8", "keypoint_voting", "bench_torch_keypoint_voting.py",
        "keypoint_voting_cpu_tiny_b8_flex/train_step", f"{f}/pvnet_resnet18", "PVNet's ResNet-18, 480×640")
    add("keypoint voting", "paper, 640×480, b1", "keypoint_voting", "bench_torch_keypoint_voting.py",
        "keypoint_voting_paper_640x480_b1_flex/train_step", f"{f}/resnet50v2_pyramid",
        "ResNet-50 v2 pyramid, 480×640", True)
    f = "center_voting_forward_480x640_flex"
    add("centre voting", "`cpu_tiny`, b8 (QLoss)", "center_voting", "bench_torch_center_voting.py",
        "center_voting_cpu_tiny_b8_flex/train_step_qloss", f"{f}/b0", "B0, 480×640")
    add("centre voting", "paper (B4), 640×480, b1 (QLoss)", "center_voting", "bench_torch_center_voting.py",
        "center_voting_paper_640x480_b1_flex/train_step_qloss", f"{f}/b4", "B4, 480×640", True)
    for name, label, size, batch, paper in (("cpu_tiny", "`cpu_tiny`, b8", "160x128", 8, False),
                                            ("default", "SegNet streams, 320×256, b2", "320x256", 2, True)):
        g = f"three_stream_seg_{name}_{size}_flex"
        add("three-stream, segmentation", label, "three_stream", "bench_torch_three_stream.py",
            f"{g}/train_step_b{batch}", f"{g}/segment_frame", "one frame", paper)
    add("three-stream, segmentation", "paper, 640×480", "three_stream", "bench_torch_three_stream.py",
        None, "three_stream_seg_paper_640x480_flex/segment_frame", "one frame", True)
    for name, label, paper in (("cpu_tiny", "`cpu_tiny`, b8", False), ("paper", "paper, b8", True)):
        g = f"three_stream_pose_{name}_flex"
        add("three-stream, pose", label, "three_stream", "bench_torch_three_stream.py",
            f"{g}/train_step_b8", f"{g}/pose_4_objects_refined_x2", "4 objects, 2 refinements", paper,
            onnx=False)
    return out


def bench_executables():
    """cargo bench target name -> its executable, built once before timing."""
    cmd = ["cargo", "bench", "--workspace", "--locked", "--no-run", "--message-format=json"]
    out = subprocess.run(cmd, cwd=ROOT, check=True, stdout=subprocess.PIPE, text=True).stdout
    exes = {}
    for line in out.splitlines():
        try:
            msg = json.loads(line)
        except json.JSONDecodeError:
            continue
        if msg.get("reason") == "compiler-artifact" and "bench" in msg["target"]["kind"] and msg.get("executable"):
            exes[msg["target"]["name"]] = msg["executable"]
    return exes


def run_measured(cmd, env, cwd):
    """Runs `cmd`; returns (stdout, the peak RSS in bytes it reported, wall seconds)."""
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=env, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} exited with {proc.returncode}:\n{proc.stderr[-3000:]}")
    peaks = [int(line.split()[1]) for line in proc.stdout.splitlines() if line.startswith("BENCH_PEAK_RSS_KB ")]
    if len(peaks) != 1:
        raise RuntimeError(f"{' '.join(cmd)} reported no peak memory:\n{proc.stdout[-2000:]}")
    return proc.stdout, peaks[0] * 1024, time.perf_counter() - t0


def posekit_side(row, exe):
    env = dict(os.environ, POSEKIT_BENCH_ONLY=row.key, POSEKIT_BENCH_FULL="1")
    with tempfile.TemporaryDirectory(prefix="posekit-criterion-") as home:
        env["CRITERION_HOME"] = home
        cmd = [exe, "--bench", "--exact", row.key, "--noplot", "--warm-up-time", "1", "--measurement-time", "1"]
        _, rss, wall = run_measured(cmd, env, ROOT)
        group, name = row.key.split("/")
        with open(os.path.join(home, group, name, "new", "sample.json")) as f:
            sample = json.load(f)
    times = [t / n * 1e-9 for t, n in zip(sample["times"], sample["iters"])]
    return {"times_s": times, "rss": rss, "wall_s": wall}


def python_side(row, engine):
    env = dict(os.environ, POSEKIT_BENCH_ONLY=row.key, POSEKIT_BENCH_JSON="1", POSEKIT_BENCH_ENGINE=engine)
    cmd = [sys.executable, os.path.join(SCRIPTS, row.script), *row.args]
    stdout, rss, wall = run_measured(cmd, env, SCRIPTS)
    found = [json.loads(line[len("BENCH_JSON "):]) for line in stdout.splitlines() if line.startswith("BENCH_JSON ")]
    found = [f for f in found if f["key"] == row.key]
    if len(found) != 1:
        raise RuntimeError(f"{row.script} printed {len(found)} results for {row.key}:\n{stdout[-2000:]}")
    return {"times_s": found[0]["times_s"], "rss": rss, "wall_s": wall}


def python_baseline():
    """Peak RSS of a Python process that imports torch and does nothing."""
    code = "import torch, benchutil"
    return run_measured([sys.executable, "-c", code], dict(os.environ, POSEKIT_BENCH_JSON="1"), SCRIPTS)[1]


def posekit_baseline(exe):
    """Peak RSS of a posekit bench process that sets up no workload."""
    env = dict(os.environ, POSEKIT_BENCH_ONLY="none/none")
    return run_measured([exe, "--bench", "--exact", "none/none"], env, ROOT)[1]


def torch_info():
    """PyTorch's and ONNX Runtime's versions and PyTorch's thread count, asked of a child process."""
    code = ("import torch, onnxruntime; "
            "print(torch.__version__, torch.get_num_threads(), onnxruntime.__version__)")
    out = subprocess.run([sys.executable, "-c", code], check=True, stdout=subprocess.PIPE, text=True).stdout
    version, threads, ort = out.split()
    return version, int(threads), ort


def cpu_times():
    with open("/proc/stat") as f:
        fields = [int(x) for x in f.readline().split()[1:]]
    return sum(fields), fields[7] if len(fields) > 7 else 0  # total, steal


def host():
    model = platform.processor() or "unknown CPU"
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    flags = ""
    try:
        with open("/proc/cpuinfo") as f:
            text = f.read()
        flags = "AVX-512" if "avx512f" in text else ("AVX2" if "avx2" in text else "")
    except OSError:
        pass
    mem = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    return f"{model}{', ' + flags if flags else ''}, {os.cpu_count()} cores, {mem:.0f} GiB"


def commit():
    rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, stdout=subprocess.PIPE, text=True).stdout.strip()
    dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT,
                           stdout=subprocess.PIPE, text=True).stdout.strip()
    return rev + (" with uncommitted changes" if dirty else "")


def fmt_time(s):
    if s is None:
        return "—"
    if s >= 1.0:
        return f"{s:.2f} s"
    if s >= 0.1:
        return f"{s * 1e3:.0f} ms"
    return f"{s * 1e3:.1f} ms"


def fmt_mem(b):
    return "—" if b is None else (f"{b / 2**30:.2f} GB" if b >= 2**30 else f"{b / 2**20:.0f} MB")


def summary(results):
    """Min and median over the rounds of each round's median time; the largest peak RSS."""
    if not results:
        return None
    medians = [statistics.median(r["times_s"]) for r in results]
    return {"min": min(medians), "median": statistics.median(medians),
            "rounds": medians, "rss": max(r["rss"] for r in results)}


def table(entries):
    lines = [
        "| network | configuration | workload | posekit min / median | PyTorch min / median | ratio | "
        "peak RSS posekit / PyTorch | memory ratio | ONNX Runtime min / median | ratio to ORT |",
        "|---|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    last = None
    for e in entries:
        row, p, t, o = e["row"], e["posekit"], e["torch"], e.get("onnx")
        same = last == (row.network, row.configuration)
        last = (row.network, row.configuration)
        ratio = f"**{t['median'] / p['median']:.2f}×**" if p and t else "—"
        mem = f"{fmt_mem(p['rss'])} / {fmt_mem(t['rss'])}" if p and t else "—"
        mem_ratio = f"{p['rss'] / t['rss']:.2f}" if p and t else "—"
        ort = f"{fmt_time(o['min'])} / {fmt_time(o['median'])}" if o else "—"
        ort_ratio = f"{o['median'] / p['median']:.2f}×" if o and p else "—"
        lines.append(
            f"| {'' if same else row.network} | {'' if same else row.configuration} | {row.workload} | "
            f"{fmt_time(p['min'])} / {fmt_time(p['median'])} | {fmt_time(t['min'])} / {fmt_time(t['median'])} | "
            f"{ratio} | {mem} | {mem_ratio} | {ort} | {ort_ratio} |")
    return "\n".join(lines)


def write_doc(text, sizes):
    begin, end = markers(sizes)
    with open(DOC) as f:
        doc = f.read()
    if begin not in doc or end not in doc:
        raise RuntimeError(f"{DOC} has no {begin} … {end} section")
    head, rest = doc.split(begin, 1)
    _, tail = rest.split(end, 1)
    with open(DOC, "w") as f:
        f.write(head + begin + "\n" + text.strip() + "\n" + end + tail)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--sizes", choices=["tiny", "paper", "all"], default="all")
    ap.add_argument("--only", help="rows whose key contains this")
    ap.add_argument("--no-onnx", action="store_true")
    ap.add_argument("--no-docs", action="store_true", help="print the table, leave docs/benchmarks.md")
    ap.add_argument("--baseline", action="store_true", help="print the Python baseline RSS and exit")
    args = ap.parse_args()
    if args.baseline:
        print(f"python with torch imported: {fmt_mem(python_baseline())}")
        return
    selected = [r for r in rows()
                if (args.sizes == "all" or (args.sizes == "paper") == r.paper)
                and (args.only is None or args.only in r.key)]
    if not selected:
        sys.exit("no row matches")
    with open("/proc/loadavg") as f:
        load = f.read().split()[0]
    print(f"building the benches; load average {load}", flush=True)
    exes = bench_executables()
    torch_version, threads, ort_version = torch_info()
    baseline = python_baseline()
    idle = posekit_baseline(exes["rgbd_unet"])

    started = datetime.datetime.now(datetime.timezone.utc)
    total0, steal0 = cpu_times()
    results = {r.key + "|" + r.workload: {"row": r, "posekit": [], "torch": [], "onnx": []} for r in selected}
    for round_ in range(args.rounds):
        for r in selected:
            entry = results[r.key + "|" + r.workload]
            sides = [("posekit", lambda: posekit_side(r, exes[r.bench])), ("torch", lambda: python_side(r, "torch"))]
            if r.inference and r.onnx and not args.no_onnx:
                sides.append(("onnx", lambda: python_side(r, "onnxruntime")))
            for side, fn in sides:
                res = fn()
                entry[side].append(res)
                print(f"round {round_ + 1}/{args.rounds} {r.key} {side}: median "
                      f"{fmt_time(statistics.median(res['times_s']))}, peak RSS {fmt_mem(res['rss'])}", flush=True)
    total1, steal1 = cpu_times()
    steal = 100.0 * (steal1 - steal0) / max(1, total1 - total0)
    finished = datetime.datetime.now(datetime.timezone.utc)

    entries = [{"row": v["row"], "posekit": summary(v["posekit"]), "torch": summary(v["torch"]),
                "onnx": summary(v["onnx"])} for v in results.values()]
    header = (
        f"Measured {started:%Y-%m-%d} from {started:%H:%M} to {finished:%H:%M} UTC by "
        f"`python3 scripts/bench_all.py --rounds {args.rounds} --sizes {args.sizes}"
        f"{' --only ' + args.only if args.only else ''}{' --no-onnx' if args.no_onnx else ''}` at commit "
        f"{commit()}: {host()}; posekit on flex (rayon, {os.cpu_count()} threads), PyTorch "
        f"{torch_version} ({threads} threads), ONNX Runtime {ort_version} ({threads} threads). Load average "
        f"before the run {load}; the hypervisor took {steal:.1f} % of the CPU time during it (steal). "
        f"Times: min / median over {args.rounds} rounds of each round's median; ratio = PyTorch's median / "
        f"posekit's (above 1: posekit faster); memory: each side's process peak RSS for that workload alone "
        f"(a Python process with torch imported takes {fmt_mem(baseline)} before any work, "
        f"a posekit bench process {fmt_mem(idle)}); memory ratio = posekit / PyTorch (below 1: posekit smaller).")
    text = header + "\n\n" + table(entries)
    print("\n" + text)
    os.makedirs(os.path.join(ROOT, "target", "bench-all"), exist_ok=True)
    raw = [{"network": e["row"].network, "configuration": e["row"].configuration, "workload": e["row"].workload,
            "key": e["row"].key, **{s: results[e["row"].key + "|" + e["row"].workload][s] for s in ("posekit", "torch", "onnx")}}
           for e in entries]
    with open(os.path.join(ROOT, "target", "bench-all", f"results-{args.sizes}.json"), "w") as f:
        json.dump({"header": header, "rows": raw}, f, indent=1)
    if not args.no_docs:
        write_doc(text, args.sizes)
        print(f"\nwrote the table into {os.path.relpath(DOC, ROOT)}")


if __name__ == "__main__":
    main()
