use burn::tensor::Device;
use posekit_nn::weights::parameter_shapes;
#[test]
fn dump() {
    let d = Device::flex();
    let m = posekit_models::three_stream_seg::ThreeStreamSegConfig::new(2)
        .with_widths(vec![8, 16, 16])
        .with_convs(vec![1, 1, 2])
        .init(&d);
    for (p, s) in parameter_shapes(&m) {
        if !p.contains("running") && !p.contains("beta") {
            println!("ts {p} {s:?}");
        }
    }
    let m = posekit_models::three_stream_pose::ThreeStreamPoseArch::tiny()
        .init(3, &d)
        .unwrap();
    for (p, s) in parameter_shapes(&m) {
        if !p.contains("running")
            && !p.contains("beta")
            && !p.contains("feats.layer")
            && !p.contains("refiner")
        {
            println!("tp {p} {s:?}");
        }
    }
}
