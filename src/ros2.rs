//! ROS 2 shaped outputs: a decision's trajectories as the fields of
//! `autoware_perception_msgs/PredictedObjects`, its light reading as a
//! `TrafficLightGroup` element. Plain structs with the messages' field
//! names, units and constants, so a node copies them field by field and the
//! engine needs no ROS 2 build (`docs/ros2.md`).
//!
//! What the engine knows and what it leaves to the node:
//! - positions and the per-step uncertainty are in the caller's frame (the
//!   frame the tracker reported in), metres; `z` is 0;
//! - a slot's `initial_pose_with_covariance` is its newest observed
//!   position; its covariance is the tracker's, which the engine does not
//!   know: zero;
//! - every object has one predicted path (IA-TCNN predicts one mode), so its
//!   `confidence` is 1; the network's own belief that the agent is still
//!   there is `existence_probability` (`p_valid` of the first step), and
//!   per step in [`PredictedPath::p_valid`];
//! - `PredictedPath` holds poses only; each step's bivariate Gaussian is in
//!   [`PredictedPath::covariance`] (an extension, ROS's 6 x 6 row-major
//!   layout, only the x / y block filled) for a node that publishes it
//!   beside the message.

use crate::crossing::{Light, LightState};
use crate::error::{Error, Result};
use crate::nets::ia_tcnn::Prediction;
use crate::scene::AgentClass;
use crate::scene::window::Window;

/// `autoware_perception_msgs/ObjectClassification` labels.
pub mod label {
    /// Unknown.
    pub const UNKNOWN: u8 = 0;
    /// Car.
    pub const CAR: u8 = 1;
    /// Truck.
    pub const TRUCK: u8 = 2;
    /// Bus.
    pub const BUS: u8 = 3;
    /// Trailer.
    pub const TRAILER: u8 = 4;
    /// Motorcycle.
    pub const MOTORCYCLE: u8 = 5;
    /// Bicycle.
    pub const BICYCLE: u8 = 6;
    /// Pedestrian.
    pub const PEDESTRIAN: u8 = 7;
}

/// `autoware_perception_msgs/TrafficLightElement` constants.
pub mod light {
    /// Unknown colour, shape or status.
    pub const UNKNOWN: u8 = 0;
    /// Colour red.
    pub const RED: u8 = 1;
    /// Colour amber.
    pub const AMBER: u8 = 2;
    /// Colour green.
    pub const GREEN: u8 = 3;
    /// Colour white.
    pub const WHITE: u8 = 4;
    /// Shape circle.
    pub const CIRCLE: u8 = 1;
    /// Status solid off.
    pub const SOLID_OFF: u8 = 1;
    /// Status solid on.
    pub const SOLID_ON: u8 = 2;
    /// Status flashing.
    pub const FLASHING: u8 = 3;
}

/// The ObjectClassification label of an [`AgentClass`].
pub fn agent_label(class: AgentClass) -> u8 {
    match class {
        AgentClass::Pedestrian => label::PEDESTRIAN,
        AgentClass::Cyclist => label::BICYCLE,
        AgentClass::Car => label::CAR,
        AgentClass::Other => label::UNKNOWN,
    }
}

/// `geometry_msgs/Pose`: position (metres) and orientation (unit
/// quaternion; a rotation about z only).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    /// Position x.
    pub x: f64,
    /// Position y.
    pub y: f64,
    /// Position z (always 0: the engine works in the ground plane).
    pub z: f64,
    /// Orientation x.
    pub qx: f64,
    /// Orientation y.
    pub qy: f64,
    /// Orientation z.
    pub qz: f64,
    /// Orientation w.
    pub qw: f64,
}

impl Pose {
    fn planar(x: f64, y: f64, yaw: f64) -> Pose {
        let half = 0.5 * yaw;
        Pose {
            x,
            y,
            z: 0.0,
            qx: 0.0,
            qy: 0.0,
            qz: half.sin(),
            qw: half.cos(),
        }
    }
}

/// `builtin_interfaces/Duration`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Duration {
    /// Whole seconds.
    pub sec: i32,
    /// Nanoseconds, below 1e9.
    pub nanosec: u32,
}

impl Duration {
    /// The duration of `seconds` (finite, non-negative, below 2^31 s),
    /// rounded to the nanosecond.
    pub fn from_secs(seconds: f64) -> Result<Duration> {
        if !(seconds.is_finite() && (0.0..2_147_483_647.0).contains(&seconds)) {
            return Err(Error::invalid(
                "ROS 2 time step",
                format!("{seconds} s is not a duration a message can hold"),
            ));
        }
        let nanos = (seconds * 1e9).round() as u64;
        Ok(Duration {
            sec: (nanos / 1_000_000_000) as i32,
            nanosec: (nanos % 1_000_000_000) as u32,
        })
    }
}

