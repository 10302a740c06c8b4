//! Loads a torchvision / timm checkpoint into a posekit backbone and prints
//! the load report (applied, missing, unused keys), or the error naming the
//! file and the first offending key.
//!
//! ```sh
//! cargo run --release -p posekit-nn --example load_backbone -- resnet18 resnet18-f37072fd.pth
//! ```
//! Backbones: resnet18, resnet34, resnet50, resnet101, resnetv2_50, vgg16,
//! ssd_vgg16, efficientnet_b0 … efficientnet_b4. Headless backbones report
//! the classifier keys as unused; add `--classifier` to build it too, and
//! `--allow-missing` to accept a file without some parameters (the SSD base's
//! `fc6`/`fc7` are not in a torchvision VGG16 checkpoint).

use std::path::Path;
use std::process::ExitCode;

use burn::tensor::Device;
use posekit_nn::backbones::{
    EfficientNetConfig, EfficientNetVariant, ResNetConfig, ResNetDepth, ResNetV2Config,
    SsdVggBaseConfig, VggConfig,
};
use posekit_nn::weights::{LoadOptions, LoadReport, TorchWeights, WeightsError, parameter_count};

fn load<M: TorchWeights>(
    mut m: M,
    path: &Path,
    options: &LoadOptions,
) -> Result<(LoadReport, usize), WeightsError> {
    let report = m.load_torch(path, options)?;
    Ok((report, parameter_count(&m)))
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let classes = args.iter().any(|a| a == "--classifier").then_some(1000);
    let options = LoadOptions {
        allow_missing: args.iter().any(|a| a == "--allow-missing"),
        ..LoadOptions::default()
    };
    let positional: Vec<&String> = args.iter().filter(|a| !a.starts_with("--")).collect();
    let [name, path] = positional[..] else {
        eprintln!("usage: load_backbone BACKBONE CHECKPOINT [--classifier] [--allow-missing]");
        return ExitCode::from(2);
    };
    let d = Device::flex();
    let path = Path::new(path.as_str());
    let resnet = |depth| ResNetConfig::new(depth).with_num_classes(classes).init(&d);
    let effnet = |v| {
        EfficientNetConfig::new(v)
            .with_num_classes(classes)
            .init(&d)
    };
    let result = match name.as_str() {
        "resnet18" => load(resnet(ResNetDepth::R18), path, &options),
        "resnet34" => load(resnet(ResNetDepth::R34), path, &options),
        "resnet50" => load(resnet(ResNetDepth::R50), path, &options),
        "resnet101" => load(resnet(ResNetDepth::R101), path, &options),
        "resnetv2_50" => load(
            ResNetV2Config::new().with_num_classes(classes).init(&d),
            path,
            &options,
        ),
        "vgg16" => load(
            VggConfig::new().with_num_classes(classes).init(&d),
            path,
            &options,
        ),
        "ssd_vgg16" => load(SsdVggBaseConfig::new().init(&d), path, &options),
        "efficientnet_b0" => load(effnet(EfficientNetVariant::B0), path, &options),
        "efficientnet_b1" => load(effnet(EfficientNetVariant::B1), path, &options),
        "efficientnet_b2" => load(effnet(EfficientNetVariant::B2), path, &options),
        "efficientnet_b3" => load(effnet(EfficientNetVariant::B3), path, &options),
        "efficientnet_b4" => load(effnet(EfficientNetVariant::B4), path, &options),
        other => {
            eprintln!("error: unknown backbone `{other}`");
            return ExitCode::from(2);
        }
    };
    match result {
        Ok((report, params)) => {
            println!("{name}: {params} parameters; {report}");
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
