//! The pipeline file (`pipelines/<task>.toml`): one typed, validated config for every stage.
//!
//! Parsing rejects unknown keys and wrong types (the toml error names the key and line);
//! `validate` then checks values and every error names its key, e.g. `ingest.crop_min[2]`.
//! Defaults follow ARCHITECTURE.md and the official Canonical Policy implementation.

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

use crate::action::ActionKind;
use crate::cloud::PadPolicy;

/// Why a pipeline file was rejected. Every variant names the file; value errors name the key.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{path}: cannot read pipeline file")]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("{path}: `{key}`: {message}")]
    Invalid {
        path: PathBuf,
        key: String,
        message: String,
    },
    /// The resolved config could not be written as TOML (e.g. a path that is not UTF-8): its
    /// text is the provenance and config hash of every output, so there is no fallback.
    #[error("the resolved pipeline cannot be written as TOML (provenance and config hash)")]
    Serialize {
        #[source]
        source: toml::ser::Error,
    },
}

/// The whole pipeline file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Pipeline {
    #[serde(default)]
    pub run: RunConfig,
    pub ingest: IngestConfig,
    #[serde(default)]
    pub canon: CanonConfig,
    #[serde(default)]
    pub train: TrainConfig,
    #[serde(default)]
    pub eval: EvalConfig,
}

/// `[run]`: what `canopy run` reads and where every stage writes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    /// Bags (rosbag2 directories, `.db3`, `.mcap`) or folders to search, relative to the
    /// directory `canopy run` is started in.
    #[serde(default)]
    pub inputs: Vec<PathBuf>,
    /// Root of every stage's output: `<output_dir>/clouds`, `/canonical`, `/train`, `/eval`.
    #[serde(default = "default_output_dir")]
    pub output_dir: PathBuf,
    /// Root of the stages' caches (per-bag parts, finalize's scratch): `<cache_dir>/clouds`,
    /// `/canonical`, relative like `output_dir`; on the outputs' filesystem. Unset: each
    /// output's sibling `<output>.cache` (`out/clouds.cache`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cache_dir: Option<PathBuf>,
}

impl Default for RunConfig {
    fn default() -> Self {
        RunConfig {
            inputs: Vec::new(),
            output_dir: default_output_dir(),
            cache_dir: None,
        }
    }
}

fn default_output_dir() -> PathBuf {
    PathBuf::from("out")
}

/// Which clock a message is placed on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TimeSource {
    /// `header.stamp` of each message (default).
    Header,
    /// The bag's receive (log) time.
    Receive,
}

/// Where the camera extrinsic comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Extrinsics {
    /// `camera_to_base` from the pipeline file.
    Fixed,
    /// `base_frame <- CameraInfo.frame_id` looked up through `/tf_static` and `/tf`.
    Tf,
}

/// `camera_to_base`: p_base = R(rotation_xyzw) · p_cam + translation, p_cam in the depth
/// image's optical frame (z forward, x right, y down).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigidTransform {
    /// Metres.
    pub translation: [f64; 3],
    /// Unit quaternion (x, y, z, w), as ROS stores it.
    pub rotation_xyzw: [f64; 4],
}

