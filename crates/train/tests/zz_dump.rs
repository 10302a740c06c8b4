use burn::tensor::Device;
use posekit_nn::weights::parameter_shapes;
#[test]
fn dump() {
    let d = Device::flex();
    let m = posekit_models::densefusion::DenseFusionArch::tiny().init(7, &d);
    for (p, s) in parameter_shapes(&m) {
        if p.contains("feats.layer1") || p.contains("feats.layer2.0") {
            println!("df {p} {s:?}");
        }
    }
}
