//! Shared by the bench targets: the IA-TCNN configs the robot runs, a
//! random-weight network built in memory, realistic random inputs, and the
//! criterion settings that keep a full `cargo bench` to a few minutes; the
//! same for AtteNet (random weights scaled so activations stay O(1)).

#![allow(dead_code, reason = "each bench target uses a different part")]

use std::collections::HashMap;
use std::time::Duration;

use criterion::Criterion;
use safetensors::Dtype;
use safetensors::tensor::TensorView;
use streetcross::io::image::{Fit, Rgb};
use streetcross::io::weights::WeightFile;
use streetcross::kernels::conv1d::Conv1dShape;
use streetcross::kernels::isa::Isa;
use streetcross::nets::attenet::Attenet;
use streetcross::nets::config::{
    ArcpConfig, AttenetConfig, DEFAULT_HEADING_MIN_STEP, DEFAULT_NEIGHBOURS, DEFAULT_SIGMA_FLOOR,
    Frame, FusionPool, IaTcnnConfig, Modalities, Origin, ResidualBase, Variant,
};
use streetcross::nets::ia_tcnn::IaTcnn;
use streetcross::nets::{random_weights, tensor_shapes};
use streetcross::scene::tracker::TrackerWindow;
use streetcross::scene::{AgentClass, Detection, Profile};

pub use streetcross::random::SplitMix64;
use streetcross::random::mix;

/// Criterion settings for every bench: few samples, short runs.
pub fn criterion() -> Criterion {
    Criterion::default()
        .sample_size(20)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3))
        .configure_from_args()
}

/// The IA-TCNN both profiles use: variant `ia_tcnn`, kernel 30, 128 filters,
/// one conv per block (dilations 1, 2, 3), mask channel, residual means.
fn ia_tcnn_config(profile: Profile, n_max: usize, t_obs: usize, t_pred: usize) -> IaTcnnConfig {
    IaTcnnConfig {
        variant: Variant::IaTcnn,
        profile,
        n_max,
        t_obs,
        t_pred,
        kernel: 30,
        filters: 128,
        convs_per_block: 1,
        mask_channel: true,
        residual: true,
        residual_base: ResidualBase::LastPosition,
        origin: Origin::Robot,
        frame: Frame::Scene,
        neighbours: DEFAULT_NEIGHBOURS,
        heading_min_step: DEFAULT_HEADING_MIN_STEP,
        sigma_floor: DEFAULT_SIGMA_FLOOR,
        frame_interval: None,
        input_scale: 1.0,
        trained_on: String::new(),
    }
}

/// ETH/UCY-style tracks: N_max 64, (x, y), T_obs 8, T_pred 12.
pub fn xy_config() -> IaTcnnConfig {
    ia_tcnn_config(Profile::Xy, 64, 8, 12)
}

/// [`xy_config`] in the agent frame: one sequence per agent, itself and
/// its 7 nearest neighbours.
pub fn xy_agent_config() -> IaTcnnConfig {
    IaTcnnConfig {
        frame: Frame::Agent,
        ..xy_config()
    }
}

/// FSC-style tracks: N_max 40, (x, y, v, qw, qz), T_obs 25, T_pred 25.
pub fn pose_config() -> IaTcnnConfig {
    ia_tcnn_config(Profile::Pose, 40, 25, 25)
}

/// One conv layer of a config as the net runs it.
#[derive(Clone, Copy, Debug)]
pub struct ConvLayer {
    pub shape: Conv1dShape,
    /// Steps of the time axis, `t_obs + t_pred`.
    pub len: usize,
    /// Input steps that can be nonzero (`t_obs` for the first layer).
    pub in_valid: usize,
    /// First output step computed (`t_obs` for the last layer, whose only
    /// reader is the head on the prediction steps).
    pub out_start: usize,
}

impl ConvLayer {
    /// Multiply-adds of one sequence, as the kernel runs it.
    pub fn macs(&self) -> u64 {
        use streetcross::kernels::reference::conv1d::causal_conv1d_macs;
        causal_conv1d_macs(self.shape, self.len, self.in_valid)
            - causal_conv1d_macs(self.shape, self.out_start, self.in_valid)
    }
}