/// `[ingest]`: bags -> synced, cropped, FPS-sampled clouds with EE state and action.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IngestConfig {
    /// The task's text, stored in `meta/tasks.parquet`.
    pub task: String,
    /// `robot_type` in `meta/info.json`.
    #[serde(default = "default_robot_type")]
    pub robot_type: String,
    /// `sensor_msgs/msg/Image` (16UC1 / 32FC1) or `CompressedImage` (png compressedDepth).
    pub depth_topic: String,
    /// Optional colour registered to depth (`Image` rgb8/bgr8/rgba8/bgra8 or jpeg/png `CompressedImage`).
    #[serde(default)]
    pub color_topic: Option<String>,
    /// `sensor_msgs/msg/CameraInfo` of the depth image (K, D, frame_id).
    pub camera_info_topic: String,
    /// `geometry_msgs/msg/PoseStamped` or `TransformStamped` of the end effector in the base frame.
    pub ee_pose_topic: String,
    /// `sensor_msgs/msg/JointState` or `std_msgs/msg/Float32|Float64` gripper width.
    pub gripper_topic: String,
    /// For a JointState gripper: the joint whose position is the width. Unset: the sum of all
    /// positions (a two-finger gripper's width, e.g. Franka's `panda_finger_joint1 + 2`).
    #[serde(default)]
    pub gripper_joint: Option<String>,
    /// Commanded target pose; unset: the next kept frame's state is the action.
    #[serde(default)]
    pub action_topic: Option<String>,
    /// How actions are formed (ARCHITECTURE.md "Actions"): `"absolute"` or `"relative"`.
    #[serde(default = "default_control")]
    pub control: ActionKind,
    /// Tick rate of the dataset (Hz); the paper uses 10.
    #[serde(default = "default_rate_hz")]
    pub rate_hz: f64,
    /// Oldest a non-depth message may be, relative to the depth frame's stamp (ms).
    #[serde(default = "default_max_age_ms")]
    pub max_age_ms: f64,
    /// Interpolate pose streams (lerp + slerp) between their neighbours of the depth stamp.
    #[serde(default = "default_true")]
    pub interpolate_poses: bool,
    #[serde(default = "default_time_source")]
    pub time_source: TimeSource,
    /// Units per metre of 16UC1 depth (1000 = millimetres).
    #[serde(default = "default_depth_scale")]
    pub depth_scale: f64,
    /// Valid depth range (m); outside it a pixel is invalid.
    #[serde(default = "default_depth_min_m")]
    pub depth_min_m: f64,
    #[serde(default = "default_depth_max_m")]
    pub depth_max_m: f64,
    #[serde(default = "default_extrinsics")]
    pub extrinsics: Extrinsics,
    /// Required when `extrinsics = "fixed"`.
    #[serde(default)]
    pub camera_to_base: Option<RigidTransform>,
    /// The robot base frame (TF lookups and documentation).
    #[serde(default = "default_base_frame")]
    pub base_frame: String,
    /// Axis-aligned crop box in the base frame (m), inclusive.
    pub crop_min: [f64; 3],
    pub crop_max: [f64; 3],
    /// Points per frame after farthest point sampling.
    #[serde(default = "default_n_points")]
    pub n_points: usize,
    /// Index (into the cropped, row-major list) of the first FPS pick.
    #[serde(default)]
    pub fps_start: usize,
    /// A frame with fewer valid cropped points than `n_points`: `"drop"` it (counted) or
    /// `"pad"` the FPS selection cyclically.
    #[serde(default = "default_too_few_points")]
    pub too_few_points: PadPolicy,
    /// Accept a CameraInfo with non-zero distortion and deproject with the pinhole model anyway
    /// (only when D is known to be negligible; default: such a bag is an error).
    #[serde(default)]
    pub ignore_distortion: bool,
    /// Store `observation.colors` when `color_topic` is set.
    #[serde(default = "default_true")]
    pub store_colors: bool,
}

fn default_robot_type() -> String {
    "unknown".into()
}
fn default_control() -> ActionKind {
    ActionKind::Absolute
}
fn default_rate_hz() -> f64 {
    10.0
}
fn default_max_age_ms() -> f64 {
    100.0
}
fn default_true() -> bool {
    true
}
fn default_time_source() -> TimeSource {
    TimeSource::Header
}
fn default_depth_scale() -> f64 {
    1000.0
}
fn default_depth_min_m() -> f64 {
    0.1
}
fn default_depth_max_m() -> f64 {
    3.0
}
fn default_extrinsics() -> Extrinsics {
    Extrinsics::Fixed
}
fn default_base_frame() -> String {
    "base_link".into()
}
fn default_n_points() -> usize {
    1024
}
fn default_too_few_points() -> PadPolicy {
    PadPolicy::Drop
}

/// Rotation estimator of the canonical frame (ARCHITECTURE.md "Canonicalization").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Estimator {
    None,
    Translation,
    Pca,
    Vn,
}

