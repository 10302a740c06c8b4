"""Timing helper shared by the PyTorch reference benchmarks (scripts/bench_torch_*.py)."""
import statistics
import time


def measure(fn, runs=20, warmup=3):
    """Median, min and max wall time of `fn` in seconds over `runs` calls after `warmup`."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), min(times), max(times)


def measure_ms(fn, runs=20, warmup=3):
    """`measure` in milliseconds."""
    return tuple(t * 1e3 for t in measure(fn, runs=runs, warmup=warmup))