/// The conv layers of `config` in network order (plain blocks only: the
/// `ia_tcnn` and `ia_linconv` variants).
pub fn conv_layers(config: &IaTcnnConfig) -> Vec<ConvLayer> {
    let dilations = config.dilations();
    let last = dilations.len() - 1;
    dilations
        .iter()
        .enumerate()
        .map(|(i, &dilation)| ConvLayer {
            shape: Conv1dShape {
                c_in: if i == 0 {
                    config.input_channels()
                } else {
                    config.filters
                },
                c_out: config.filters,
                kernel: config.kernel,
                dilation,
            },
            len: config.seq_len(),
            in_valid: if i == 0 {
                config.t_obs
            } else {
                config.seq_len()
            },
            out_start: if i == last { config.t_obs } else { 0 },
        })
        .collect()
}

/// PyTorch-layout weights `[c_out, c_in, kernel]` and bias `[c_out]`,
/// ~U(-1, 1) / sqrt(fan_in) as PyTorch initialises them.
pub fn random_conv_weights(shape: Conv1dShape, rng: &mut SplitMix64) -> (Vec<f32>, Vec<f32>) {
    let fan_in = shape.c_in * shape.kernel;
    let bound = 1.0 / (fan_in as f32).sqrt();
    let w = rng.uniform_vec(shape.c_out * shape.c_in * shape.kernel, bound);
    let b = rng.uniform_vec(shape.c_out, bound);
    (w, b)
}

/// A tensor in PyTorch layout: `(name, shape, values)`.
type Tensor = (String, Vec<usize>, Vec<f32>);

/// Random IA-TCNN tensors of `config` from [`random_weights`] (the names
/// the network asks for, no prefix), as `(name, shape, values)`.
fn ia_tcnn_tensors(config: &IaTcnnConfig, seed: u64) -> Vec<Tensor> {
    random_weights(&config.to_json(), seed)
        .expect("bench configs are valid")
        .into_tensors()
        .into_iter()
        .map(|(name, t)| (name, t.shape, t.data))
        .collect()
}

/// A random-weight IA-TCNN of `config` ([`random_weights`]), packed for
/// `isa` through the weight-file loader the robot uses.
pub fn random_net(config: &IaTcnnConfig, isa: Isa, seed: u64) -> IaTcnn {
    let file = random_weights(&config.to_json(), seed).expect("bench configs are valid");
    IaTcnn::from_weights(&file, isa).expect("random weights load")
}

/// How many slots of a scene hold an agent and how often it is seen.
#[derive(Clone, Copy, Debug)]
pub enum Occupancy {
    /// Every slot seen in every frame.
    Full,
    /// A street scene: a third to two thirds of the slots hold an agent;
    /// agents enter during the window (slot order is order of first
    /// appearance) and are missed in ~5% of frames.
    Realistic,
    /// The first this many slots seen in every frame, the others empty (an
    /// agent-frame network's work grows with the agents).
    Agents(usize),
}

/// Frame period of the tracks, seconds (ETH/UCY annotate at 2.5 Hz).
const FRAME_DT: f32 = 0.4;