/// Symmetry group canonicalized away.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Group {
    So3,
    So2,
}

/// `[canon]`: canonical frames, canonical clouds/state/action, kNN.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CanonConfig {
    #[serde(default = "default_estimator")]
    pub estimator: Estimator,
    #[serde(default = "default_group")]
    pub group: Group,
    /// Neighbours per point, the point itself included (official code: 10).
    #[serde(default = "default_knn")]
    pub knn: usize,
    /// `vn` weights from a trainer checkpoint; unset: seeded random init (the paper's "frozen").
    #[serde(default)]
    pub vn_checkpoint: Option<PathBuf>,
    #[serde(default)]
    pub vn_seed: u64,
}

impl Default for CanonConfig {
    fn default() -> Self {
        CanonConfig {
            estimator: default_estimator(),
            group: default_group(),
            knn: default_knn(),
            vn_checkpoint: None,
            vn_seed: 0,
        }
    }
}

fn default_estimator() -> Estimator {
    Estimator::Pca
}
fn default_group() -> Group {
    Group::So3
}
fn default_knn() -> usize {
    10
}

/// Denoising head.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Head {
    Diffusion,
    FlowMatching,
}

/// Where the canonical rotation comes from during training.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RotationSource {
    /// From the canonical dataset (`canon` stage).
    Precomputed,
    /// VN estimator trained end to end inside the model.
    Learned,
}

/// `[train]`: defaults of the official implementation (ARCHITECTURE.md "Trainer").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    #[serde(default = "d_horizon")]
    pub horizon: usize,
    #[serde(default = "d_n_obs_steps")]
    pub n_obs_steps: usize,
    #[serde(default = "d_n_action_steps")]
    pub n_action_steps: usize,
    #[serde(default = "d_encoder_hidden")]
    pub encoder_hidden: usize,
    #[serde(default = "d_vn_hidden")]
    pub vn_hidden: usize,
    #[serde(default = "d_vn_layers")]
    pub vn_layers: usize,
    #[serde(default = "d_down_dims")]
    pub down_dims: Vec<usize>,
    #[serde(default = "d_kernel_size")]
    pub kernel_size: usize,
    #[serde(default = "d_n_groups")]
    pub n_groups: usize,
    #[serde(default = "d_step_embed_dim")]
    pub step_embed_dim: usize,
    #[serde(default = "d_train_timesteps")]
    pub num_train_timesteps: usize,
    #[serde(default = "d_inference_steps")]
    pub num_inference_steps: usize,
    #[serde(default = "d_head")]
    pub head: Head,
    #[serde(default = "d_rotation")]
    pub rotation: RotationSource,
    #[serde(default = "d_lr")]
    pub lr: f64,
    #[serde(default = "d_betas")]
    pub betas: [f64; 2],
    #[serde(default = "d_weight_decay")]
    pub weight_decay: f64,
    #[serde(default = "d_warmup_steps")]
    pub warmup_steps: usize,
    #[serde(default = "d_ema_power")]
    pub ema_power: f64,
    #[serde(default = "d_ema_max")]
    pub ema_max_decay: f64,
    #[serde(default = "d_batch_size")]
    pub batch_size: usize,
    /// Optimizer steps in total.
    #[serde(default = "d_steps")]
    pub steps: usize,
    /// Fraction of episodes held out for validation and evaluation (split by episode).
    #[serde(default = "d_val_fraction")]
    pub val_fraction: f64,
    #[serde(default = "d_checkpoint_every")]
    pub checkpoint_every: usize,
    #[serde(default)]
    pub seed: u64,
    /// Frame of the observation rows: each step's own canonical frame (official) or the last
    /// observation step's (the action rows are always in the last step's frame).
    #[serde(default)]
    pub obs_frame: ObsFrame,
    /// What the diffusion head's network predicts (official: `sample`).
    #[serde(default)]
    pub prediction: PredictionType,
    /// q: neighbours per point the aggregation encoder groups (the first q of the Q >= q the
    /// canon stage stored).
    #[serde(default = "d_encoder_knn")]
    pub encoder_knn: usize,
    /// Symmetry group of the learned rotation (`rotation = "learned"`; official: so2).
    #[serde(default = "d_learned_group")]
    pub group: Group,
    /// AdamW epsilon (PyTorch's 1e-8; burn's default is 1e-5).
    #[serde(default = "d_adam_eps")]
    pub adam_eps: f64,
    /// Batches prepared ahead by the loader thread.
    #[serde(default = "d_prefetch")]
    pub prefetch: usize,
    /// Validation windows per evaluation (evenly spaced over the split's windows; fixed noise).
    #[serde(default = "d_max_val_windows")]
    pub max_val_windows: usize,
    /// Keep every k-th periodic checkpoint besides `last` and `best` (0: none).
    #[serde(default)]
    pub keep_every: usize,
    /// Data-parallel shards of each training batch, one thread each (`train::shards`); 0: one
    /// per core, at most the batch size. A new run stores the number it used, and `--resume`
    /// keeps it: the losses are a function of it (float sums ordered by shard).
    #[serde(default)]
    pub threads: usize,
}

