//! YCB-Video meta (MAT-file v5) reader: any bytes give a meta or a typed
//! error, never a panic; parsed poses are rigid and one per class.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(meta) = posekit_data::ycbv::parse_meta(data, std::path::Path::new("fuzz-meta.mat")) {
        assert_eq!(meta.poses.len(), meta.class_ids.len());
        assert!(meta.poses.iter().all(|p| p.is_finite()));
        assert!(meta.factor_depth > 0.0);
    }
});