/// `autoware_perception_msgs/PredictedPath`, with each pose's uncertainty.
#[derive(Clone, Debug, PartialEq)]
pub struct PredictedPath {
    /// One pose per predicted step, the first one `time_step` after the
    /// newest observed frame; headings point along the motion (the
    /// network's own heading for the `pose` profile).
    pub path: Vec<Pose>,
    /// Time between two poses.
    pub time_step: Duration,
    /// 1: the only path of the object.
    pub confidence: f32,
    /// Per pose, the 6 x 6 row-major covariance of (x, y, z, rot x, rot y,
    /// rot z) with only the x / y block filled (`sigma_x^2`, `rho sigma_x
    /// sigma_y`, `sigma_y^2`); not part of the message.
    pub covariance: Vec<[f64; 36]>,
    /// Per pose, the network's probability that the agent is still there;
    /// not part of the message.
    pub p_valid: Vec<f32>,
}

/// `autoware_perception_msgs/PredictedObject`, the fields the engine fills
/// (no shape, twist or acceleration: the node has them from its tracker).
#[derive(Clone, Debug, PartialEq)]
pub struct PredictedObject {
    /// `unique_identifier_msgs/UUID`: the track id, big-endian, in the last
    /// 8 bytes; the first 8 are zero.
    pub object_id: [u8; 16],
    /// The track id.
    pub track_id: u64,
    /// `p_valid` of the first predicted step.
    pub existence_probability: f32,
    /// One `ObjectClassification` label, probability 1 (the tracker's class).
    pub label: u8,
    /// `kinematics.initial_pose_with_covariance.pose`: the newest observed
    /// position, heading as observed (`pose` profile) or along the last
    /// observed motion.
    pub initial_pose: Pose,
    /// `kinematics.initial_pose_with_covariance.covariance`: zero (the
    /// tracker's, unknown to the engine).
    pub initial_covariance: [f64; 36],
    /// `kinematics.predicted_paths`: one path.
    pub predicted_paths: Vec<PredictedPath>,
}

/// The UUID of a track id (see [`PredictedObject::object_id`]).
pub fn object_id(track_id: u64) -> [u8; 16] {
    let mut id = [0; 16];
    id[8..].copy_from_slice(&track_id.to_be_bytes());
    id
}

/// The time between predicted steps: the model's `frame_interval` when its
/// config states one, else the mean spacing of the window's observed
/// frames (its frame times when every frame is extrapolated).
pub fn time_step(window: &Window, frame_interval: Option<f64>) -> Option<f64> {
    if let Some(dt) = frame_interval {
        return Some(dt);
    }
    let times = &window.frame_times;
    let observed = &times[window.extrapolated_frames.min(times.len())..];
    let span = |t: &[f64]| (t.len() >= 2).then(|| (t[t.len() - 1] - t[0]) / (t.len() - 1) as f64);
    span(observed).or_else(|| span(times))
}