/// `[train] obs_frame`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ObsFrame {
    /// Each observation step in its own canonical frame (the stored canonical columns).
    #[default]
    Own,
    /// Every row re-expressed in the frame of the last observation step.
    Last,
}

/// `[train] prediction`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PredictionType {
    #[default]
    Sample,
    Epsilon,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            horizon: d_horizon(),
            n_obs_steps: d_n_obs_steps(),
            n_action_steps: d_n_action_steps(),
            encoder_hidden: d_encoder_hidden(),
            vn_hidden: d_vn_hidden(),
            vn_layers: d_vn_layers(),
            down_dims: d_down_dims(),
            kernel_size: d_kernel_size(),
            n_groups: d_n_groups(),
            step_embed_dim: d_step_embed_dim(),
            num_train_timesteps: d_train_timesteps(),
            num_inference_steps: d_inference_steps(),
            head: d_head(),
            rotation: d_rotation(),
            lr: d_lr(),
            betas: d_betas(),
            weight_decay: d_weight_decay(),
            warmup_steps: d_warmup_steps(),
            ema_power: d_ema_power(),
            ema_max_decay: d_ema_max(),
            batch_size: d_batch_size(),
            steps: d_steps(),
            val_fraction: d_val_fraction(),
            checkpoint_every: d_checkpoint_every(),
            seed: 0,
            obs_frame: ObsFrame::Own,
            prediction: PredictionType::Sample,
            encoder_knn: d_encoder_knn(),
            group: d_learned_group(),
            adam_eps: d_adam_eps(),
            prefetch: d_prefetch(),
            max_val_windows: d_max_val_windows(),
            keep_every: 0,
            threads: 0,
        }
    }
}

fn d_encoder_knn() -> usize {
    10
}
fn d_learned_group() -> Group {
    Group::So2
}
fn d_adam_eps() -> f64 {
    1e-8
}
fn d_prefetch() -> usize {
    4
}
fn d_max_val_windows() -> usize {
    512
}
fn d_horizon() -> usize {
    16
}
fn d_n_obs_steps() -> usize {
    2
}
fn d_n_action_steps() -> usize {
    8
}
fn d_encoder_hidden() -> usize {
    64
}
fn d_vn_hidden() -> usize {
    48
}
fn d_vn_layers() -> usize {
    4
}
fn d_down_dims() -> Vec<usize> {
    vec![128, 256, 384]
}
fn d_kernel_size() -> usize {
    5
}
fn d_n_groups() -> usize {
    8
}
fn d_step_embed_dim() -> usize {
    128
}
fn d_train_timesteps() -> usize {
    100
}
fn d_inference_steps() -> usize {
    10
}
fn d_head() -> Head {
    Head::Diffusion
}
fn d_rotation() -> RotationSource {
    RotationSource::Precomputed
}
fn d_lr() -> f64 {
    8e-5
}
fn d_betas() -> [f64; 2] {
    [0.95, 0.999]
}
fn d_weight_decay() -> f64 {
    1e-6
}
fn d_warmup_steps() -> usize {
    500
}
fn d_ema_power() -> f64 {
    0.75
}
fn d_ema_max() -> f64 {
    0.9999
}
fn d_batch_size() -> usize {
    128
}
fn d_steps() -> usize {
    1000
}
fn d_val_fraction() -> f64 {
    0.2
}
fn d_checkpoint_every() -> usize {
    500
}