/// `window [B, N_max, T_obs, F]` and `mask [B, N_max, T_obs]` for `batch`
/// scenes of pedestrians walking at ~1.3 m/s within 15 m of the robot.
pub fn random_inputs(
    config: &IaTcnnConfig,
    batch: usize,
    occupancy: Occupancy,
    seed: u64,
) -> (Vec<f32>, Vec<f32>) {
    let mut rng = SplitMix64::new(seed);
    let (n, t_obs, f) = (config.n_max, config.t_obs, config.features());
    let mut window = vec![0.0f32; batch * n * t_obs * f];
    let mut mask = vec![0.0f32; batch * n * t_obs];
    for b in 0..batch {
        let agents = match occupancy {
            Occupancy::Full => n,
            Occupancy::Realistic => n / 3 + rng.below(n / 3 + 1),
            Occupancy::Agents(agents) => agents.min(n),
        };
        // First frames in ascending order, as the window builder assigns slots.
        let mut starts: Vec<usize> = (0..agents)
            .map(|_| match occupancy {
                Occupancy::Full | Occupancy::Agents(_) => 0,
                Occupancy::Realistic if rng.unit_f32() < 0.6 => 0,
                Occupancy::Realistic => rng.below(t_obs),
            })
            .collect();
        starts.sort_unstable();
        for (slot, &start) in starts.iter().enumerate() {
            let mut x = rng.uniform(-15.0, 15.0);
            let mut y = rng.uniform(-15.0, 15.0);
            let mut yaw = rng.uniform(-std::f32::consts::PI, std::f32::consts::PI);
            let speed = rng.uniform(0.8, 1.8);
            for t in 0..t_obs {
                yaw += rng.uniform(-0.15, 0.15);
                x += speed * FRAME_DT * yaw.cos();
                y += speed * FRAME_DT * yaw.sin();
                let missed = matches!(occupancy, Occupancy::Realistic)
                    && t > start
                    && t + 1 < t_obs
                    && rng.unit_f32() < 0.05;
                if t < start || missed {
                    continue;
                }
                let m = (b * n + slot) * t_obs + t;
                mask[m] = 1.0;
                let obs = &mut window[m * f..(m + 1) * f];
                obs[0] = x;
                obs[1] = y;
                if f == 5 {
                    obs[2] = speed;
                    obs[3] = (yaw / 2.0).cos();
                    obs[4] = (yaw / 2.0).sin();
                }
            }
        }
    }
    (window, mask)
}

/// An AtteNet config with the contract's defaults other than the
/// architecture fields.
fn attenet_config(width: f32, units: [usize; 4], resize: usize, size: usize) -> AttenetConfig {
    AttenetConfig {
        width,
        units,
        se_reduction: 16,
        resize,
        size,
        mean: [0.485, 0.456, 0.406],
        std: [0.229, 0.224, 0.225],
        bn_eps: 1e-5,
        fit: Fit::Crop,
        classes: ["off", "red", "green", "yellow"].map(String::from).to_vec(),
        trained_on: String::new(),
    }
}

/// AtteNet-50 as the robot runs it: width 1, units [3, 4, 6, 3], 224x224
/// crops, 4 classes.
pub fn attenet50_config() -> AttenetConfig {
    attenet_config(1.0, [3, 4, 6, 3], 256, 224)
}

/// A small AtteNet for quick checks: width 0.25, one unit per stage, 64x64.
pub fn small_attenet_config() -> AttenetConfig {
    attenet_config(0.25, [1, 1, 1, 1], 73, 64)
}

/// Random tensors, in PyTorch layout, of the names and shapes
/// [`tensor_shapes`] lists for a network, each drawn from its own stream
/// (from `seed` and its name, so the values do not depend on the order the
/// network reads them in), with variance 1 / (4 fan_in) for conv and linear
/// weights (each layer shrinks its input, so AtteNet's residual stream stays
/// O(1) over 16 units and ARCP's logits stay O(1)):
/// - a batch norm's `weight` and `running_var` ~U(0.5, 1.5), its `bias` and
///   `running_mean` ~U(-0.1, 0.1);
/// - a conv or linear weight `[c_out, fan_in...]` ~U(-1, 1) * sqrt(3 / fan_in) / 2,
///   its bias ~U(-0.05, 0.05).
fn scaled_random_tensors(shapes: Vec<(String, Vec<usize>)>, seed: u64) -> Vec<Tensor> {
    shapes
        .into_iter()
        .map(|(name, shape)| {
            let name_hash = name.bytes().fold(seed, |h, b| mix(h ^ u64::from(b)));
            let rng = &mut SplitMix64::new(name_hash);
            let n: usize = shape.iter().product();
            let (layer, field) = name.rsplit_once('.').unwrap_or(("", name.as_str()));
            let batch_norm = layer
                .rsplit('.')
                .next()
                .is_some_and(|l| l.starts_with("bn"));
            let values = match field {
                "weight" | "running_var" if batch_norm => {
                    (0..n).map(|_| rng.uniform(0.5, 1.5)).collect()
                }
                "bias" | "running_mean" if batch_norm => {
                    (0..n).map(|_| rng.uniform(-0.1, 0.1)).collect()
                }
                "bias" => rng.uniform_vec(n, 0.05),
                _ => {
                    let fan_in: usize = shape[1..].iter().product();
                    rng.uniform_vec(n, 0.5 * (3.0 / fan_in as f32).sqrt())
                }
            };
            (name, shape, values)
        })
        .collect()
}

