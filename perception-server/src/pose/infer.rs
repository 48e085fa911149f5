//! Running an OpenPose-family network with ONNX Runtime (`ort`, loaded
//! dynamically).
//!
//! [`PoseNet`] owns one session and the buffers a frame needs: it stretches
//! each image to the network input size with OpenCV's `INTER_CUBIC` (what
//! tf-pose does), packs it into the input tensor in the order and scale the
//! [`ModelDescription`] names, runs the images of one call as one batch
//! (a stereo pair is a batch of two) and keeps the output for the decoder.
//! Buffers are reused from frame to frame.
//!
//! The ONNX Runtime library is found in this order: an explicit path in the
//! config, the `ORT_DYLIB_PATH` environment variable, then the one-line file
//! `models/onnxruntime.path` that `deploy/setup.sh` writes. `models/` is
//! looked for next to the executable (and up to three folders above it) and
//! in the workspace this crate was built from.

use std::fmt;
use std::path::{Path, PathBuf};
use std::sync::{Mutex, PoisonError};

use opencv::core::{Mat, Size, CV_8UC3};
use opencv::prelude::*;
use ort::environment::Environment;
use ort::ep::{self, ExecutionProvider, ExecutionProviderDispatch};
use ort::session::Session;
use ort::value::{TensorRef, ValueType};
use serde::{Deserialize, Serialize};
use sf_shared::config::{check_range, ConfigError, Validate};

use super::model::{ColorOrder, ModelConfig, ModelDescription, Precision, TensorInfo};
use super::{Keypoint, Person, PoseMaps, TensorLayout};

/// Environment variable that names the ONNX Runtime library (ort's convention).
pub const ORT_DYLIB_ENV: &str = "ORT_DYLIB_PATH";
/// File in `models/` holding the absolute path of `libonnxruntime.so`.
pub const ORT_PATH_FILE: &str = "onnxruntime.path";
/// What to run when the library or model is missing.
pub const SETUP_HINT: &str = "run `bash deploy/setup.sh`";

/// An inference failure. Each message is one line and says what to do.
#[derive(Debug, thiserror::Error)]
pub enum InferError {
    /// No ONNX Runtime library could be located.
    #[error("ONNX Runtime library not found: {0}; {SETUP_HINT}")]
    LibraryNotFound(String),
    /// The library exists but could not be loaded.
    #[error("cannot load ONNX Runtime from {path}: {message}; {SETUP_HINT}")]
    LibraryLoad {
        /// The library file.
        path: PathBuf,
        /// The loader's message.
        message: String,
    },
    /// The model file is missing.
    #[error("pose model not found: {0}; {SETUP_HINT}")]
    ModelNotFound(String),
    /// The chosen execution provider cannot be used here.
    #[error("{provider} execution provider unavailable: {reason}")]
    ProviderUnavailable {
        /// `CUDA` or `TensorRT`.
        provider: &'static str,
        /// Why.
        reason: String,
    },
    /// The model's inputs or outputs differ from its description.
    #[error("model {path} does not match its description: {details}")]
    ModelMismatch {
        /// The model file.
        path: PathBuf,
        /// Every difference found.
        details: String,
    },
    /// ONNX Runtime failed.
    #[error("ONNX Runtime failed while {context}: {message}")]
    Ort {
        /// What we were doing.
        context: &'static str,
        /// ONNX Runtime's message.
        message: String,
    },
    /// An input image the network cannot take.
    #[error("image {index} cannot be fed to the network: {reason}")]
    BadImage {
        /// Position in the batch.
        index: usize,
        /// Why.
        reason: String,
    },
    /// OpenCV failed while resizing.
    #[error("OpenCV failed while {context}: {message}")]
    OpenCv {
        /// What we were doing.
        context: &'static str,
        /// OpenCV's message.
        message: String,
    },
}

fn ort_err<E: fmt::Display>(context: &'static str) -> impl Fn(E) -> InferError {
    move |err| InferError::Ort {
        context,
        message: err.to_string(),
    }
}

