"""Timing helpers shared by the PyTorch reference benchmarks (scripts/bench_torch_*.py).

Run alone, a script times every workload and prints a line for each. Under
scripts/bench_all.py three environment variables make it one measured
process of the comparison table:

- POSEKIT_BENCH_ONLY=KEY: only the workload KEY (the same name as posekit's
  criterion benchmark, "group/name") is set up and timed; `wanted(KEY)`
  says whether a workload's set-up should run at all;
- POSEKIT_BENCH_JSON=1: each timed workload also prints one line
  `BENCH_JSON {"key": ..., "engine": ..., "times_s": [...]}`, and the
  process's peak resident memory at exit, `BENCH_PEAK_RSS_KB n`;
- POSEKIT_BENCH_ENGINE=onnxruntime: inference workloads that name their
  module (`measure_inference`) are exported with `torch.onnx.export` and
  timed in ONNX Runtime instead of PyTorch, on as many threads as PyTorch
  uses; training workloads are skipped;
- POSEKIT_BENCH_PROFILE=FILE: the timed calls of the selected workload run
  under `torch.profiler`, and FILE gets each operator's self CPU time
  (scripts/profile_ops.py).
"""
import atexit
import collections
import json
import os
import statistics
import sys
import tempfile
import time

ONLY = os.environ.get("POSEKIT_BENCH_ONLY")
JSON = os.environ.get("POSEKIT_BENCH_JSON") == "1"
ENGINE = os.environ.get("POSEKIT_BENCH_ENGINE", "torch")
PROFILE = os.environ.get("POSEKIT_BENCH_PROFILE")


def peak_rss_kb():
    """This process's peak resident memory in KiB (`VmHWM`, Linux), or None."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return None


if JSON:
    # Read by the process itself: a child's `ru_maxrss` counts its parent's memory.
    atexit.register(lambda: print(f"BENCH_PEAK_RSS_KB {peak_rss_kb()}", flush=True))


def wanted(key, inference=False):
    """Whether the workload `key` runs in this process (its set-up included)."""
    if ENGINE != "torch" and not inference:
        return False
    return ONLY is None or ONLY == key


def _times(fn, runs, warmup):
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return times


def _emit(key, times):
    if JSON and key is not None:
        print("BENCH_JSON " + json.dumps({"key": key, "engine": ENGINE, "times_s": times}), flush=True)


def _profiled_times(fn, runs, warmup):
    import torch.profiler

    for _ in range(warmup):
        fn()
    with torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU]) as prof:
        times = _times(fn, runs, 0)
    self_us = collections.Counter()
    for event in prof.key_averages():
        self_us[event.key] += event.self_cpu_time_total
    with open(PROFILE, "w") as f:
        json.dump({"self_cpu_us": dict(self_us), "per_call_s": statistics.median(times)}, f)
    return times


def measure(fn, runs=20, warmup=3, key=None):
    """Median, min and max wall time of `fn` in seconds over `runs` calls after `warmup`."""
    if PROFILE and key is not None and ONLY == key:
        times = _profiled_times(fn, runs, warmup)
    else:
        times = _times(fn, runs, warmup)
    _emit(key, times)
    return statistics.median(times), min(times), max(times)


def measure_ms(fn, runs=20, warmup=3, key=None):
    """`measure` in milliseconds."""
    return tuple(t * 1e3 for t in measure(fn, runs=runs, warmup=warmup, key=key))


def measure_inference(key, fn, module=None, args=(), runs=10, warmup=2):
    """Times the inference workload `key`: `fn()` in PyTorch, or under
    POSEKIT_BENCH_ENGINE=onnxruntime the eval-mode `module(*args)` exported to
    ONNX and run in ONNX Runtime (the same computation as `fn` up to its
    host-side post-processing). Returns (median, min, max) in seconds, or
    None where the workload does not run in this process."""
    if not wanted(key, inference=True):
        return None
    if ENGINE == "torch":
        return measure(fn, runs=runs, warmup=warmup, key=key)
    if module is None:
        print(f"{key}: no ONNX export (the workload is more than one module's forward pass)", file=sys.stderr)
        return None
    run = onnx_runner(module, args)
    return measure(run, runs=runs, warmup=warmup, key=key)


def onnx_runner(module, args):
    """A closure that runs `module(*args)` exported to ONNX in ONNX Runtime."""
    import onnxruntime as ort
    import torch

    module.eval()
    path = os.path.join(tempfile.mkdtemp(prefix="posekit-onnx-"), "model.onnx")
    names = [f"input{i}" for i in range(len(args))]
    with torch.no_grad():
        torch.onnx.export(module, tuple(args), path, input_names=names, opset_version=18, dynamo=True,
                          optimize=True, verbose=False)
    options = ort.SessionOptions()
    options.intra_op_num_threads = torch.get_num_threads()
    options.inter_op_num_threads = 1
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    session = ort.InferenceSession(path, options, providers=["CPUExecutionProvider"])
    feeds = {n: a.detach().numpy() for n, a in zip(names, args)}
    return lambda: session.run(None, feeds)