/// A safetensors file in memory: `tensors` with `config` in the metadata.
fn safetensors_bytes(
    tensors: &[Tensor],
    config: serde_json::Map<String, serde_json::Value>,
) -> Vec<u8> {
    let bytes: Vec<Vec<u8>> = tensors
        .iter()
        .map(|(_, _, v)| v.iter().flat_map(|x| x.to_le_bytes()).collect())
        .collect();
    let views = tensors
        .iter()
        .zip(&bytes)
        .map(|((name, shape, _), data)| {
            let view =
                TensorView::new(Dtype::F32, shape.clone(), data).expect("shape matches the data");
            (name.as_str(), view)
        })
        .collect::<Vec<_>>();
    let config_json = serde_json::Value::Object(config).to_string();
    let metadata = HashMap::from([("config".to_string(), config_json)]);
    safetensors::serialize(views.iter().map(|(n, v)| (*n, v)), Some(metadata))
        .expect("serialising in memory cannot fail")
}

/// A safetensors file in memory holding a random-weight AtteNet of
/// `config` (the names of `docs/contract.md#tensor-names`), with the config
/// in its metadata.
pub fn random_attenet_bytes(config: &AttenetConfig, seed: u64) -> Vec<u8> {
    safetensors_bytes(&attenet_tensors(config, seed), config.to_json())
}

/// Random AtteNet tensors of `config` ([`scaled_random_tensors`] of the
/// names the network asks for, no prefix).
fn attenet_tensors(config: &AttenetConfig, seed: u64) -> Vec<Tensor> {
    let shapes = tensor_shapes(&config.to_json()).expect("bench configs are valid");
    scaled_random_tensors(shapes, seed)
}

/// A random-weight AtteNet of `config`, loaded through the weight file
/// path the robot uses and packed for `isa`.
pub fn random_attenet(config: &AttenetConfig, isa: Isa, seed: u64) -> Attenet {
    let bytes = random_attenet_bytes(config, seed);
    let file = WeightFile::from_bytes(&bytes, "<random weights>").expect("valid weight bytes");
    Attenet::from_weights(&file, isa).expect("random weights load")
}

/// `image [B, size, size, 3]` NHWC, already normalised: ~U(-1.5, 1.5), about
/// the range of an ImageNet-normalised photo.
pub fn random_image(config: &AttenetConfig, batch: usize, seed: u64) -> Vec<f32> {
    SplitMix64::new(seed).uniform_vec(batch * config.size * config.size * 3, 1.5)
}

/// The ARCP the robot runs: AtteNet-50 at 224 and the pose IA-TCNN
/// (N_max 40, T_obs 25, T_pred 25), both modalities, C_m 32, `pool`.
pub fn arcp_config(pool: FusionPool) -> ArcpConfig {
    ArcpConfig {
        tcnn: Some(pose_config()),
        attenet: Some(attenet50_config()),
        modalities: Modalities {
            image: true,
            motion: true,
        },
        motion_channels: 32,
        motion_h: 7,
        motion_w: 7,
        fusion_pool: pool,
        threshold: 0.5,
        trained_on: String::new(),
    }
}