fn cv_err(context: &'static str) -> impl Fn(opencv::Error) -> InferError {
    move |err| InferError::OpenCv {
        context,
        message: err.message,
    }
}

/// Where the network runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Provider {
    /// ONNX Runtime's CPU kernels (default).
    Cpu,
    /// NVIDIA CUDA (needs the GPU build of ONNX Runtime and a GPU).
    Cuda,
    /// NVIDIA TensorRT, falling back to CUDA for unsupported nodes.
    Tensorrt,
}

/// ONNX Runtime settings of the node's config.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RuntimeConfig {
    /// `libonnxruntime.so`; `None`: `ORT_DYLIB_PATH`, then `models/onnxruntime.path`.
    pub library_path: Option<PathBuf>,
    /// Execution provider.
    pub provider: Provider,
    /// Threads inside one operator; 0: ONNX Runtime's default (one per physical core).
    pub intra_threads: usize,
    /// GPU index for CUDA/TensorRT.
    pub device_id: i32,
    /// Let ONNX Runtime's idle worker threads spin-wait for the next
    /// operator (ONNX Runtime's own default). Off here: spinning threads keep
    /// burning CPU after a run, which slows the decoding, identification and
    /// resizing that follow on a machine with few cores (docs/pose.md has
    /// the measurement).
    pub intra_op_spinning: bool,
}

impl Default for RuntimeConfig {
    fn default() -> Self {
        Self {
            library_path: None,
            provider: Provider::Cpu,
            intra_threads: 0,
            device_id: 0,
            intra_op_spinning: false,
        }
    }
}

impl Validate for RuntimeConfig {
    fn validate(&self, prefix: &str) -> Result<(), ConfigError> {
        check_range(prefix, "intra_threads", self.intra_threads, 0, 256)?;
        check_range(prefix, "device_id", self.device_id, 0, 64)
    }
}

/// Folders that may hold `models/`, most specific first: next to the
/// executable and up to three folders above it (`target/<profile>/` sits two
/// below the workspace), then the workspace this crate was built in.
pub fn models_dirs() -> Vec<PathBuf> {
    let mut dirs = Vec::new();
    if let Ok(exe) = std::env::current_exe() {
        for ancestor in exe.ancestors().skip(1).take(4) {
            dirs.push(ancestor.join("models"));
        }
    }
    let workspace = Path::new(env!("CARGO_MANIFEST_DIR"));
    dirs.push(workspace.parent().unwrap_or(workspace).join("models"));
    let mut unique: Vec<PathBuf> = Vec::with_capacity(dirs.len());
    for dir in dirs {
        if !unique.contains(&dir) {
            unique.push(dir);
        }
    }
    unique
}

/// Finds the ONNX Runtime library: `explicit` (from config), then the
/// `env_value` of `ORT_DYLIB_PATH`, then `onnxruntime.path` in `dirs`.
pub fn resolve_library(
    explicit: Option<&Path>,
    env_value: Option<&std::ffi::OsStr>,
    dirs: &[PathBuf],
) -> Result<PathBuf, InferError> {
    if let Some(path) = explicit {
        return existing(path, "config `runtime.library_path`");
    }
    if let Some(value) = env_value.filter(|v| !v.is_empty()) {
        return existing(Path::new(value), ORT_DYLIB_ENV);
    }
    for dir in dirs {
        let file = dir.join(ORT_PATH_FILE);
        if let Ok(text) = std::fs::read_to_string(&file) {
            let line = text.lines().next().unwrap_or("").trim();
            if line.is_empty() {
                return Err(InferError::LibraryNotFound(format!(
                    "{} is empty",
                    file.display()
                )));
            }
            return existing(Path::new(line), &file.display().to_string());
        }
    }
    Err(InferError::LibraryNotFound(format!(
        "no `runtime.library_path` in config, {ORT_DYLIB_ENV} unset, no {ORT_PATH_FILE} in {}",
        list_dirs(dirs)
    )))
}

fn existing(path: &Path, source: &str) -> Result<PathBuf, InferError> {
    if path.is_file() {
        Ok(path.to_path_buf())
    } else {
        Err(InferError::LibraryNotFound(format!(
            "{} (named by {source}) does not exist",
            path.display()
        )))
    }
}