/// `[eval]`: offline action error and the transformed-episode test.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvalConfig {
    /// Random rigid transforms applied to each held-out episode.
    #[serde(default = "d_n_transforms")]
    pub n_transforms: usize,
    /// `so3`: random SE(3); `so2`: rotation about z + translation.
    #[serde(default = "d_eval_group")]
    pub group: Group,
    /// Translation magnitude of the random transforms (m).
    #[serde(default = "d_max_translation_m")]
    pub max_translation_m: f64,
    #[serde(default)]
    pub seed: u64,
}

impl Default for EvalConfig {
    fn default() -> Self {
        EvalConfig {
            n_transforms: d_n_transforms(),
            group: d_eval_group(),
            max_translation_m: d_max_translation_m(),
            seed: 0,
        }
    }
}

fn d_n_transforms() -> usize {
    4
}
fn d_eval_group() -> Group {
    Group::So3
}
fn d_max_translation_m() -> f64 {
    0.5
}

impl Pipeline {
    /// Reads, parses and validates a pipeline file.
    pub fn load(path: &Path) -> Result<Pipeline, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Pipeline::from_toml(&text, path)
    }

    /// Parses and validates pipeline text; `path` only names the source in errors.
    pub fn from_toml(text: &str, path: &Path) -> Result<Pipeline, ConfigError> {
        let pipeline: Pipeline = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: path.to_path_buf(),
            message: e.to_string().trim_end().to_string(),
        })?;
        pipeline.validate(path)?;
        Ok(pipeline)
    }

    /// The resolved config (every default filled in) as TOML: what outputs record as provenance
    /// and what their config hash is computed from.
    pub fn resolved_toml(&self) -> Result<String, ConfigError> {
        toml::to_string(self).map_err(|source| ConfigError::Serialize { source })
    }

    /// Checks every value the types cannot; each error names its key.
    fn validate(&self, path: &Path) -> Result<(), ConfigError> {
        let bad = |key: &str, message: String| ConfigError::Invalid {
            path: path.to_path_buf(),
            key: key.to_string(),
            message,
        };
        if self
            .run
            .cache_dir
            .as_ref()
            .is_some_and(|d| d.as_os_str().is_empty())
        {
            return Err(bad("run.cache_dir", "must not be empty".into()));
        }
        validate_ingest(&self.ingest).map_err(|(k, m)| bad(&k, m))?;
        validate_canon(&self.canon, &self.ingest).map_err(|(k, m)| bad(&k, m))?;
        validate_train(&self.train).map_err(|(k, m)| bad(&k, m))?;
        validate_eval(&self.eval).map_err(|(k, m)| bad(&k, m))?;
        Ok(())
    }
}

/// A rejected value: its key and why.
type Invalid = (String, String);

fn invalid(key: &str, message: impl Into<String>) -> Invalid {
    (key.to_string(), message.into())
}

/// Highest `ingest.rate_hz`: ticks must stay distinct integer nanoseconds (`sync::TickRate`).
const MAX_RATE_HZ: f64 = 1e9;