/// A safetensors file in memory holding a random-weight ARCP of
/// [`arcp_config`]`(pool)`: the IA-TCNN under `tcnn.`, AtteNet under
/// `attenet.` (the same random weights as [`random_net`] and
/// [`random_attenet_bytes`] with `seed` and `seed + 1`), and the
/// `fusion.` layers ARCP asks for from [`scaled_random_tensors`] (`seed +
/// 2`), so that the logits stay O(1); the ARCP config in the metadata. The flatten
/// classifier alone is 512 x 7*7*2080 weights, ~200 MB.
pub fn random_arcp_bytes(pool: FusionPool, seed: u64) -> Vec<u8> {
    let config = arcp_config(pool);
    let (tcnn, attenet) = (
        config.tcnn.as_ref().expect("both modalities"),
        config.attenet.as_ref().expect("both modalities"),
    );
    let prefixed = |prefix: &str, tensors: Vec<Tensor>| {
        tensors
            .into_iter()
            .map(move |(name, shape, v)| (format!("{prefix}{name}"), shape, v))
            .collect::<Vec<_>>()
    };
    let mut tensors = prefixed("tcnn.", ia_tcnn_tensors(tcnn, seed));
    tensors.extend(prefixed(
        "attenet.",
        attenet_tensors(attenet, seed.wrapping_add(1)),
    ));
    let fusion = tensor_shapes(&config.to_json())
        .expect("bench configs are valid")
        .into_iter()
        .filter(|(name, _)| name.starts_with("fusion."))
        .collect();
    tensors.extend(scaled_random_tensors(fusion, seed.wrapping_add(2)));
    safetensors_bytes(&tensors, config.to_json())
}

/// Pushes `frames` frames, `FRAME_DT` apart and ending at t = 0, of
/// `agents` pedestrians walking at ~1.3 m/s within 15 m of the robot (speed
/// and heading reported, as an FSC-style tracker does); returns the newest
/// frame time.
pub fn push_walking_agents(
    tracker: &mut TrackerWindow,
    agents: usize,
    frames: usize,
    seed: u64,
) -> f64 {
    let mut rng = SplitMix64::new(seed);
    let mut walkers: Vec<(f32, f32, f32, f32)> = (0..agents)
        .map(|_| {
            (
                rng.uniform(-15.0, 15.0),
                rng.uniform(-15.0, 15.0),
                rng.uniform(-std::f32::consts::PI, std::f32::consts::PI),
                rng.uniform(0.8, 1.8),
            )
        })
        .collect();
    let mut seen = Vec::with_capacity(agents);
    let mut newest = 0.0;
    for frame in 0..frames {
        let t = (frame as f64 - (frames - 1) as f64) * f64::from(FRAME_DT);
        seen.clear();
        for (id, (x, y, yaw, speed)) in walkers.iter_mut().enumerate() {
            *yaw += rng.uniform(-0.15, 0.15);
            *x += *speed * FRAME_DT * yaw.cos();
            *y += *speed * FRAME_DT * yaw.sin();
            seen.push(Detection {
                track_id: 100 + id as u64,
                class: AgentClass::Pedestrian,
                x: *x,
                y: *y,
                v: Some(*speed),
                yaw: Some(*yaw),
            });
        }
        let report = tracker.push_frame(t, &seen).expect("valid frame");
        assert_eq!(report.over_capacity, 0, "tracker capacity too small");
        newest = t;
    }
    newest
}

/// A `width` x `height` camera frame of uniform random pixels in 0..256.
pub fn random_rgb(width: usize, height: usize, seed: u64) -> Rgb {
    let mut rng = SplitMix64::new(seed);
    Rgb {
        width,
        height,
        data: (0..width * height * 3)
            .map(|_| rng.uniform(0.0, 256.0).floor())
            .collect(),
    }
}

/// A built track window and the decision time that makes it fresh.
pub struct WindowAt {
    pub window: streetcross::scene::window::Window,
    pub now: f64,
}

impl WindowAt {
    /// [`push_walking_agents`] into `robot`'s tracker; `now` is the newest
    /// frame time.
    pub fn walking(
        robot: &streetcross::crossing::CrossingPredictor,
        agents: usize,
        frames: usize,
        seed: u64,
    ) -> WindowAt {
        let mut tracker = robot
            .tracker(agents.max(1))
            .expect("model has a motion stream");
        let now = push_walking_agents(&mut tracker, agents, frames, seed);
        let window = tracker.window().expect("valid window").clone();
        WindowAt { window, now }
    }
}