fn list_dirs(dirs: &[PathBuf]) -> String {
    let names: Vec<String> = dirs.iter().map(|d| d.display().to_string()).collect();
    names.join(", ")
}

/// Finds the model file: `explicit` as given, else the preset's default
/// file name in the first of `dirs` that has it.
pub fn resolve_model(
    explicit: Option<&Path>,
    default_file_name: &str,
    dirs: &[PathBuf],
) -> Result<PathBuf, InferError> {
    if let Some(path) = explicit {
        return if path.is_file() {
            Ok(path.to_path_buf())
        } else {
            Err(InferError::ModelNotFound(format!(
                "{} does not exist",
                path.display()
            )))
        };
    }
    dirs.iter()
        .map(|dir| dir.join(default_file_name))
        .find(|candidate| candidate.is_file())
        .ok_or_else(|| {
            InferError::ModelNotFound(format!("no {default_file_name} in {}", list_dirs(dirs)))
        })
}

/// Wall time of the two inference stages of one call, milliseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct InferTiming {
    /// Resize and packing, all images.
    pub preprocess_ms: f64,
    /// The ONNX Runtime run(s), including copying the output out.
    pub inference_ms: f64,
}

/// One ONNX Runtime session with its buffers.
#[derive(Debug)]
pub struct PoseNet {
    session: Session,
    description: ModelDescription,
    model_path: PathBuf,
    output_name: String,
    /// `Some(n)` when the model's batch dimension is fixed.
    fixed_batch: Option<usize>,
    /// The session's declared input and output (to check a new input size).
    io: (Vec<TensorInfo>, Vec<TensorInfo>),
    input: Vec<f32>,
    resized: Vec<Mat>,
    output: Vec<f32>,
    image_sizes: Vec<(usize, usize)>,
    batch: usize,
}

impl PoseNet {
    /// Loads ONNX Runtime (once per process) and the model, chooses the
    /// execution provider and checks the model against its description.
    pub fn new(model: &ModelConfig, runtime: &RuntimeConfig) -> Result<Self, InferError> {
        let dirs = models_dirs();
        let library = resolve_library(
            runtime.library_path.as_deref(),
            std::env::var_os(ORT_DYLIB_ENV).as_deref(),
            &dirs,
        )?;
        let description = model.description();
        let int8 = match (model.precision, model.path.as_deref()) {
            (Precision::Int8, None) => model.preset.int8_file_name(),
            _ => None,
        };
        let model_path = match int8.map(|name| resolve_model(None, name, &dirs)) {
            Some(Ok(path)) => path,
            found => {
                if found.is_some() {
                    tracing::warn!(
                        "no int8 model in models/ (deploy/setup.sh makes it); running the float model"
                    );
                }
                resolve_model(
                    model.path.as_deref(),
                    model.preset.default_file_name(),
                    &dirs,
                )?
            }
        };
        Self::load(&library, &model_path, description, runtime)
    }

    /// [`PoseNet::new`] with the library and model already located.
    pub fn load(
        library: &Path,
        model_path: &Path,
        description: ModelDescription,
        runtime: &RuntimeConfig,
    ) -> Result<Self, InferError> {
        let environment = environment(library)?;
        let providers = execution_providers(runtime, library)?;
        let mut builder = Session::builder(&environment)
            .map_err(ort_err("creating session options"))?
            .with_execution_providers(providers)
            .map_err(|err| provider_error(runtime.provider, err.to_string()))?;
        builder = builder
            .with_intra_op_spinning(runtime.intra_op_spinning)
            .map_err(ort_err("setting intra-op spinning"))?;
        if runtime.intra_threads > 0 {
            builder = builder
                .with_intra_threads(runtime.intra_threads)
                .map_err(ort_err("setting the thread count"))?;
        }
        let session =
            builder
                .commit_from_file(model_path)
                .map_err(|err| match runtime.provider {
                    Provider::Cpu => InferError::Ort {
                        context: "loading the model",
                        message: format!("{}: {err}", model_path.display()),
                    },
                    gpu => provider_error(gpu, err.to_string()),
                })?;

        let inputs: Vec<TensorInfo> = session.inputs().iter().map(outlet_info).collect();
        let outputs: Vec<TensorInfo> = session.outputs().iter().map(outlet_info).collect();
        let output_index = description.check_io(&inputs, &outputs).map_err(|details| {
            InferError::ModelMismatch {
                path: model_path.to_path_buf(),
                details,
            }
        })?;
        let fixed_batch = inputs
            .first()
            .and_then(|input| input.shape.first())
            .and_then(|&dim| usize::try_from(dim).ok());
        Ok(Self {
            session,
            model_path: model_path.to_path_buf(),
            output_name: outputs[output_index].name.clone(),
            description,
            fixed_batch,
            io: (inputs, outputs),
            input: Vec::new(),
            resized: Vec::new(),
            output: Vec::new(),
            image_sizes: Vec::new(),
            batch: 0,
        })
    }

