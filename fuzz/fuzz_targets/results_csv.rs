//! BOP results CSV parser: any text gives rows or a typed error.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data)
        && let Ok(rows) = posekit_data::bop::parse_results_csv(text, std::path::Path::new("fuzz.csv"))
    {
        assert!(rows.iter().all(|r| r.pose.is_finite() && r.score.is_finite()));
    }
});
