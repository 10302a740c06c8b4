//! Which benchmarks a bench process sets up. `scripts/bench_all.py` runs
//! each benchmark in a process of its own with `POSEKIT_BENCH_ONLY=group/name`,
//! so that the process's peak resident memory is that workload's: the other
//! benchmarks of the file then build neither their networks nor their data.
//! Unset, every benchmark is set up (criterion's own filter still chooses
//! which are timed).

// Each bench target includes this file and uses part of it.
#![allow(dead_code)]

/// Whether the benchmark `group/name` is set up in this process.
pub fn selected(group: &str, name: &str) -> bool {
    match std::env::var("POSEKIT_BENCH_ONLY") {
        Ok(only) => only == format!("{group}/{name}"),
        Err(_) => true,
    }
}

/// Whether any benchmark of `group` is set up in this process.
pub fn group_selected(group: &str) -> bool {
    match std::env::var("POSEKIT_BENCH_ONLY") {
        Ok(only) => only.starts_with(&format!("{group}/")),
        Err(_) => true,
    }
}

/// Ten samples a benchmark; under `scripts/bench_all.py`
/// (`POSEKIT_BENCH_ONLY` set) each sample is one call, as each of the
/// PyTorch script's timed runs is, instead of criterion's growing batches.
pub fn configure(group: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>) {
    group.sample_size(10);
    if std::env::var_os("POSEKIT_BENCH_ONLY").is_some() {
        group.sampling_mode(criterion::SamplingMode::Flat);
    }
}

/// Under `scripts/bench_all.py`, prints this process's peak resident memory
/// (`VmHWM` of `/proc/self/status`, Linux) as `BENCH_PEAK_RSS_KB n`. The
/// process reads it itself: the kernel's `ru_maxrss` of a child spawned by
/// Python counts the parent's memory too.
pub fn report_peak_memory() {
    if std::env::var_os("POSEKIT_BENCH_ONLY").is_none() {
        return;
    }
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    if let Some(kb) = status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<u64>().ok())
    {
        println!("BENCH_PEAK_RSS_KB {kb}");
    }
}