    /// The description the model was checked against.
    pub fn description(&self) -> &ModelDescription {
        &self.description
    }

    /// The model file.
    pub fn model_path(&self) -> &Path {
        &self.model_path
    }

    /// Runs the network on `images` (8-bit BGR, any size) as one batch.
    /// The results stay in `self` until the next call: read them with
    /// [`PoseNet::maps`] and [`PoseNet::to_image_pixels`].
    pub fn run(&mut self, images: &[&Mat]) -> Result<InferTiming, InferError> {
        let start = sf_shared::monotonic_now();
        self.preprocess(images)?;
        let preprocessed = sf_shared::monotonic_now();
        self.infer()?;
        let done = sf_shared::monotonic_now();
        Ok(InferTiming {
            preprocess_ms: ms(preprocessed - start),
            inference_ms: ms(done - preprocessed),
        })
    }

    /// Number of images of the last [`PoseNet::run`].
    pub fn batch_len(&self) -> usize {
        self.batch
    }

    /// Network output of image `index` of the last run.
    pub fn maps(&self, index: usize) -> Option<PoseMaps<'_>> {
        if index >= self.batch {
            return None;
        }
        let per_image = self.output.len() / self.batch;
        let (width, height) = self.description.output_size();
        Some(PoseMaps {
            data: &self.output[index * per_image..(index + 1) * per_image],
            height,
            width,
            channels: self.description.layout.channel_count(),
            layout: self.description.output_layout,
            input_size: self.input_size(),
        })
    }

    /// Original size `(width, height)` of image `index` of the last run.
    pub fn image_size(&self, index: usize) -> Option<(usize, usize)> {
        self.image_sizes.get(index).copied()
    }

    /// Network input size `(width, height)`.
    pub fn input_size(&self) -> (usize, usize) {
        (
            self.description.input_width_px as usize,
            self.description.input_height_px as usize,
        )
    }

    /// Sets the network input size of the next runs. A model with dynamic
    /// spatial dimensions runs every size in this one session (ONNX
    /// Runtime reuses its arena across shapes), so crops of many sizes
    /// cost no extra sessions and their memory; a model with fixed ones
    /// refuses any size but its own. Sides must be positive multiples of
    /// the model's stride.
    pub fn set_input_size(&mut self, (width_px, height_px): (u32, u32)) -> Result<(), InferError> {
        let current = &self.description;
        if (current.input_width_px, current.input_height_px) == (width_px, height_px) {
            return Ok(());
        }
        let stride = current.stride_px.max(1);
        if width_px == 0
            || height_px == 0
            || !width_px.is_multiple_of(stride)
            || !height_px.is_multiple_of(stride)
        {
            return Err(InferError::BadImage {
                index: 0,
                reason: format!(
                    "network input {width_px}x{height_px} is not a positive multiple of the stride {stride} px"
                ),
            });
        }
        let mut wanted = current.clone();
        wanted.input_width_px = width_px;
        wanted.input_height_px = height_px;
        wanted
            .check_io(&self.io.0, &self.io.1)
            .map_err(|details| InferError::ModelMismatch {
                path: self.model_path.clone(),
                details,
            })?;
        self.description = wanted;
        Ok(())
    }

    /// Maps people decoded from image `index` from network-input pixels to
    /// that image's pixels.
    pub fn to_image_pixels(&self, index: usize, people: &mut [Person]) {
        if let Some(image_size) = self.image_size(index) {
            scale_people(people, self.input_size(), image_size);
        }
    }

    /// First half of [`PoseNet::run`]: stretches and packs `images` into the
    /// input tensor (for benchmarks that time the stages alone).
    pub fn preprocess(&mut self, images: &[&Mat]) -> Result<(), InferError> {
        let (width, height) = self.input_size();
        let plane = width * height;
        let per_image = plane * 3;
        self.batch = images.len();
        self.input.resize(per_image * images.len(), 0.0);
        if self.resized.len() < images.len() {
            self.resized.resize_with(images.len(), Mat::default);
        }
        self.image_sizes.clear();
        let (scale, offset) = self.description.normalisation.scale_offset();
        let swap = self.description.color_order == ColorOrder::Rgb;
        for (index, image) in images.iter().enumerate() {
            if image.typ() != CV_8UC3 || image.empty() {
                return Err(InferError::BadImage {
                    index,
                    reason: format!(
                        "expected a non-empty 8-bit 3-channel BGR image, got {}x{} of OpenCV type {}",
                        image.cols(),
                        image.rows(),
                        image.typ()
                    ),
                });
            }
            self.image_sizes
                .push((image.cols() as usize, image.rows() as usize));
            let target = Size::new(width as i32, height as i32);
            let resized = &mut self.resized[index];
            // tf-pose stretches with INTER_CUBIC (fact sheet §1.3); a camera
            // frame already at the input size is used as is.
            let source: &Mat = if image.size().map_err(cv_err("reading the image size"))? == target
                && image.is_continuous()
            {
                image
            } else {
                opencv::imgproc::resize(
                    image,
                    resized,
                    target,
                    0.0,
                    0.0,
                    opencv::imgproc::INTER_CUBIC,
                )
                .map_err(cv_err("resizing to the network input"))?;
                resized
            };
            let bytes = source.data_bytes().map_err(cv_err("reading pixels"))?;
            let slot = &mut self.input[index * per_image..(index + 1) * per_image];
            pack(
                bytes,
                slot,
                self.description.input_layout,
                swap,
                scale,
                offset,
                plane,
            );
        }
        Ok(())
    }

    /// Second half of [`PoseNet::run`]: runs the network on what the last
    /// [`PoseNet::preprocess`] packed.
    pub fn infer(&mut self) -> Result<(), InferError> {
        let batch = self.batch;
        let per_run = match self.fixed_batch {
            Some(fixed) if fixed != batch => fixed,
            _ => batch,
        };
        if per_run == 0 || !batch.is_multiple_of(per_run) {
            return Err(InferError::BadImage {
                index: 0,
                reason: format!(
                    "the model's batch size is fixed at {per_run}; a batch of {batch} cannot be split into it"
                ),
            });
        }
        let per_image_in = self.input.len() / batch.max(1);
        let per_image_out = self.description.output_shape(1).iter().product::<usize>();
        self.output.resize(per_image_out * batch, 0.0);
        for run in 0..batch / per_run {
            let first = run * per_run;
            let input = &self.input[first * per_image_in..(first + per_run) * per_image_in];
            let shape = self.description.input_shape(per_run);
            let tensor = TensorRef::from_array_view((shape, input))
                .map_err(ort_err("wrapping the input tensor"))?;
            let input_name = self.description.input_name.as_str();
            let outputs = self
                .session
                .run(ort::inputs![input_name => tensor])
                .map_err(ort_err("running the network"))?;
            let value = outputs
                .get(&self.output_name)
                .ok_or_else(|| InferError::Ort {
                    context: "reading the output",
                    message: format!("no output `{}`", self.output_name),
                })?;
            let (shape, data) = value
                .try_extract_tensor::<f32>()
                .map_err(ort_err("reading the output tensor"))?;
            self.description
                .check_output_shape(per_run, shape)
                .map_err(|details| InferError::ModelMismatch {
                    path: self.model_path.clone(),
                    details,
                })?;
            self.output[first * per_image_out..(first + per_run) * per_image_out]
                .copy_from_slice(data);
        }
        Ok(())
    }
}

