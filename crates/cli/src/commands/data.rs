//! `posekit synth`, `doctor` and `convert`.

use posekit_data::doctor::Verdict;
use posekit_data::synth::meshes::BuiltinObject;
use posekit_data::synth::user::load_bop_models;
use posekit_data::synth::{SynthConfig, SyntheticGenerator, check_split_name};
use std::process::ExitCode;

use super::{Failure, Message, NOT_A_RESULT, fail, settings_over, write_file};
use crate::out::{say, warn_line};
use crate::{ConvertArgs, DoctorArgs, SourceFormat, SynthArgs, SynthPreset};

pub fn synth(args: SynthArgs) -> Result<ExitCode, Failure> {
    let SynthArgs {
        out,
        split,
        scenes,
        frames_per_scene,
        objects,
        seed,
        config,
        preset,
        object,
        models,
        overwrite,
    } = args;
    if object.is_some() && !matches!(preset, SynthPreset::Linemod) {
        return fail("--object: only --preset linemod has a target object");
    }
    let base = match preset {
        SynthPreset::Classic => SynthConfig::default(),
        // clap requires --object with this preset.
        SynthPreset::Linemod => SynthConfig::linemod(object.as_deref().unwrap_or_default()),
        SynthPreset::Occlusion => SynthConfig::occlusion(),
        SynthPreset::Ycbv => SynthConfig::ycbv(),
    };
    let mut c: SynthConfig = settings_over(base, config.as_deref())?;
    if let Some(s) = scenes {
        c.scenes = s;
    }
    if let Some(f) = frames_per_scene {
        c.frames_per_scene = f;
    }
    if let Some(s) = seed {
        c.seed = s;
    }
    if let Some(names) = objects {
        c.objects = names
            .iter()
            .map(|n| {
                BuiltinObject::EVERY
                    .into_iter()
                    .find(|o| o.name() == n.trim())
                    .ok_or_else(|| {
                        Message(format!(
                            "--objects: unknown object `{n}`; known: {}",
                            BuiltinObject::EVERY.map(|o| o.name()).join(", ")
                        ))
                    })
            })
            .collect::<Result<_, _>>()?;
    }
    if let (Some(target), None) = (&object, &models)
        && !c.objects.iter().any(|o| o.name() == target)
    {
        return fail(format!(
            "--object: `{target}` is not among the objects drawn ({}); name it in --objects \
             too, or pick one of those",
            c.objects
                .iter()
                .map(|o| o.name())
                .collect::<Vec<_>>()
                .join(", ")
        ));
    }
    let generator = match models {
        Some(dir) => SyntheticGenerator::with_objects(c, load_bop_models(&dir)?)?,
        None => SyntheticGenerator::new(c)?,
    };
    check_split_name(&split)?;
    let target = out.join(&split);
    let holds_files = std::fs::read_dir(&target).is_ok_and(|mut d| d.next().is_some());
    if holds_files {
        if !overwrite {
            return fail(format!(
                "{}: the split already holds files; --overwrite replaces it",
                target.display()
            ));
        }
        std::fs::remove_dir_all(&target)
            .map_err(|e| Message(format!("{}: {e}", target.display())))?;
    }
    let summary = generator.write_bop(&out, &split)?;
    say!(
        "wrote {}/{split}: {} scenes, {} frames, {} instances",
        out.display(),
        summary.scenes,
        summary.frames,
        summary.instances
    );
    Ok(ExitCode::SUCCESS)
}

pub fn doctor(args: DoctorArgs) -> Result<ExitCode, Failure> {
    let DoctorArgs {
        data,
        dir,
        json,
        allow_incomplete,
    } = args;
    let dir = data
        .or(dir)
        .ok_or_else(|| Message("--data: the dataset root is missing".into()))?;
    let report = posekit_data::doctor::doctor(&dir, &Default::default())?;
    say!("{}", report.to_markdown());
    if let Some(p) = json {
        write_file(&p, &report.to_json())?;
    }
    Ok(match report.verdict {
        Verdict::Passed => ExitCode::SUCCESS,
        Verdict::Incomplete if allow_incomplete => ExitCode::SUCCESS,
        Verdict::Incomplete => {
            warn_line!(
                "error: {}: some checks could not run on every item (listed under \"Not checked\"); \
                 --allow-incomplete accepts it",
                dir.display()
            );
            ExitCode::from(NOT_A_RESULT)
        }
        Verdict::Failed => ExitCode::FAILURE,
    })
}

pub fn convert(args: ConvertArgs) -> Result<ExitCode, Failure> {
    let ConvertArgs {
        format,
        data,
        src,
        out,
        split,
        image_set,
        objects,
        source_split,
    } = args;
    let src = data
        .or(src)
        .ok_or_else(|| Message("--data: the source dataset root is missing".into()))?;
    match format {
        SourceFormat::Ycbv => {
            let list = src.join(&image_set);
            let mut frames = Vec::new();
            for line in posekit_data::ycbv::read_image_set(&list)? {
                let Some((scene, im)) = line.split_once('/') else {
                    return fail(format!("{}: `{line}` is not SCENE/FRAME", list.display()));
                };
                let (Ok(s), Ok(i)) = (scene.parse::<u32>(), im.parse::<u32>()) else {
                    return fail(format!("{}: `{line}` is not SCENE/FRAME", list.display()));
                };
                frames.push((s, i, src.join("data").join(scene).join(im)));
            }
            posekit_data::ycbv::convert_to_bop(&src.join("models"), &frames, &out, &split)?;
            say!(
                "converted {} YCB-Video frames to {}/{split}",
                frames.len(),
                out.display()
            );
        }
        SourceFormat::Linemod => {
            let ids = match objects {
                Some(ids) => ids,
                None => posekit_data::linemod::read_models_info(&src)?
                    .keys()
                    .copied()
                    .collect(),
            };
            posekit_data::linemod::convert_to_bop(&src, &ids, &source_split, &out, &split)?;
            say!(
                "converted LINEMOD objects {ids:?} to {}/{split}",
                out.display()
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}
