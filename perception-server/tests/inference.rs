//! The real `mobilenet_thin` model through ONNX Runtime on real images:
//! output shape and channel content, batching, wrong models, execution
//! providers. Needs `bash deploy/setup.sh` (library and model); without the
//! model these tests fail naming it in CI and under `deploy/test.sh`, and
//! print a SKIP line for a developer (`sf_shared::test_support`).

mod common;

use opencv::prelude::*;
use perception_server::pose::infer::{InferError, PoseNet, Provider, RuntimeConfig};
use perception_server::pose::model::{ModelConfig, Preset};
use perception_server::pose::{PoseMaps, TensorLayout};

fn net() -> PoseNet {
    PoseNet::new(&ModelConfig::default(), &RuntimeConfig::default())
        .unwrap_or_else(|err| panic!("{err}"))
}

fn channel_max(maps: &PoseMaps<'_>, channel: usize) -> f32 {
    assert_eq!(maps.layout, TensorLayout::Nhwc);
    maps.data
        .iter()
        .skip(channel)
        .step_by(maps.channels)
        .fold(f32::MIN, |m, &v| m.max(v))
}

#[test]
fn output_has_57_channels_at_stride_8_and_sane_values() {
    if !common::model_present("inference output_has_57_channels_at_stride_8_and_sane_values") {
        return;
    }
    let mut net = net();
    let image = common::read_bgr(&common::real_image("basketball1.png"));
    let timing = net.run(&[&image]).expect("inference");
    assert!(timing.inference_ms > 0.0);
    let maps = net.maps(0).expect("one image");
    assert_eq!((maps.width, maps.height, maps.channels), (54, 46, 57));
    assert_eq!(maps.input_size, (432, 368));
    assert_eq!(maps.data.len(), 54 * 46 * 57);
    assert!(maps.data.iter().all(|v| v.is_finite()));
    // Heatmaps are trained in [0, 1] and PAF components in [-1, 1]; the raw
    // linear outputs overshoot a little but stay near those ranges.
    assert!(maps.data.iter().all(|v| v.abs() < 3.0));
    // A person is in view: the neck heatmap (1) peaks high somewhere, and
    // the background channel (18) is high where nobody is.
    assert!(
        channel_max(&maps, 1) > 0.5,
        "neck max {}",
        channel_max(&maps, 1)
    );
    assert!(channel_max(&maps, 18) > 0.8);
    assert_eq!(
        net.image_size(0),
        Some((image.cols() as usize, image.rows() as usize))
    );
}

#[test]
fn an_empty_scene_has_no_strong_part_peaks() {
    if !common::model_present("inference an_empty_scene_has_no_strong_part_peaks") {
        return;
    }
    let mut net = net();
    let image = common::read_bgr(&common::real_image("aloeL.jpg"));
    net.run(&[&image]).expect("inference");
    let maps = net.maps(0).expect("one image");
    let strongest = (0..18)
        .map(|c| channel_max(&maps, c))
        .fold(f32::MIN, f32::max);
    assert!(
        strongest < 0.5,
        "strongest part response {strongest} on a plant"
    );
}

#[test]
fn a_pair_runs_as_one_batch_and_matches_single_runs() {
    if !common::model_present("inference a_pair_runs_as_one_batch_and_matches_single_runs") {
        return;
    }
    let mut net = net();
    let left = common::read_bgr(&common::real_image("basketball1.png"));
    let right = common::read_bgr(&common::real_image("messi5.jpg"));
    net.run(&[&left, &right]).expect("pair");
    assert_eq!(net.batch_len(), 2);
    let pair: Vec<Vec<f32>> = (0..2)
        .map(|i| net.maps(i).expect("batch element").data.to_vec())
        .collect();
    assert!(net.maps(2).is_none());
    for (i, image) in [&left, &right].into_iter().enumerate() {
        net.run(&[image]).expect("single");
        let single = net.maps(0).expect("one image").data;
        let worst = single
            .iter()
            .zip(&pair[i])
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(
            worst < 1e-3,
            "image {i}: batch and single differ by {worst}"
        );
    }
    assert_ne!(pair[0], pair[1]);
}

#[test]
fn a_model_that_does_not_match_its_description_is_refused() {
    if !common::model_present("inference a_model_that_does_not_match_its_description_is_refused") {
        return;
    }
    let model = ModelConfig {
        preset: Preset::CmuBody25,
        path: Some(common::workspace_root().join(common::MODEL)),
        ..ModelConfig::default()
    };
    let err =
        PoseNet::new(&model, &RuntimeConfig::default()).expect_err("mobilenet_thin is not BODY_25");
    let message = err.to_string();
    assert!(matches!(err, InferError::ModelMismatch { .. }), "{message}");
    assert!(message.contains("input is named `image:0`"), "{message}");
    assert!(message.contains("78"), "{message}");
    assert!(!message.contains('\n'), "{message}");
}

#[test]
fn a_file_that_is_not_a_model_is_a_clear_error() {
    let dir = tempfile::tempdir().expect("temp dir");
    let junk = dir.path().join("junk.onnx");
    std::fs::write(&junk, b"not a model").expect("write");
    let model = ModelConfig {
        path: Some(junk),
        ..ModelConfig::default()
    };
    let message = PoseNet::new(&model, &RuntimeConfig::default())
        .expect_err("junk")
        .to_string();
    assert!(message.contains("junk.onnx"), "{message}");
}

#[test]
fn cpu_thread_count_is_configurable() {
    if !common::model_present("inference cpu_thread_count_is_configurable") {
        return;
    }
    let runtime = RuntimeConfig {
        intra_threads: 1,
        ..RuntimeConfig::default()
    };
    let mut net =
        PoseNet::new(&ModelConfig::default(), &runtime).unwrap_or_else(|err| panic!("{err}"));
    let image = common::read_bgr(&common::real_image("messi5.jpg"));
    net.run(&[&image]).expect("inference with one thread");
    assert_eq!(net.maps(0).expect("output").channels, 57);
}

/// With a GPU and the GPU build of ONNX Runtime, CUDA runs the model; on
/// a CPU-only machine or library it must say clearly that it cannot.
#[test]
fn cuda_is_used_or_reported_unavailable() {
    if !common::model_present("inference cuda_is_used_or_reported_unavailable") {
        return;
    }
    for provider in [Provider::Cuda, Provider::Tensorrt] {
        let runtime = RuntimeConfig {
            provider,
            ..RuntimeConfig::default()
        };
        match PoseNet::new(&ModelConfig::default(), &runtime) {
            Ok(mut net) => {
                let image = common::read_bgr(&common::real_image("messi5.jpg"));
                net.run(&[&image]).expect("GPU inference");
                assert_eq!(net.maps(0).expect("output").channels, 57);
                eprintln!("{provider:?}: ran on the GPU");
            }
            Err(err @ InferError::ProviderUnavailable { .. }) => {
                let message = err.to_string();
                assert!(!message.contains('\n'), "{message}");
                assert!(message.contains("unavailable"), "{message}");
                eprintln!("SKIPPED {provider:?} inference (no usable GPU here): {message}");
            }
            Err(other) => panic!("{provider:?} failed without saying it is unavailable: {other}"),
        }
    }
}