/// Packs one resized 8-bit 3-channel image into its tensor slot.
fn pack(
    bytes: &[u8],
    slot: &mut [f32],
    layout: TensorLayout,
    swap_rb: bool,
    scale: f32,
    offset: f32,
    plane: usize,
) {
    match (layout, swap_rb, scale == 1.0 && offset == 0.0) {
        // The default model: the tensor is the image's bytes as floats.
        (TensorLayout::Nhwc, false, true) => {
            for (dst, &src) in slot.iter_mut().zip(bytes) {
                *dst = f32::from(src);
            }
        }
        (TensorLayout::Nhwc, _, _) => {
            for (dst, src) in slot.chunks_exact_mut(3).zip(bytes.chunks_exact(3)) {
                for (c, value) in dst.iter_mut().enumerate() {
                    let from = if swap_rb { 2 - c } else { c };
                    *value = f32::from(src[from]) * scale + offset;
                }
            }
        }
        (TensorLayout::Nchw, _, _) => {
            let (first, rest) = slot.split_at_mut(plane);
            let (second, third) = rest.split_at_mut(plane);
            let planes: [&mut [f32]; 3] = if swap_rb {
                [third, second, first]
            } else {
                [first, second, third]
            };
            let [p0, p1, p2] = planes;
            for (i, src) in bytes.chunks_exact(3).take(plane).enumerate() {
                p0[i] = f32::from(src[0]) * scale + offset;
                p1[i] = f32::from(src[1]) * scale + offset;
                p2[i] = f32::from(src[2]) * scale + offset;
            }
        }
    }
}