fn validate_ingest(ing: &IngestConfig) -> Result<(), Invalid> {
    for (key, value) in [
        ("ingest.task", &ing.task),
        ("ingest.depth_topic", &ing.depth_topic),
        ("ingest.camera_info_topic", &ing.camera_info_topic),
        ("ingest.ee_pose_topic", &ing.ee_pose_topic),
        ("ingest.gripper_topic", &ing.gripper_topic),
    ] {
        if value.trim().is_empty() {
            return Err(invalid(key, "must not be empty"));
        }
    }
    positive_finite(ing.rate_hz).map_err(|m| invalid("ingest.rate_hz", m))?;
    if ing.rate_hz > MAX_RATE_HZ {
        return Err(invalid(
            "ingest.rate_hz",
            format!(
                "must be at most 1e9 (ticks 1 ns apart), got {}",
                ing.rate_hz
            ),
        ));
    }
    positive_finite(ing.max_age_ms).map_err(|m| invalid("ingest.max_age_ms", m))?;
    positive_finite(ing.depth_scale).map_err(|m| invalid("ingest.depth_scale", m))?;
    validate_depth_range(ing)?;
    validate_crop(ing)?;
    if ing.n_points == 0 {
        return Err(invalid("ingest.n_points", "must be at least 1"));
    }
    // Episode files store N x 3 points per row; beyond this a row no longer fits a page sensibly.
    if ing.n_points > 1 << 20 {
        return Err(invalid(
            "ingest.n_points",
            format!("{} is more than 1048576", ing.n_points),
        ));
    }
    validate_extrinsics(ing)
}

fn validate_depth_range(ing: &IngestConfig) -> Result<(), Invalid> {
    if !(ing.depth_min_m.is_finite() && ing.depth_min_m >= 0.0) {
        return Err(invalid(
            "ingest.depth_min_m",
            format!("must be a finite number >= 0, got {}", ing.depth_min_m),
        ));
    }
    positive_finite(ing.depth_max_m).map_err(|m| invalid("ingest.depth_max_m", m))?;
    if ing.depth_min_m >= ing.depth_max_m {
        return Err(invalid(
            "ingest.depth_min_m",
            format!(
                "must be < ingest.depth_max_m ({} >= {})",
                ing.depth_min_m, ing.depth_max_m
            ),
        ));
    }
    Ok(())
}

fn validate_crop(ing: &IngestConfig) -> Result<(), Invalid> {
    for i in 0..3 {
        let (lo, hi) = (ing.crop_min[i], ing.crop_max[i]);
        if !lo.is_finite() || !hi.is_finite() {
            return Err(invalid(
                &format!("ingest.crop_min[{i}]"),
                "crop bounds must be finite",
            ));
        }
        if lo > hi {
            return Err(invalid(
                &format!("ingest.crop_min[{i}]"),
                format!("crop_min[{i}] = {lo} > crop_max[{i}] = {hi}"),
            ));
        }
    }
    Ok(())
}

fn validate_extrinsics(ing: &IngestConfig) -> Result<(), Invalid> {
    match (ing.extrinsics, &ing.camera_to_base) {
        (Extrinsics::Fixed, None) => Err(invalid(
            "ingest.camera_to_base",
            "required when ingest.extrinsics = \"fixed\" (or set extrinsics = \"tf\")",
        )),
        (Extrinsics::Fixed, Some(t)) => {
            if t.translation.iter().any(|v| !v.is_finite()) {
                return Err(invalid(
                    "ingest.camera_to_base.translation",
                    "must be finite",
                ));
            }
            let q = t.rotation_xyzw;
            let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
            if !norm.is_finite() || (norm - 1.0).abs() > 1e-3 {
                return Err(invalid(
                    "ingest.camera_to_base.rotation_xyzw",
                    format!("must be a unit quaternion (x, y, z, w), |q| = {norm}"),
                ));
            }
            Ok(())
        }
        (Extrinsics::Tf, _) if ing.base_frame.trim().is_empty() => Err(invalid(
            "ingest.base_frame",
            "required when ingest.extrinsics = \"tf\"",
        )),
        (Extrinsics::Tf, _) => Ok(()),
    }
}

fn validate_canon(canon: &CanonConfig, ing: &IngestConfig) -> Result<(), Invalid> {
    if canon.knn == 0 || canon.knn > ing.n_points {
        return Err(invalid(
            "canon.knn",
            format!(
                "must be in 1..=ingest.n_points ({}), got {}",
                ing.n_points, canon.knn
            ),
        ));
    }
    Ok(())
}