/// The objects of `PredictedObjects` for every occupied slot of `window`,
/// from `prediction` (batch 1, the IA-TCNN's output on that window).
/// `labels[slot]` is each slot's ObjectClassification label (missing:
/// [`label::UNKNOWN`]); `time_step` is seconds between steps
/// ([`time_step`]).
pub fn predicted_objects(
    prediction: &Prediction,
    window: &Window,
    labels: &[u8],
    time_step: f64,
) -> Result<Vec<PredictedObject>> {
    const WHAT: &str = "ROS 2 predicted objects";
    let (n, t_pred, dims) = (prediction.n_max, prediction.t_pred, prediction.mean_dims);
    let per_scene = n * t_pred;
    if prediction.batch != 1
        || n != window.n_max
        || prediction.mean.len() < per_scene * dims
        || prediction.sigma.len() < per_scene * dims
        || prediction.rho.len() < per_scene
        || prediction.p_valid.len() < per_scene
        || window.slots.len() < n
        || window.data.len() < n * window.t_obs * window.features
        || window.mask.len() < n * window.t_obs
        || dims < 2
        || window.features < 2
    {
        return Err(Error::invalid(
            WHAT,
            format!(
                "the prediction (batch {}, {n} slots, {t_pred} steps, {dims} dims) does not \
                 belong to the window ({} slots, {} frames, {} features)",
                prediction.batch, window.n_max, window.t_obs, window.features
            ),
        ));
    }
    let step = Duration::from_secs(time_step)?;
    let has_quat = prediction.quat.len() >= per_scene * 2;
    let mut objects = Vec::new();
    for (slot, id) in window.slots.iter().take(n).enumerate() {
        let Some(track_id) = *id else { continue };
        let initial = last_observed(window, slot);
        let mut path = Vec::with_capacity(t_pred);
        let mut covariance = Vec::with_capacity(t_pred);
        let (mut px, mut py, mut yaw) = initial.map_or((0.0, 0.0, 0.0), |p| (p.x, p.y, yaw_of(&p)));
        for k in 0..t_pred {
            let o = slot * t_pred + k;
            let (x, y) = (
                f64::from(prediction.mean[o * dims]),
                f64::from(prediction.mean[o * dims + 1]),
            );
            yaw = if has_quat {
                let (qw, qz) = (prediction.quat[o * 2], prediction.quat[o * 2 + 1]);
                2.0 * f64::from(qz).atan2(f64::from(qw))
            } else if (x - px).hypot(y - py) > 1e-6 {
                (y - py).atan2(x - px)
            } else {
                yaw
            };
            path.push(Pose::planar(x, y, yaw));
            let (sx, sy) = (
                f64::from(prediction.sigma[o * dims]),
                f64::from(prediction.sigma[o * dims + 1]),
            );
            let rho = f64::from(prediction.rho[o]);
            let mut c = [0.0; 36];
            c[0] = sx * sx;
            c[1] = rho * sx * sy;
            c[6] = c[1];
            c[7] = sy * sy;
            covariance.push(c);
            (px, py) = (x, y);
        }
        let p_valid = prediction.p_valid[slot * t_pred..(slot + 1) * t_pred].to_vec();
        objects.push(PredictedObject {
            object_id: object_id(track_id),
            track_id,
            existence_probability: p_valid.first().copied().unwrap_or(0.0),
            label: labels.get(slot).copied().unwrap_or(label::UNKNOWN),
            initial_pose: initial.unwrap_or(Pose::planar(0.0, 0.0, 0.0)),
            initial_covariance: [0.0; 36],
            predicted_paths: vec![PredictedPath {
                path,
                time_step: step,
                confidence: 1.0,
                covariance,
                p_valid,
            }],
        });
    }
    Ok(objects)
}

fn yaw_of(p: &Pose) -> f64 {
    2.0 * p.qz.atan2(p.qw)
}

/// The newest observed pose of `slot`: its position, and its heading from
/// the pose features `(x, y, v, qw, qz)` or the motion since its previous
/// observed frame (0 with a single frame).
fn last_observed(window: &Window, slot: usize) -> Option<Pose> {
    let frames: Vec<usize> = (0..window.t_obs)
        .filter(|&f| window.valid(slot, f))
        .collect();
    let &last = frames.last()?;
    let now = window.feature(slot, last);
    let (x, y) = (f64::from(now[0]), f64::from(now[1]));
    let yaw = if window.features == 5 {
        2.0 * f64::from(now[4]).atan2(f64::from(now[3]))
    } else if let Some(&before) = frames.iter().rev().nth(1) {
        let b = window.feature(slot, before);
        (y - f64::from(b[1])).atan2(x - f64::from(b[0]))
    } else {
        0.0
    };
    Some(Pose::planar(x, y, yaw))
}

/// `autoware_perception_msgs/TrafficLightElement`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrafficLightElement {
    /// [`light::RED`], [`light::AMBER`], [`light::GREEN`] or
    /// [`light::UNKNOWN`].
    pub color: u8,
    /// [`light::CIRCLE`] for a lit lamp (the model reads colour, not arrows),
    /// [`light::UNKNOWN`] otherwise.
    pub shape: u8,
    /// [`light::SOLID_ON`] for a lit lamp, [`light::SOLID_OFF`] for "off",
    /// [`light::UNKNOWN`] for a class of another name.
    pub status: u8,
    /// The model's probability of the state it read.
    pub confidence: f32,
}

/// The elements of a `TrafficLightGroup` for a light reading: one element,
/// the lamp the model rates most probable (a group's elements are the
/// lamps lit at once; the model reads one).
pub fn traffic_light_elements(reading: &Light) -> Vec<TrafficLightElement> {
    let confidence = reading.probs.get(reading.class).copied().unwrap_or(0.0);
    let lit = |color| (color, light::CIRCLE, light::SOLID_ON);
    let (color, shape, status) = match reading.state {
        LightState::Red => lit(light::RED),
        LightState::Yellow => lit(light::AMBER),
        LightState::Green => lit(light::GREEN),
        LightState::Off => (light::UNKNOWN, light::UNKNOWN, light::SOLID_OFF),
        LightState::Other(_) => (light::UNKNOWN, light::UNKNOWN, light::UNKNOWN),
    };
    vec![TrafficLightElement {
        color,
        shape,
        status,
        confidence,
    }]
}