/// Maps keypoints from network-input pixels to original-image pixels.
///
/// Both use the convention that pixel `i` covers `[i, i+1)`; the resize is a
/// stretch, so the edges of the two images coincide and the map is a pure
/// per-axis scale (OpenCV's own resize is centre-aligned in the same way).
pub fn scale_people(people: &mut [Person], input_size: (usize, usize), image_size: (usize, usize)) {
    // Multiply before dividing, in f64: edges map to edges exactly
    // (368 * 480 / 368 is 480, while 368 * (480 / 368) in f32 is not).
    let scale = |v: f32, image: usize, input: usize| {
        (f64::from(v) * image as f64 / input.max(1) as f64) as f32
    };
    for person in people {
        for keypoint in person.keypoints.iter_mut().flatten() {
            *keypoint = Keypoint {
                x: scale(keypoint.x, image_size.0, input_size.0),
                y: scale(keypoint.y, image_size.1, input_size.1),
                score: keypoint.score,
            };
        }
    }
}

/// The process's ONNX Runtime environment and the library it came from.
/// ONNX Runtime allows one environment per process and loads its library
/// once, so every [`PoseNet`] shares them.
static ENVIRONMENT: Mutex<Option<(PathBuf, Environment)>> = Mutex::new(None);

fn environment(library: &Path) -> Result<Environment, InferError> {
    let mut slot = ENVIRONMENT.lock().unwrap_or_else(PoisonError::into_inner);
    if let Some((loaded, environment)) = slot.as_ref() {
        return if loaded == library {
            Ok(environment.clone())
        } else {
            Err(InferError::LibraryLoad {
                path: library.to_path_buf(),
                message: format!(
                    "this process already loaded ONNX Runtime from {}",
                    loaded.display()
                ),
            })
        };
    }
    let builder = ort::init_from(library).map_err(|err| InferError::LibraryLoad {
        path: library.to_path_buf(),
        message: err.to_string(),
    })?;
    let environment = builder
        .with_name("perception-server")
        .build()
        .map_err(ort_err("creating the environment"))?;
    *slot = Some((library.to_path_buf(), environment.clone()));
    Ok(environment)
}