fn validate_train(tr: &TrainConfig) -> Result<(), Invalid> {
    for (key, v) in [
        ("train.horizon", tr.horizon),
        ("train.n_obs_steps", tr.n_obs_steps),
        ("train.n_action_steps", tr.n_action_steps),
        ("train.batch_size", tr.batch_size),
        ("train.num_train_timesteps", tr.num_train_timesteps),
        ("train.num_inference_steps", tr.num_inference_steps),
        ("train.n_groups", tr.n_groups),
        ("train.encoder_hidden", tr.encoder_hidden),
        ("train.vn_hidden", tr.vn_hidden),
        ("train.vn_layers", tr.vn_layers),
        ("train.encoder_knn", tr.encoder_knn),
        ("train.prefetch", tr.prefetch),
        ("train.max_val_windows", tr.max_val_windows),
        ("train.steps", tr.steps),
        ("train.checkpoint_every", tr.checkpoint_every),
    ] {
        if v == 0 {
            return Err(invalid(key, "must be at least 1"));
        }
    }
    validate_train_shapes(tr)?;
    validate_optimizer(tr)
}

/// The network's shapes: windows, U-Net widths, kernel, denoising steps.
fn validate_train_shapes(tr: &TrainConfig) -> Result<(), Invalid> {
    if tr.n_obs_steps + tr.n_action_steps - 1 > tr.horizon {
        return Err(invalid(
            "train.n_action_steps",
            format!(
                "n_obs_steps + n_action_steps - 1 = {} exceeds train.horizon = {}",
                tr.n_obs_steps + tr.n_action_steps - 1,
                tr.horizon
            ),
        ));
    }
    if tr.down_dims.is_empty() {
        return Err(invalid("train.down_dims", "must not be empty"));
    }
    if let Some(d) = tr.down_dims.iter().find(|d| **d % tr.n_groups != 0) {
        return Err(invalid(
            "train.down_dims",
            format!("{d} is not divisible by train.n_groups = {}", tr.n_groups),
        ));
    }
    if tr.kernel_size.is_multiple_of(2) {
        return Err(invalid(
            "train.kernel_size",
            format!("must be odd, got {}", tr.kernel_size),
        ));
    }
    if tr.num_inference_steps > tr.num_train_timesteps {
        return Err(invalid(
            "train.num_inference_steps",
            format!(
                "{} exceeds train.num_train_timesteps = {}",
                tr.num_inference_steps, tr.num_train_timesteps
            ),
        ));
    }
    Ok(())
}

/// Learning rate, betas, weight decay, EMA, validation split.
fn validate_optimizer(tr: &TrainConfig) -> Result<(), Invalid> {
    positive_finite(tr.lr).map_err(|m| invalid("train.lr", m))?;
    for (i, b) in tr.betas.iter().enumerate() {
        if !(0.0..1.0).contains(b) {
            return Err(invalid(
                &format!("train.betas[{i}]"),
                format!("must be in [0, 1), got {b}"),
            ));
        }
    }
    if !(tr.weight_decay.is_finite() && tr.weight_decay >= 0.0) {
        return Err(invalid("train.weight_decay", "must be >= 0"));
    }
    if !(0.0..1.0).contains(&tr.val_fraction) {
        return Err(invalid(
            "train.val_fraction",
            format!("must be in [0, 1), got {}", tr.val_fraction),
        ));
    }
    positive_finite(tr.adam_eps).map_err(|m| invalid("train.adam_eps", m))?;
    if !(tr.ema_max_decay > 0.0 && tr.ema_max_decay < 1.0) {
        return Err(invalid("train.ema_max_decay", "must be in (0, 1)"));
    }
    Ok(())
}

fn validate_eval(ev: &EvalConfig) -> Result<(), Invalid> {
    if !(ev.max_translation_m.is_finite() && ev.max_translation_m >= 0.0) {
        return Err(invalid("eval.max_translation_m", "must be >= 0"));
    }
    Ok(())
}

fn positive_finite(v: f64) -> Result<(), String> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(format!("must be a finite number > 0, got {v}"))
    }
}
