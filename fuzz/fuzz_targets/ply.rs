//! PLY reader: any bytes give a mesh or a typed error, never a panic, and a
//! parsed mesh only refers to vertices it has.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(mesh) = posekit_data::ply::parse_ply(data, std::path::Path::new("fuzz.ply")) {
        let n = mesh.positions.len();
        assert!(mesh.faces.iter().all(|f| f.iter().all(|&v| (v as usize) < n)));
        assert!(mesh.positions.iter().all(|p| p.coords.iter().all(|c| c.is_finite())));
    }
});