fn execution_providers(
    runtime: &RuntimeConfig,
    library: &Path,
) -> Result<Vec<ExecutionProviderDispatch>, InferError> {
    let built_without = |name: &'static str| {
        InferError::ProviderUnavailable {
        provider: name,
        reason: format!(
            "the ONNX Runtime library {} was built without it (CPU-only build); install the GPU build (onnxruntime-gpu) and point `runtime.library_path` or models/{ORT_PATH_FILE} at its libonnxruntime.so, or set `provider = \"cpu\"`",
            library.display()
        ),
    }
    };
    let available = |name: &'static str, result: ort::Result<bool>| -> Result<(), InferError> {
        match result {
            Ok(true) => Ok(()),
            Ok(false) => Err(built_without(name)),
            Err(err) => Err(provider_error_named(name, err.to_string())),
        }
    };
    match runtime.provider {
        Provider::Cpu => Ok(vec![ep::CPU::default().build()]),
        Provider::Cuda => {
            available("CUDA", ep::CUDA::is_available())?;
            Ok(vec![ep::CUDA::default()
                .with_device_id(runtime.device_id)
                .build()
                .error_on_failure()])
        }
        Provider::Tensorrt => {
            available("TensorRT", ep::TensorRT::is_available())?;
            Ok(vec![
                ep::TensorRT::default()
                    .with_device_id(runtime.device_id)
                    .build()
                    .error_on_failure(),
                // Nodes TensorRT cannot take run on CUDA.
                ep::CUDA::default()
                    .with_device_id(runtime.device_id)
                    .build(),
            ])
        }
    }
}

fn provider_error(provider: Provider, message: String) -> InferError {
    match provider {
        Provider::Cpu => InferError::Ort {
            context: "registering the CPU execution provider",
            message,
        },
        Provider::Cuda => provider_error_named("CUDA", message),
        Provider::Tensorrt => provider_error_named("TensorRT", message),
    }
}

fn provider_error_named(provider: &'static str, message: String) -> InferError {
    InferError::ProviderUnavailable {
        provider,
        reason: format!(
            "{} (is an NVIDIA GPU with its driver, CUDA and cuDNN present?)",
            message.replace('\n', " ")
        ),
    }
}

fn outlet_info(outlet: &ort::value::Outlet) -> TensorInfo {
    match outlet.dtype() {
        ValueType::Tensor { ty, shape, .. } => TensorInfo {
            name: outlet.name().to_string(),
            is_f32: *ty == ort::value::TensorElementType::Float32,
            element_type: format!("{ty:?}"),
            shape: shape.to_vec(),
        },
        other => TensorInfo {
            name: outlet.name().to_string(),
            is_f32: false,
            element_type: format!("{other:?}"),
            shape: Vec::new(),
        },
    }
}

