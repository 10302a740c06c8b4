//! SSD300 against torchvision: the full `ssd300_vgg16` key set, shapes and
//! parameter count, and numerical parity of a width/8 SSD300 (torchvision's
//! head, default boxes and post-processing over a VGG16 extractor in
//! torchvision's layout) on weights from the fixtures' shared formula
//! (`scripts/gen_ssd_fixtures.py`).

use std::collections::BTreeMap;

use burn::tensor::{Device, Tensor, TensorData};
use posekit_models::ssd::{
    BoxCoder, DefaultBoxConfig, DefaultBoxes, PostprocessConfig, Ssd300Config, postprocess,
};
use posekit_nn::weights::{LoadOptions, TorchWeights, parameter_count, parameter_shapes};

#[path = "../../nn/tests/common/torch_fixture.rs"]
mod torch_fixture;
use torch_fixture::*;

#[test]
fn torchvision_keys_map_one_to_one_with_equal_shapes() {
    let keys: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(fixture_dir().join("ssd300_vgg16.keys.json")).unwrap(),
    )
    .unwrap();
    let net = Ssd300Config::new(91).init(&Device::flex());
    // 35,641,826 as torchvision's `sum(p.numel() for p in parameters())`.
    assert_eq!(keys["meta"]["parameters"], 35_641_826);
    assert_eq!(parameter_count(&net), 35_641_826);
    let ours: BTreeMap<String, Vec<usize>> = parameter_shapes(&net).into_iter().collect();
    let layout = posekit_models::Ssd300::torch_layout();
    let mut mapped = BTreeMap::new();
    for e in keys["tensors"].as_array().unwrap() {
        let key = e[0].as_str().unwrap();
        let shape = shape_of(&e[1]);
        let path = layout.remap_key(key).unwrap();
        let Some(our_shape) = ours.get(&path) else {
            panic!("{key} → {path}: no such parameter");
        };
        assert_eq!(our_shape, &shape, "{key} → {path}");
        assert!(mapped.insert(path.clone(), key).is_none(), "{path} twice");
    }
    assert_eq!(mapped.len(), 71);
    assert_eq!(mapped.len(), ours.len(), "parameters torchvision lacks");
}

fn image(device: &Device) -> Tensor<4> {
    let v: Vec<f32> = (0..3 * 300 * 300)
        .map(|e| (0.5 + 0.5 * (0.11 * e as f64 + 0.5).sin()) as f32)
        .collect();
    Tensor::from_data(TensorData::new(v, [1, 3, 300, 300]), device)
}

fn host<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().convert::<f32>().try_into_vec().unwrap()
}

#[test]
fn width8_ssd300_matches_torchvision_outputs_priors_and_detections() {
    let fx = load_fixture("ssd300_w8");
    let d = Device::flex();
    let mut net = Ssd300Config::new(5).with_width_divisor(8).init(&d);
    let report = net
        .load_torch(&fx.weights, &LoadOptions::default())
        .unwrap();
    assert!(
        report.missing.is_empty() && report.unused.is_empty(),
        "{report}"
    );
    assert_eq!(report.applied.len(), 71);

    let out = net.forward(image(&d));
    assert_eq!(out.feature_sizes, DefaultBoxes::ssd300_feature_sizes());
    fx.check("bbox_regression", out.bbox_regression.clone());
    fx.check("cls_logits", out.cls_logits.clone());

    let priors =
        DefaultBoxes::generate(&DefaultBoxConfig::ssd300(), [300, 300], &out.feature_sizes)
            .unwrap();
    let anchors: Vec<f32> = priors
        .boxes
        .iter()
        .flat_map(|b| b.to_array().map(|v| v as f32))
        .collect();
    fx.check(
        "anchors",
        Tensor::<2>::from_data(TensorData::new(anchors, [8732, 4]), &d),
    );

    // torchvision's post-processing of its own head outputs, against ours of
    // the same numbers: the same 200 detections in the same order.
    let (_, reg) = &fx.outputs["bbox_regression"];
    let (_, cls) = &fx.outputs["cls_logits"];
    let dets = postprocess(
        reg,
        cls,
        5,
        &priors,
        &BoxCoder::default(),
        &PostprocessConfig::default(),
    )
    .unwrap();
    let (_, boxes) = &fx.outputs["det_boxes"];
    let (_, scores) = &fx.outputs["det_scores"];
    let (_, labels) = &fx.outputs["det_labels"];
    assert_eq!(dets.len(), scores.len());
    for (i, det) in dets.iter().enumerate() {
        assert_eq!(det.class_id, labels[i] as usize, "detection {i}");
        assert!((det.score - scores[i] as f64).abs() < 1e-5, "detection {i}");
        for (a, b) in det.bbox.to_array().iter().zip(&boxes[i * 4..i * 4 + 4]) {
            assert!((a - *b as f64).abs() < 1e-3, "detection {i}: {det:?}");
        }
    }
    // Ours of our own outputs agree on the best detection.
    let ours = postprocess(
        &host(out.bbox_regression),
        &host(out.cls_logits),
        5,
        &priors,
        &BoxCoder::default(),
        &PostprocessConfig::default(),
    )
    .unwrap();
    assert_eq!(ours[0].class_id, dets[0].class_id);
    assert!((ours[0].score - dets[0].score).abs() < 1e-4);
}
