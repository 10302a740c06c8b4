//! Checkpoints that do not fit: another object count, another network, a
//! truncated file. Each is a typed error naming the file and what does not
//! fit, and the network is left as it was.

use burn::tensor::Device;
use posekit_nn::weights::{LoadOptions, WeightsError, load_torch};
use posekit_train::tasks::densefusion::DenseFusionRun;

use crate::fixture::{Fixture, twin_layout};

fn densefusion(objects: usize) -> posekit_models::densefusion::DenseFusion {
    DenseFusionRun::cpu_tiny()
        .model
        .init(objects, &Device::flex())
}
#[test]
fn another_object_count_names_each_head_and_both_shapes() {
    crate::fixture::on_both_kernels(|| {
        let fx = Fixture::load("densefusion");
        assert_eq!(fx.number("objects"), 3.0);
        let file = fx.weights();
        let mut net = densefusion(7);
        let before = posekit_nn::weights::parameter_shapes(&net);
        let err = load_torch(&mut net, &file, &twin_layout(), &LoadOptions::default()).unwrap_err();
        let WeightsError::ShapeMismatch { mismatches, .. } = &err else {
            panic!("expected a shape mismatch, got {err}");
        };
        // The per-object heads: 4, 3 and 1 outputs per object in the
        // estimator, 4 and 3 in the refiner, weights and biases.
        let keys: Vec<&str> = mismatches.iter().map(|m| m.key.as_str()).collect();
        assert_eq!(mismatches.len(), 10, "{keys:?}");
        let r = mismatches
            .iter()
            .find(|m| m.key == "estimator.conv4_r.weight")
            .expect("the rotation head");
        assert_eq!(
            (r.expected.clone(), r.found.clone()),
            (vec![28, 32, 1], vec![12, 32, 1])
        );
        let message = err.to_string();
        let first = &mismatches[0];
        assert!(
            message.contains(&file.display().to_string())
                && message.contains(&first.key)
                && message.contains(&format!("{:?}", first.expected))
                && message.contains(&format!("{:?}", first.found)),
            "{message}"
        );
        // Nothing was written.
        assert_eq!(posekit_nn::weights::parameter_shapes(&net), before);
    })
}

#[test]
fn another_network_is_refused_with_what_the_file_lacks() {
    crate::fixture::on_both_kernels(|| {
        let fx = Fixture::load("rgbd_classifier");
        let file = fx.weights();
        let mut net = densefusion(3);
        let err = load_torch(&mut net, &file, &twin_layout(), &LoadOptions::default()).unwrap_err();
        let WeightsError::Missing { missing, .. } = &err else {
            panic!("expected missing parameters, got {err}");
        };
        assert!(
            missing
                .iter()
                .any(|k| k == "estimator.cnn.feats.conv1.weight")
        );
        let message = err.to_string();
        assert!(
            message.contains(&file.display().to_string()) && message.contains("not in the file"),
            "{message}"
        );
    })
}

#[test]
fn a_truncated_file_is_a_read_error_naming_it() {
    crate::fixture::on_both_kernels(|| {
        let fx = Fixture::load("densefusion");
        let whole = std::fs::read(fx.weights()).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("densefusion_cut.safetensors");
        std::fs::write(&path, &whole[..whole.len() / 2]).unwrap();
        let mut net = densefusion(3);
        let err = load_torch(&mut net, &path, &twin_layout(), &LoadOptions::default()).unwrap_err();
        assert!(matches!(err, WeightsError::Read { .. }), "{err}");
        assert!(
            err.to_string().contains("densefusion_cut.safetensors"),
            "{err}"
        );
    })
}