fn ms(duration: std::time::Duration) -> f64 {
    duration.as_secs_f64() * 1e3
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn library_resolution_order() {
        let dir = tempfile::tempdir().expect("temp dir");
        let lib_a = dir.path().join("liba.so");
        let lib_b = dir.path().join("libb.so");
        let lib_c = dir.path().join("libc.so");
        for lib in [&lib_a, &lib_b, &lib_c] {
            std::fs::write(lib, b"").expect("write lib");
        }
        let models = dir.path().join("models");
        std::fs::create_dir(&models).expect("models dir");
        std::fs::write(models.join(ORT_PATH_FILE), format!("{}\n", lib_c.display()))
            .expect("write path file");
        let dirs = vec![dir.path().join("nowhere"), models.clone()];

        let explicit = resolve_library(Some(&lib_a), Some(lib_b.as_os_str()), &dirs);
        assert_eq!(explicit.expect("explicit"), lib_a);
        let env = resolve_library(None, Some(lib_b.as_os_str()), &dirs);
        assert_eq!(env.expect("env"), lib_b);
        let file = resolve_library(None, None, &dirs);
        assert_eq!(file.expect("path file"), lib_c);
    }

    #[test]
    fn missing_library_names_the_setup_step() {
        let dir = tempfile::tempdir().expect("temp dir");
        let err =
            resolve_library(None, None, &[dir.path().to_path_buf()]).expect_err("nothing to find");
        let message = err.to_string();
        assert!(message.contains("bash deploy/setup.sh"), "{message}");
        assert!(!message.contains('\n'), "{message}");

        let stale = dir.path().join(ORT_PATH_FILE);
        std::fs::write(&stale, "/gone/libonnxruntime.so\n").expect("write");
        let message = resolve_library(None, None, &[dir.path().to_path_buf()])
            .expect_err("stale path")
            .to_string();
        assert!(message.contains("/gone/libonnxruntime.so"), "{message}");

        let message = resolve_library(None, Some(std::ffi::OsStr::new("/nope.so")), &[])
            .expect_err("bad env")
            .to_string();
        assert!(message.contains(ORT_DYLIB_ENV), "{message}");
    }

    #[test]
    fn missing_model_names_the_setup_step() {
        let dir = tempfile::tempdir().expect("temp dir");
        let message = resolve_model(None, "m.onnx", &[dir.path().to_path_buf()])
            .expect_err("no model")
            .to_string();
        assert!(
            message.contains("m.onnx") && message.contains("deploy/setup.sh"),
            "{message}"
        );
        std::fs::write(dir.path().join("m.onnx"), b"").expect("write");
        let found = resolve_model(None, "m.onnx", &[dir.path().to_path_buf()]).expect("found");
        assert_eq!(found, dir.path().join("m.onnx"));
    }

    #[test]
    fn models_dirs_include_the_workspace() {
        let dirs = models_dirs();
        let workspace_models = Path::new(env!("CARGO_MANIFEST_DIR"))
            .parent()
            .expect("crate has a parent")
            .join("models");
        assert!(dirs.contains(&workspace_models), "{dirs:?}");
    }

    #[test]
    fn packing_nhwc_bgr_raw_copies_bytes() {
        let bytes = [1u8, 2, 3, 4, 5, 6];
        let mut slot = [0.0f32; 6];
        pack(&bytes, &mut slot, TensorLayout::Nhwc, false, 1.0, 0.0, 2);
        assert_eq!(slot, [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
    }

    #[test]
    fn packing_nchw_rgb_normalised_makes_planes() {
        // Two BGR pixels: (b, g, r) = (0, 128, 255) and (64, 32, 16).
        let bytes = [0u8, 128, 255, 64, 32, 16];
        let mut slot = [0.0f32; 6];
        pack(
            &bytes,
            &mut slot,
            TensorLayout::Nchw,
            true,
            1.0 / 256.0,
            -0.5,
            2,
        );
        let n = |v: f32| v / 256.0 - 0.5;
        // Planes R, G, B.
        assert_eq!(
            slot,
            [n(255.0), n(16.0), n(128.0), n(32.0), n(0.0), n(64.0)]
        );
    }

    #[test]
    fn packing_nhwc_rgb_swaps_channels() {
        let bytes = [10u8, 20, 30];
        let mut slot = [0.0f32; 3];
        pack(&bytes, &mut slot, TensorLayout::Nhwc, true, 1.0, 0.0, 1);
        assert_eq!(slot, [30.0, 20.0, 10.0]);
    }

    #[test]
    fn keypoints_scale_back_to_the_original_image() {
        let mut people = vec![Person {
            keypoints: vec![
                Some(Keypoint {
                    x: 432.0,
                    y: 368.0,
                    score: 0.9,
                }),
                None,
                Some(Keypoint {
                    x: 216.0,
                    y: 0.0,
                    score: 0.5,
                }),
            ],
            score: 1.0,
        }];
        scale_people(&mut people, (432, 368), (640, 480));
        let k0 = people[0].keypoints[0].expect("kept");
        assert_eq!((k0.x, k0.y, k0.score), (640.0, 480.0, 0.9));
        let k2 = people[0].keypoints[2].expect("kept");
        assert_eq!((k2.x, k2.y), (320.0, 0.0));
        assert!(people[0].keypoints[1].is_none());
    }
}
