//! The C API of streetcross: `include/streetcross.h` is generated from this
//! file by cbindgen (the header's first comment states the conventions).
//!
//! An [`sc_model`] is one loaded network (IA-TCNN, AtteNet or ARCP),
//! immutable and shared by threads; an [`sc_session`] is one thread's
//! workspace over it: the robot's crossing predictor and streaming tracker
//! (ARCP models), and the buffers to run each network alone. Every entry
//! point catches panics, so none crosses into C; an error is a status code
//! and a thread-local message ([`sc_last_error`]).
//!
//! `unsafe` here is the boundary itself: every pointer from C is checked
//! for NULL and turned into a reference or slice in one place
//! ([`in_ref`], [`in_slice`], [`out_slice`], ...), each with the contract
//! the header states.

#![allow(non_camel_case_types)]

use std::cell::RefCell;
use std::ffi::{CStr, CString, c_char};
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

use streetcross::Isa;
use streetcross::crossing::{CrossingPredictor, Decision, LightState, Mode, Reason, Safety};
use streetcross::error::Problems;
use streetcross::io::image::{PixelOrder, Preprocess, Rgb, Roi};
use streetcross::io::weights::WeightFile;
use streetcross::kernels::ThreadPool;
use streetcross::nets::Network;
use streetcross::nets::arcp::{Arcp, ArcpInputs, ArcpWorkspace};
use streetcross::nets::attenet::{Attenet, AttenetWorkspace};
use streetcross::nets::ia_tcnn::{IaTcnn, IaTcnnWorkspace};
use streetcross::ros2;
use streetcross::scene::tracker::TrackerWindow;
use streetcross::scene::{AgentClass, Detection};

/// The ABI version of this header and library; it changes whenever a
/// struct's layout or a function's signature does. Compare with
/// [`sc_abi_version`] at start-up.
pub const SC_ABI_VERSION: u32 = 1;

/// A status code: `SC_OK` or one of the `SC_ERR_*` codes.
pub type sc_status = i32;
/// Success.
pub const SC_OK: sc_status = 0;
/// A required pointer was NULL.
pub const SC_ERR_NULL: sc_status = 1;
/// An argument, an input tensor or an image is not what it must be.
pub const SC_ERR_INVALID: sc_status = 2;
/// A file could not be read.
pub const SC_ERR_IO: sc_status = 3;
/// The model has no such network or stream (e.g. `sc_decide` on an
/// IA-TCNN model, `sc_attenet_classify` on a model without AtteNet).
pub const SC_ERR_WRONG_MODEL: sc_status = 4;
/// An output buffer is shorter than needed (`needed` says how long).
pub const SC_ERR_BUFFER_TOO_SMALL: sc_status = 5;
/// The CPU or build cannot run what was asked (e.g. a forced kernel path).
pub const SC_ERR_UNSUPPORTED: sc_status = 6;
/// A struct's `struct_size` is smaller than this library's struct.
pub const SC_ERR_STRUCT_SIZE: sc_status = 7;
/// There is no result of that kind yet (e.g. no decision made).
pub const SC_ERR_NO_RESULT: sc_status = 8;
/// The engine panicked (a bug); the handle may be destroyed safely.
pub const SC_ERR_PANIC: sc_status = 9;

/// Which network a model is.
pub type sc_network = u32;
/// IA-TCNN (or a variant): trajectories.
pub const SC_NETWORK_IA_TCNN: sc_network = 1;
/// AtteNet: the traffic light.
pub const SC_NETWORK_ATTENET: sc_network = 2;
/// ARCP: the crossing decision (with its sub-networks).
pub const SC_NETWORK_ARCP: sc_network = 3;

/// The pixel layout of an [`sc_image`] (8 bits per channel).
pub type sc_pixel_format = u32;
/// Red, green, blue: 3 bytes a pixel (`sensor_msgs/Image` "rgb8").
pub const SC_PIXEL_RGB8: sc_pixel_format = 1;
/// Blue, green, red: 3 bytes a pixel ("bgr8", OpenCV's order).
pub const SC_PIXEL_BGR8: sc_pixel_format = 2;
/// Red, green, blue, alpha: 4 bytes a pixel ("rgba8"; alpha is ignored).
pub const SC_PIXEL_RGBA8: sc_pixel_format = 3;

/// Which model decided (`sc_decision.mode`).
pub type sc_mode = u32;
/// No model ran: a fail-safe decision made before inference.
pub const SC_MODE_NOT_RUN: sc_mode = 0;
/// The full model on image and tracks.
pub const SC_MODE_FULL: sc_mode = 1;
/// The motion-only model (unused by this ABI version: no motion-only
/// model can be given yet).
pub const SC_MODE_MOTION_ONLY: sc_mode = 2;

/// Why a decision is Don't cross (`sc_decision.reason`); the text is
/// [`sc_decision_reason`].
pub type sc_reason = u32;
/// No reason: the decision is Cross.
pub const SC_REASON_NONE: sc_reason = 0;
/// P(cross) stayed below the threshold.
pub const SC_REASON_BELOW_THRESHOLD: sc_reason = 1;
/// No camera image, and no motion-only model.
pub const SC_REASON_MISSING_IMAGE: sc_reason = 2;
/// The window holds no frames.
pub const SC_REASON_EMPTY_WINDOW: sc_reason = 3;
/// The newest frame is too old (or from the future) for `now`.
pub const SC_REASON_STALE_WINDOW: sc_reason = 4;
/// The network produced a non-finite probability.
pub const SC_REASON_NON_FINITE_OUTPUT: sc_reason = 5;
/// An input was malformed or the engine failed.
pub const SC_REASON_ERROR: sc_reason = 6;
/// The engine panicked.
pub const SC_REASON_PANICKED: sc_reason = 7;
/// More agents than the network can take.
pub const SC_REASON_TOO_MANY_AGENTS: sc_reason = 8;
/// Frames not spaced at the model's frame interval.
pub const SC_REASON_FRAME_SPACING: sc_reason = 9;
/// An agent is implausibly far.
pub const SC_REASON_IMPLAUSIBLE_POSITION: sc_reason = 10;
/// An agent is implausibly fast.
pub const SC_REASON_IMPLAUSIBLE_SPEED: sc_reason = 11;
/// The image (or light region) is too small.
pub const SC_REASON_IMAGE_TOO_SMALL: sc_reason = 12;
/// The model is untrained and `allow_untrained` is off.
pub const SC_REASON_UNTRAINED_MODEL: sc_reason = 13;
/// The decision took longer than the deadline.
pub const SC_REASON_DEADLINE_MISSED: sc_reason = 14;

/// The traffic light's state (`sc_decision.light_state`).
pub type sc_light_state = u32;
/// No light reading (the image stream did not run).
pub const SC_LIGHT_NONE: sc_light_state = 0;
/// No lamp lit.
pub const SC_LIGHT_OFF: sc_light_state = 1;
/// Red.
pub const SC_LIGHT_RED: sc_light_state = 2;
/// Green.
pub const SC_LIGHT_GREEN: sc_light_state = 3;
/// Yellow (amber).
pub const SC_LIGHT_YELLOW: sc_light_state = 4;
/// A class of another name: `sc_decision.light_class` indexes
/// [`sc_model_class_name`].
pub const SC_LIGHT_OTHER: sc_light_state = 5;

/// `sc_detection.flags`: `v` holds a measured speed.
pub const SC_DETECTION_HAS_V: u32 = 1;
/// `sc_detection.flags`: `yaw` holds a known heading.
pub const SC_DETECTION_HAS_YAW: u32 = 2;

/// `sc_tracker_window`'s slot id of an empty slot.
pub const SC_NO_TRACK: u64 = u64::MAX;

/// A loaded network, immutable: share it between threads freely, give each
/// thread its own [`sc_session`]. Sessions keep the weights alive, so the
/// model may be destroyed before them.
pub struct sc_model {
    inner: Arc<ModelInner>,
}

struct ModelInner {
    net: Net,
    class_names: Vec<CString>,
}

enum Net {
    IaTcnn(IaTcnn),
    Attenet(Attenet),
    /// Shared with every session's crossing predictor.
    Arcp(Arc<Arcp>),
}

impl Net {
    fn tcnn(&self) -> Option<&IaTcnn> {
        match self {
            Net::IaTcnn(n) => Some(n),
            Net::Arcp(a) => a.tcnn(),
            Net::Attenet(_) => None,
        }
    }

    fn attenet(&self) -> Option<&Attenet> {
        match self {
            Net::Attenet(n) => Some(n),
            Net::Arcp(a) => a.attenet(),
            Net::IaTcnn(_) => None,
        }
    }
}

/// What a model is and what its inputs and outputs measure.
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct sc_model_info {
    /// Set by the caller: `sizeof(sc_model_info)`.
    pub struct_size: usize,
    /// `SC_NETWORK_*`.
    pub network: sc_network,
    /// 1 when a config's `trained_on` says the weights are untrained.
    pub untrained: i32,
    /// Agent slots of the motion stream, `N_max` (0 without one).
    pub n_max: usize,
    /// Observed frames, `T_obs` (0 without a motion stream).
    pub t_obs: usize,
    /// Predicted steps, `T_pred` (0 without a motion stream).
    pub t_pred: usize,
    /// Features per agent and frame: 2 `(x, y)` or 5 `(x, y, v, qw, qz)`.
    pub features: usize,
    /// Values per predicted mean: 2 `(x, y)` or 3 `(x, y, v)`.
    pub mean_dims: usize,
    /// The model's `frame_interval` in seconds, 0 when its config has none.
    pub frame_interval: f64,
    /// Light classes (0 without an image stream).
    pub classes: usize,
    /// Side of AtteNet's square input, pixels (0 without an image stream).
    pub image_size: usize,
    /// ARCP's Cross threshold on P(cross) (0 for other networks).
    pub threshold: f32,
}

/// Per-session settings, starting from [`sc_session_options_init`]'s.
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct sc_session_options {
    /// `sizeof(sc_session_options)`, set by `sc_session_options_init`.
    pub struct_size: usize,
    /// The session's engine threads, at least 1 (default 1).
    pub threads: u32,
    /// Detections per tracker frame kept (default 64); more are counted and
    /// make the decision Don't cross.
    pub max_detections: u32,
    /// 1: a model whose `trained_on` says it is untrained may decide
    /// (default 0: it gives Don't cross).
    pub allow_untrained: i32,
    /// Oldest acceptable newest frame, seconds before `now` (default 1).
    pub max_window_age: f64,
    /// How far in the future a frame time may be, seconds (default 0.05).
    pub max_clock_skew: f64,
    /// Largest relative deviation of frame spacing from the model's
    /// `frame_interval` (default 0.25).
    pub frame_interval_tolerance: f64,
    /// Bound on an agent's |x| and |y|, metres (default 1000).
    pub max_distance: f32,
    /// Bound on an agent's speed, m/s (default 60).
    pub max_speed: f32,
    /// Smallest side of the image (or light region), pixels (default 8).
    pub min_image_side: u32,
    /// Longest a decision may take, milliseconds; 0: no deadline (default).
    pub deadline_ms: f64,
}

/// One thread's workspace over a model: the crossing predictor and
/// streaming tracker (ARCP) and the buffers of each network run alone.
pub struct sc_session {
    model: Arc<ModelInner>,
    threads: usize,
    robot: Option<Robot>,
    alone: Alone,
}

/// The robot API of an ARCP session.
struct Robot {
    predictor: CrossingPredictor,
    /// `None` for an ARCP without a motion stream.
    tracker: Option<TrackerWindow>,
    decision: Decision,
    decided: bool,
    /// The decision's frame time step and slot labels, for ROS 2 output.
    time_step: Option<f64>,
    labels: Vec<u8>,
    window: streetcross::scene::window::Window,
    camera: Rgb,
    rgba_packed: Vec<u8>,
    /// The pushed frame, converted.
    frame: Vec<Detection>,
}

/// Buffers of the networks run alone, made on first use.
#[derive(Default)]
struct Alone {
    pool: Option<ThreadPool>,
    tcnn: Option<IaTcnnWorkspace>,
    attenet: Option<AttenetWorkspace>,
    arcp: Option<ArcpWorkspace>,
    image: Option<Rgb>,
    rgba_packed: Vec<u8>,
    preprocessed: Vec<f32>,
    scratch: Vec<f32>,
}

/// One detection of one tracker frame.
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct sc_detection {
    /// Tracker id; at most once per frame.
    pub track_id: u64,
    /// The agent's class: 0 pedestrian, 1 cyclist, 2 car, 3 other (the
    /// ROS 2 output's labels); any other code refuses the frame.
    pub class_code: u32,
    /// `SC_DETECTION_HAS_V` | `SC_DETECTION_HAS_YAW`.
    pub flags: u32,
    /// Position x, metres, in the caller's frame.
    pub x: f32,
    /// Position y, metres.
    pub y: f32,
    /// Speed, m/s (read with `SC_DETECTION_HAS_V`).
    pub v: f32,
    /// Heading, radians (read with `SC_DETECTION_HAS_YAW`).
    pub yaw: f32,
}

/// What happened to a pushed frame.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default)]
pub struct sc_push_report {
    /// Detections kept.
    pub accepted: usize,
    /// Detections beyond `max_detections`, not stored.
    pub over_capacity: usize,
}

/// The shape and state of the tracker's current window.
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct sc_window_info {
    /// Set by the caller: `sizeof(sc_window_info)`.
    pub struct_size: usize,
    /// Agent slots.
    pub n_max: usize,
    /// Frames.
    pub t_obs: usize,
    /// Features per agent and frame.
    pub features: usize,
    /// Frames stored (at most `t_obs`).
    pub stored_frames: usize,
    /// Leading frames with extrapolated times.
    pub extrapolated_frames: usize,
    /// Most detections any frame had beyond capacity.
    pub over_capacity: usize,
    /// Agents that found no slot.
    pub dropped: usize,
    /// Time of the newest frame, seconds (0 when none is stored).
    pub newest_time: f64,
}

/// A camera image in the caller's memory: `height` rows of `width` pixels,
/// each row `stride` bytes after the previous (`stride` at least `width`
/// times the pixel size; the last row needs no padding), `len` bytes in all.
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct sc_image {
    /// The first byte of the first row.
    pub data: *const u8,
    /// Bytes readable at `data`.
    pub len: usize,
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// Bytes from one row to the next.
    pub stride: usize,
    /// `SC_PIXEL_*`.
    pub format: sc_pixel_format,
}

/// A region of an image, pixels: columns `x..x + width`, rows
/// `y..y + height`.
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct sc_roi {
    /// First column.
    pub x: usize,
    /// First row.
    pub y: usize,
    /// Columns, at least 1.
    pub width: usize,
    /// Rows, at least 1.
    pub height: usize,
}

/// Wall time per stage of a decision, milliseconds.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default)]
pub struct sc_timings {
    /// Image resize, crop and normalisation.
    pub preprocess_ms: f64,
    /// IA-TCNN and the motion map.
    pub motion_ms: f64,
    /// AtteNet.
    pub image_ms: f64,
    /// Fusion classifier.
    pub fusion_ms: f64,
    /// The whole call.
    pub total_ms: f64,
}

/// One crossing decision. Its variable-length parts (reason text, light
/// probabilities, trajectories, dropped agents) stay in the session until
/// the next `sc_decide` and are copied out by the `sc_decision_*` calls.
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct sc_decision {
    /// Set by the caller: `sizeof(sc_decision)`.
    pub struct_size: usize,
    /// 1: Cross. 0: Don't cross, for `reason`.
    pub cross: i32,
    /// `SC_REASON_*` (`SC_REASON_NONE` for Cross).
    pub reason: sc_reason,
    /// `SC_MODE_*`.
    pub mode: sc_mode,
    /// 1 when `p_cross` holds the network's P(cross).
    pub has_p_cross: i32,
    /// P(cross) (0 when `has_p_cross` is 0).
    pub p_cross: f32,
    /// The model's threshold.
    pub threshold: f32,
    /// `SC_LIGHT_*` (`SC_LIGHT_NONE` when the image stream did not run).
    pub light_state: sc_light_state,
    /// Index of the most probable light class (0 without a reading).
    pub light_class: usize,
    /// Light probabilities available (0 without a reading).
    pub light_classes: usize,
    /// 1 when the motion stream ran: `sc_decision_trajectories` has data.
    pub has_trajectories: i32,
    /// Agents that found no slot (listed with `SC_REASON_TOO_MANY_AGENTS`).
    pub dropped_agents: usize,
    /// Time per stage.
    pub timings: sc_timings,
}

/// Caller-owned outputs of a trajectory prediction, each with its length
/// in floats: `mean [B, N_max, T_pred, mean_dims]`, `sigma` likewise,
/// `rho` and `p_valid [B, N_max, T_pred]`, `quat [B, N_max, T_pred, 2]`
/// (pose profile only; `quat` may be NULL to skip it, and is untouched for
/// the xy profile). Slot-major, as `streetcross run` writes them.
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct sc_prediction_out {
    /// Set by the caller: `sizeof(sc_prediction_out)`.
    pub struct_size: usize,
    /// Means.
    pub mean: *mut f32,
    /// Floats at `mean`.
    pub mean_len: usize,
    /// Standard deviations.
    pub sigma: *mut f32,
    /// Floats at `sigma`.
    pub sigma_len: usize,
    /// Correlations of x and y.
    pub rho: *mut f32,
    /// Floats at `rho`.
    pub rho_len: usize,
    /// Probabilities that the agent is still there.
    pub p_valid: *mut f32,
    /// Floats at `p_valid`.
    pub p_valid_len: usize,
    /// Heading quaternions (qw, qz), or NULL.
    pub quat: *mut f32,
    /// Floats at `quat`.
    pub quat_len: usize,
}

/// `geometry_msgs/Pose`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default)]
pub struct sc_ros2_pose {
    /// Position x, metres.
    pub x: f64,
    /// Position y.
    pub y: f64,
    /// Position z (0).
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

/// The fields of one `autoware_perception_msgs/PredictedObject` (with one
/// predicted path, whose poses are in a separate array: see
/// [`sc_ros2_predicted_objects`]).
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct sc_ros2_predicted_object {
    /// `object_id.uuid`: the track id, big-endian, in the last 8 bytes.
    pub uuid: [u8; 16],
    /// The track id.
    pub track_id: u64,
    /// `existence_probability`: `p_valid` of the first predicted step.
    pub existence_probability: f32,
    /// `classification[0].label` (`ObjectClassification` constants), with
    /// probability 1.
    pub label: u8,
    /// `kinematics.initial_pose_with_covariance.pose`: newest observed.
    pub initial_pose: sc_ros2_pose,
    /// `kinematics.initial_pose_with_covariance.covariance`: zero (the
    /// tracker's own, unknown to the engine).
    pub initial_covariance: [f64; 36],
    /// `predicted_paths[0].time_step`, whole seconds.
    pub time_step_sec: i32,
    /// `predicted_paths[0].time_step`, nanoseconds.
    pub time_step_nanosec: u32,
    /// `predicted_paths[0].confidence`: 1, the only path.
    pub confidence: f32,
    /// Poses of `predicted_paths[0].path`: `T_pred`.
    pub path_len: usize,
}

/// One `autoware_perception_msgs/TrafficLightElement`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default)]
pub struct sc_ros2_traffic_light_element {
    /// `color` (UNKNOWN 0, RED 1, AMBER 2, GREEN 3, WHITE 4).
    pub color: u8,
    /// `shape` (UNKNOWN 0, CIRCLE 1).
    pub shape: u8,
    /// `status` (UNKNOWN 0, SOLID_OFF 1, SOLID_ON 2, FLASHING 3).
    pub status: u8,
    /// `confidence`: the model's probability of the state it read.
    pub confidence: f32,
}

// ---------------------------------------------------------------------------
// Errors and the boundary.

/// A failed call: its status and message.
struct Fail {
    status: sc_status,
    message: String,
}

impl Fail {
    fn new(status: sc_status, message: impl Into<String>) -> Fail {
        Fail {
            status,
            message: message.into(),
        }
    }

    fn invalid(message: impl Into<String>) -> Fail {
        Fail::new(SC_ERR_INVALID, message)
    }
}

impl From<streetcross::Error> for Fail {
    fn from(e: streetcross::Error) -> Fail {
        let status = match e {
            streetcross::Error::Io { .. } => SC_ERR_IO,
            streetcross::Error::Unsupported { .. } => SC_ERR_UNSUPPORTED,
            _ => SC_ERR_INVALID,
        };
        Fail::new(status, e.to_string())
    }
}

type Outcome = Result<(), Fail>;

thread_local! {
    static LAST_ERROR: RefCell<CString> = RefCell::new(CString::default());
}

fn set_last_error(message: &str) {
    // A message is text from the engine; an inner NUL would cut it short.
    let text = CString::new(message.replace('\0', " ")).unwrap_or_default();
    LAST_ERROR.with(|e| *e.borrow_mut() = text);
}

/// Runs one entry point: its error becomes the status and the thread's
/// message, a panic becomes `SC_ERR_PANIC`.
fn boundary(f: impl FnOnce() -> Outcome) -> sc_status {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(Ok(())) => SC_OK,
        Ok(Err(fail)) => {
            set_last_error(&fail.message);
            fail.status
        }
        Err(panic) => {
            let what = panic
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| panic.downcast_ref::<String>().cloned())
                .unwrap_or_default();
            set_last_error(&format!("internal error: the engine panicked: {what}"));
            SC_ERR_PANIC
        }
    }
}

/// `ptr` as a shared reference, or an error naming `what`.
///
/// # Safety
/// `ptr` is NULL or points to a valid, initialised `T` that nothing writes
/// during the call.
unsafe fn in_ref<'a, T>(ptr: *const T, what: &str) -> Result<&'a T, Fail> {
    // SAFETY: the caller's contract; NULL is checked by `as_ref`.
    unsafe { ptr.as_ref() }.ok_or_else(|| Fail::new(SC_ERR_NULL, format!("{what} is NULL")))
}

/// `ptr` as an exclusive reference, or an error naming `what`.
///
/// # Safety
/// `ptr` is NULL or points to a valid `T` that nothing else accesses during
/// the call.
unsafe fn in_mut<'a, T>(ptr: *mut T, what: &str) -> Result<&'a mut T, Fail> {
    // SAFETY: the caller's contract; NULL is checked by `as_mut`.
    unsafe { ptr.as_mut() }.ok_or_else(|| Fail::new(SC_ERR_NULL, format!("{what} is NULL")))
}

/// `len` elements at `ptr` (any pointer when `len` is 0).
///
/// # Safety
/// When `len > 0`, `ptr` is NULL or points to `len` initialised `T` that
/// nothing writes during the call.
unsafe fn in_slice<'a, T>(ptr: *const T, len: usize, what: &str) -> Result<&'a [T], Fail> {
    if len == 0 {
        return Ok(&[]);
    }
    if ptr.is_null() {
        return Err(Fail::new(
            SC_ERR_NULL,
            format!("{what} is NULL with length {len}"),
        ));
    }
    if !ptr.is_aligned() {
        return Err(Fail::invalid(format!("{what} is not aligned for its type")));
    }
    // SAFETY: non-NULL and aligned (checked), `len` readable elements (the
    // caller's contract).
    Ok(unsafe { std::slice::from_raw_parts(ptr, len) })
}

/// `len` writable elements at `ptr` (any pointer when `len` is 0).
///
/// # Safety
/// When `len > 0`, `ptr` is NULL or points to `len` writable `T` that
/// nothing else accesses during the call.
unsafe fn out_slice<'a, T>(ptr: *mut T, len: usize, what: &str) -> Result<&'a mut [T], Fail> {
    if len == 0 {
        return Ok(&mut []);
    }
    if ptr.is_null() {
        return Err(Fail::new(
            SC_ERR_NULL,
            format!("{what} is NULL with length {len}"),
        ));
    }
    if !ptr.is_aligned() {
        return Err(Fail::invalid(format!("{what} is not aligned for its type")));
    }
    // SAFETY: non-NULL and aligned (checked), `len` writable elements the
    // caller does not touch during the call (the caller's contract).
    Ok(unsafe { std::slice::from_raw_parts_mut(ptr, len) })
}

/// Writes `value` to `*ptr` when `ptr` is not NULL.
///
/// # Safety
/// `ptr` is NULL or points to writable memory for a `T`.
unsafe fn write_opt<T>(ptr: *mut T, value: T) {
    if !ptr.is_null() {
        // SAFETY: non-NULL, writable for a `T` (the caller's contract); `T`
        // here is a plain C value, so nothing is dropped.
        unsafe { ptr.write(value) };
    }
}

/// Checks the `struct_size` a caller set for a `T`.
fn check_struct_size<T>(struct_size: usize, name: &str) -> Outcome {
    let ours = std::mem::size_of::<T>();
    if struct_size < ours {
        return Err(Fail::new(
            SC_ERR_STRUCT_SIZE,
            format!(
                "{name}.struct_size is {struct_size}, this library's {name} has {ours} bytes \
                 (set it to sizeof({name}), and check sc_abi_version())"
            ),
        ));
    }
    Ok(())
}

/// Copies `src` into `dst` (`dst_len` elements) after writing the length
/// needed to `needed`; a short buffer is `SC_ERR_BUFFER_TOO_SMALL`.
///
/// # Safety
/// As [`out_slice`] for `dst`, [`write_opt`] for `needed`.
unsafe fn copy_out<T: Copy>(
    src: &[T],
    dst: *mut T,
    dst_len: usize,
    needed: *mut usize,
    what: &str,
) -> Outcome {
    // SAFETY: the caller's contract for `needed`.
    unsafe { write_opt(needed, src.len()) };
    if dst_len < src.len() {
        return Err(Fail::new(
            SC_ERR_BUFFER_TOO_SMALL,
            format!(
                "{what}: the buffer holds {dst_len}, {} are needed",
                src.len()
            ),
        ));
    }
    // SAFETY: the caller's contract for `dst`.
    let dst = unsafe { out_slice(dst, src.len(), what) }?;
    dst.copy_from_slice(src);
    Ok(())
}

// ---------------------------------------------------------------------------
// Version and errors.

/// The library's version, e.g. "0.1.0" (static storage).
#[unsafe(no_mangle)]
pub extern "C" fn sc_version() -> *const c_char {
    c"0.1.0".as_ptr()
}

/// The ABI version the library was built with: equal to the header's
/// `SC_ABI_VERSION` when header and library match.
#[unsafe(no_mangle)]
pub extern "C" fn sc_abi_version() -> u32 {
    SC_ABI_VERSION
}

/// The message of the last failing call on this thread ("" if none). The
/// text stays valid until the next failing call on this thread.
#[unsafe(no_mangle)]
pub extern "C" fn sc_last_error() -> *const c_char {
    catch_unwind(|| LAST_ERROR.with(|e| e.borrow().as_ptr())).unwrap_or(c"".as_ptr())
}

/// The name of a status code, e.g. "SC_ERR_INVALID" (static storage).
#[unsafe(no_mangle)]
pub extern "C" fn sc_status_name(status: sc_status) -> *const c_char {
    match status {
        SC_OK => c"SC_OK",
        SC_ERR_NULL => c"SC_ERR_NULL",
        SC_ERR_INVALID => c"SC_ERR_INVALID",
        SC_ERR_IO => c"SC_ERR_IO",
        SC_ERR_WRONG_MODEL => c"SC_ERR_WRONG_MODEL",
        SC_ERR_BUFFER_TOO_SMALL => c"SC_ERR_BUFFER_TOO_SMALL",
        SC_ERR_UNSUPPORTED => c"SC_ERR_UNSUPPORTED",
        SC_ERR_STRUCT_SIZE => c"SC_ERR_STRUCT_SIZE",
        SC_ERR_NO_RESULT => c"SC_ERR_NO_RESULT",
        SC_ERR_PANIC => c"SC_ERR_PANIC",
        _ => c"SC_ERR_UNKNOWN",
    }
    .as_ptr()
}

// ---------------------------------------------------------------------------
// Models.

fn model_from_file(file: &WeightFile) -> Result<sc_model, Fail> {
    let net = match Network::from_weights(file, Isa::selected()?)? {
        Network::IaTcnn(n) => Net::IaTcnn(n),
        Network::Attenet(n) => Net::Attenet(n),
        Network::Arcp(n) => Net::Arcp(Arc::from(n)),
        Network::Ncp(_) | Network::Forest(_) => {
            return Err(Fail::new(
                SC_ERR_UNSUPPORTED,
                format!(
                    "{}: an NCP or forest file (the crossing baselines) is not served by the C API; \
                     load an IA-TCNN, AtteNet or ARCP file",
                    file.source()
                ),
            ));
        }
    };
    let class_names = net
        .attenet()
        .map(|a| {
            a.config()
                .classes
                .iter()
                .map(|c| CString::new(c.replace('\0', " ")).unwrap_or_default())
                .collect()
        })
        .unwrap_or_default();
    Ok(sc_model {
        inner: Arc::new(ModelInner { net, class_names }),
    })
}

/// Loads a weight file (IA-TCNN, AtteNet or ARCP: its config says which)
/// into `*out`; destroy it with `sc_model_destroy`. The kernel path is the
/// CPU's best, or `STREETCROSS_ISA` (scalar, avx2, avx512).
///
/// # Safety
/// `path` is a NUL-terminated string; `out` points to writable memory for a
/// pointer.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn sc_model_load(path: *const c_char, out: *mut *mut sc_model) -> sc_status {
    boundary(|| {
        // SAFETY: the caller's contract for `out`.
        let out = unsafe { in_mut(out, "out") }?;
        *out = std::ptr::null_mut();
        if path.is_null() {
            return Err(Fail::new(SC_ERR_NULL, "path is NULL"));
        }
        // SAFETY: non-NULL and NUL-terminated (the caller's contract).
        let path = unsafe { CStr::from_ptr(path) };
        let path = path
            .to_str()
            .map_err(|_| Fail::invalid("path is not UTF-8"))?;
        let model = model_from_file(&WeightFile::open(Path::new(path))?)?;
        *out = Box::into_raw(Box::new(model));
        Ok(())
    })
}

/// [`sc_model_load`] from the bytes of a weight file (copied: the buffer may
/// be freed on return).
///
/// # Safety
/// `bytes` points to `len` readable bytes; `out` as for `sc_model_load`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn sc_model_load_bytes(
    bytes: *const u8,
    len: usize,
    out: *mut *mut sc_model,
) -> sc_status {
    boundary(|| {
        // SAFETY: the caller's contract for `out`.
        let out = unsafe { in_mut(out, "out") }?;
        *out = std::ptr::null_mut();
        // SAFETY: the caller's contract for `bytes`.
        let bytes = unsafe { in_slice(bytes, len, "bytes") }?;
        let model = model_from_file(&WeightFile::from_bytes(bytes, "<bytes>")?)?;
        *out = Box::into_raw(Box::new(model));
        Ok(())
    })
}

/// Releases a model (NULL: nothing). Sessions made from it stay usable.
///
/// # Safety
/// `model` is NULL or a pointer from `sc_model_load*`, not yet destroyed.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn sc_model_destroy(model: *mut sc_model) {
    if !model.is_null() {
        // SAFETY: made by `Box::into_raw` in `sc_model_load*`, destroyed once
        // (the caller's contract).
        let model = unsafe { Box::from_raw(model) };
        let _ = catch_unwind(AssertUnwindSafe(move || drop(model)));
    }
}

/// Describes a model into `*out` (whose `struct_size` the caller sets).
///
/// # Safety
/// `model` is a live model; `out` points to a writable `sc_model_info`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn sc_model_get_info(
    model: *const sc_model,
    out: *mut sc_model_info,
) -> sc_status {
    boundary(|| {
        // SAFETY: the caller's contract.
        let model = unsafe { in_ref(model, "model") }?;
        // SAFETY: the caller's contract.
        let out = unsafe { in_mut(out, "out") }?;
        check_struct_size::<sc_model_info>(out.struct_size, "sc_model_info")?;
        *out = model_info(&model.inner);
        Ok(())
    })
}

fn model_info(model: &ModelInner) -> sc_model_info {
    let net = &model.net;
    let tcnn = net.tcnn().map(|t| t.config());
    let attenet = net.attenet().map(|a| a.config());
    let trained_on = [
        match net {
            Net::Arcp(a) => Some(a.config().trained_on.as_str()),
            _ => None,
        },
        tcnn.map(|c| c.trained_on.as_str()),
        attenet.map(|c| c.trained_on.as_str()),
    ];
    sc_model_info {
        struct_size: std::mem::size_of::<sc_model_info>(),
        network: match net {
            Net::IaTcnn(_) => SC_NETWORK_IA_TCNN,
            Net::Attenet(_) => SC_NETWORK_ATTENET,
            Net::Arcp(_) => SC_NETWORK_ARCP,
        },
        untrained: trained_on
            .into_iter()
            .flatten()
            .any(streetcross::crossing::untrained)
            .into(),
        n_max: tcnn.map_or(0, |c| c.n_max),
        t_obs: tcnn.map_or(0, |c| c.t_obs),
        t_pred: tcnn.map_or(0, |c| c.t_pred),
        features: tcnn.map_or(0, |c| c.features()),
        mean_dims: tcnn.map_or(0, |c| if c.features() == 5 { 3 } else { 2 }),
        frame_interval: tcnn.and_then(|c| c.frame_interval).map_or(0.0, f64::from),
        classes: attenet.map_or(0, |c| c.classes.len()),
        image_size: attenet.map_or(0, |c| c.preprocess().size),
        threshold: match net {
            Net::Arcp(a) => a.config().threshold,
            _ => 0.0,
        },
    }
}

/// The name of light class `index` (model order) into `*out`; the text
/// lives as long as the model.
///
/// # Safety
/// `model` is a live model; `out` points to writable memory for a pointer.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn sc_model_class_name(
    model: *const sc_model,
    index: usize,
    out: *mut *const c_char,
) -> sc_status {
    boundary(|| {
        // SAFETY: the caller's contract.
        let model = unsafe { in_ref(model, "model") }?;
        // SAFETY: the caller's contract.
        let out = unsafe { in_mut(out, "out") }?;
        let names = &model.inner.class_names;
        let name = names.get(index).ok_or_else(|| {
            Fail::invalid(format!(
                "class {index}: the model has {} light classes",
                names.len()
            ))
        })?;
        *out = name.as_ptr();
        Ok(())
    })
}

// ---------------------------------------------------------------------------
// Sessions.

/// Fills `*out` with the defaults (and its `struct_size`).
///
/// # Safety
/// `out` points to a writable `sc_session_options`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn sc_session_options_init(out: *mut sc_session_options) -> sc_status {
    boundary(|| {
        // SAFETY: the caller's contract.
        let out = unsafe { in_mut(out, "out") }?;
        let s = Safety::default();
        *out = sc_session_options {
            struct_size: std::mem::size_of::<sc_session_options>(),
            threads: 1,
            max_detections: 64,
            allow_untrained: s.allow_untrained.into(),
            max_window_age: s.max_window_age,
            max_clock_skew: s.max_clock_skew,
            frame_interval_tolerance: s.frame_interval_tolerance,
            max_distance: s.max_distance,
            max_speed: s.max_speed,
            min_image_side: s.min_image_side as u32,
            deadline_ms: s.deadline.map_or(0.0, |d| d.as_secs_f64() * 1e3),
        };
        Ok(())
    })
}

fn safety(o: &sc_session_options) -> Result<Safety, Fail> {
    let deadline = match o.deadline_ms {
        0.0 => None,
        ms if ms.is_finite() && ms > 0.0 => Some(Duration::from_secs_f64(ms / 1e3)),
        ms => {
            return Err(Fail::invalid(format!(
                "deadline_ms is {ms}: give a positive number of milliseconds, or 0 for none"
            )));
        }
    };
    Ok(Safety {
        max_window_age: o.max_window_age,
        max_clock_skew: o.max_clock_skew,
        frame_interval_tolerance: o.frame_interval_tolerance,
        max_distance: o.max_distance,
        max_speed: o.max_speed,
        min_image_side: o.min_image_side as usize,
        allow_untrained: o.allow_untrained != 0,
        deadline,
    })
}

/// Makes a session over `model` into `*out` (`options` NULL: the
/// defaults); destroy it with `sc_session_destroy`. One thread at a time
/// may use a session.
///
/// # Safety
/// `model` is a live model; `options` is NULL or points to an initialised
/// `sc_session_options`; `out` points to writable memory for a pointer.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn sc_session_create(
    model: *const sc_model,
    options: *const sc_session_options,
    out: *mut *mut sc_session,
) -> sc_status {
    boundary(|| {
        // SAFETY: the caller's contract.
        let out = unsafe { in_mut(out, "out") }?;
        *out = std::ptr::null_mut();
        // SAFETY: the caller's contract.
        let model = unsafe { in_ref(model, "model") }?;
        let mut defaults = std::mem::MaybeUninit::<sc_session_options>::uninit();
        // SAFETY: `defaults` is writable for an `sc_session_options`.
        let status = unsafe { sc_session_options_init(defaults.as_mut_ptr()) };
        if status != SC_OK {
            return Err(Fail::new(status, "cannot make the default options"));
        }
        // SAFETY: initialised by `sc_session_options_init`, which succeeded.
        let defaults = unsafe { defaults.assume_init() };
        let options = if options.is_null() {
            defaults
        } else {
            // SAFETY: non-NULL, initialised (the caller's contract).
            let o = unsafe { in_ref(options, "options") }?;
            check_struct_size::<sc_session_options>(o.struct_size, "sc_session_options")?;
            *o
        };
        let session = make_session(&model.inner, &options)?;
        *out = Box::into_raw(Box::new(session));
        Ok(())
    })
}

fn make_session(model: &Arc<ModelInner>, o: &sc_session_options) -> Result<sc_session, Fail> {
    if o.threads == 0 {
        return Err(Fail::invalid("threads is 0: a session needs at least one"));
    }
    let threads = o.threads as usize;
    let safety = safety(o)?;
    let robot = match &model.net {
        Net::Arcp(net) => {
            let predictor =
                CrossingPredictor::from_shared(Arc::clone(net), threads)?.with_safety(safety);
            let tracker = match net.tcnn() {
                Some(_) => Some(predictor.tracker(o.max_detections as usize)?),
                None => None,
            };
            Some(Robot {
                predictor,
                tracker,
                decision: Decision::default(),
                decided: false,
                time_step: None,
                labels: Vec::new(),
                window: Default::default(),
                camera: Rgb {
                    width: 0,
                    height: 0,
                    data: Vec::new(),
                },
                rgba_packed: Vec::new(),
                frame: Vec::new(),
            })
        }
        _ => None,
    };
    Ok(sc_session {
        model: Arc::clone(model),
        threads,
        robot,
        alone: Alone::default(),
    })
}

/// Releases a session (NULL: nothing).
///
/// # Safety
/// `session` is NULL or a pointer from `sc_session_create`, not yet
/// destroyed, and no thread is using it.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn sc_session_destroy(session: *mut sc_session) {
    if !session.is_null() {
        // SAFETY: made by `Box::into_raw` in `sc_session_create`, destroyed
        // once (the caller's contract).
        let session = unsafe { Box::from_raw(session) };
        let _ = catch_unwind(AssertUnwindSafe(move || drop(session)));
    }
}

fn robot(session: &mut sc_session) -> Result<&mut Robot, Fail> {
    session.robot.as_mut().ok_or_else(|| {
        Fail::new(
            SC_ERR_WRONG_MODEL,
            "the session's model is not ARCP: the crossing decision and its tracker need one",
        )
    })
}

fn no_tracker() -> Fail {
    Fail::new(
        SC_ERR_WRONG_MODEL,
        "the model has no motion stream: there is no tracker",
    )
}

// ---------------------------------------------------------------------------
// The streaming tracker.

/// Adds a tracker frame at time `t` (seconds, strictly increasing) holding
/// `count` detections. A frame that is refused (non-finite values, a track
/// twice, a time not after the last) leaves the window unchanged and gives
/// `SC_ERR_INVALID` listing every problem. `report` may be NULL.
///
/// # Safety
/// `session` is a live session; `detections` points to `count` detections;
/// `report` is NULL or writable.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn sc_tracker_push(
    session: *mut sc_session,
    t: f64,
    detections: *const sc_detection,
    count: usize,
    report: *mut sc_push_report,
) -> sc_status {
    boundary(|| {
        // SAFETY: the caller's contract.
        let session = unsafe { in_mut(session, "session") }?;
        // SAFETY: the caller's contract.
        let detections = unsafe { in_slice(detections, count, "detections") }?;
        let robot = robot(session)?;
        // Converted into a buffer the session keeps: no allocation once it
        // has held the largest frame.
        robot.frame.clear();
        let mut problems = Problems::new();
        for (i, d) in detections.iter().enumerate() {
            match engine_detection(d) {
                Ok(detection) => robot.frame.push(detection),
                Err(e) => problems.push(format!(
                    "detection {i} (track {}): {}",
                    d.track_id,
                    e.problems().join("; ")
                )),
            }
        }
        problems.into_result("detections")?;
        let tracker = robot.tracker.as_mut().ok_or_else(no_tracker)?;
        let pushed = tracker.push_frame(t, &robot.frame)?;
        // SAFETY: the caller's contract for `report`.
        unsafe {
            write_opt(
                report,
                sc_push_report {
                    accepted: pushed.accepted,
                    over_capacity: pushed.over_capacity,
                },
            )
        };
        Ok(())
    })
}

/// The engine's detection of a C one; an unknown class code is an error.
fn engine_detection(d: &sc_detection) -> streetcross::Result<Detection> {
    Ok(Detection {
        track_id: d.track_id,
        class: AgentClass::from_code(d.class_code)?,
        x: d.x,
        y: d.y,
        v: (d.flags & SC_DETECTION_HAS_V != 0).then_some(d.v),
        yaw: (d.flags & SC_DETECTION_HAS_YAW != 0).then_some(d.yaw),
    })
}

/// Forgets every stored frame (after a tracker reset or a clock jump).
///
/// # Safety
/// `session` is a live session.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn sc_tracker_clear(session: *mut sc_session) -> sc_status {
    boundary(|| {
        // SAFETY: the caller's contract.
        let session = unsafe { in_mut(session, "session") }?;
        let robot = robot(session)?;
        robot.tracker.as_mut().ok_or_else(no_tracker)?.clear();
        Ok(())
    })
}

/// Builds the tracker's window over its stored frames and copies it out:
/// `info` (may be NULL), `data [N_max, T_obs, features]`, `mask [N_max,
/// T_obs]`, and each slot's track id (`SC_NO_TRACK` when empty). Each
/// buffer may be NULL with length 0 to skip it; a buffer given must hold
/// the whole array.
///
/// # Safety
/// `session` is a live session; every non-NULL buffer holds its length.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn sc_tracker_window(
    session: *mut sc_session,
    info: *mut sc_window_info,
    data: *mut f32,
    data_len: usize,
    mask: *mut f32,
    mask_len: usize,
    slots: *mut u64,
    slots_len: usize,
) -> sc_status {
    boundary(|| {
        // SAFETY: the caller's contract.
        let session = unsafe { in_mut(session, "session") }?;
        let robot = robot(session)?;
        let tracker = robot.tracker.as_mut().ok_or_else(no_tracker)?;
        let newest_time = tracker.latest_time();
        let stored_frames = tracker.frames();
        let w = tracker.window()?;
        if !info.is_null() {
            // SAFETY: non-NULL, writable (the caller's contract).
            let info = unsafe { in_mut(info, "info") }?;
            check_struct_size::<sc_window_info>(info.struct_size, "sc_window_info")?;
            *info = sc_window_info {
                struct_size: std::mem::size_of::<sc_window_info>(),
                n_max: w.n_max,
                t_obs: w.t_obs,
                features: w.features,
                stored_frames,
                extrapolated_frames: w.extrapolated_frames,
                over_capacity: w.over_capacity,
                dropped: w.dropped.len(),
                newest_time: newest_time.unwrap_or(0.0),
            };
        }
        if data_len > 0 || !data.is_null() {
            // SAFETY: the caller's contract for `data`.
            unsafe { copy_out(&w.data, data, data_len, std::ptr::null_mut(), "data") }?;
        }
        if mask_len > 0 || !mask.is_null() {
            // SAFETY: the caller's contract for `mask`.
            unsafe { copy_out(&w.mask, mask, mask_len, std::ptr::null_mut(), "mask") }?;
        }
        if slots_len > 0 || !slots.is_null() {
            let n = w.slots.len();
            if slots_len < n {
                return Err(Fail::new(
                    SC_ERR_BUFFER_TOO_SMALL,
                    format!("slots: the buffer holds {slots_len}, {n} are needed"),
                ));
            }
            // SAFETY: the caller's contract for `slots`.
            let dst = unsafe { out_slice(slots, n, "slots") }?;
            for (d, s) in dst.iter_mut().zip(&w.slots) {
                *d = s.unwrap_or(SC_NO_TRACK);
            }
        }
        Ok(())
    })
}

// ---------------------------------------------------------------------------
// Images.

/// Converts a caller's image into `dst`, reusing its buffer (and `packed`
/// for RGBA): no allocation once a resolution has been seen.
fn fill_rgb(image: &sc_image, dst: &mut Rgb, packed: &mut Vec<u8>) -> Outcome {
    // SAFETY: `data` holds `len` readable bytes (the caller's contract
    // stated on `sc_image`).
    let bytes = unsafe { in_slice(image.data, image.len, "image.data") }?;
    let (w, h, stride) = (image.width, image.height, image.stride);
    match image.format {
        SC_PIXEL_RGB8 => dst.fill_from_u8(bytes, w, h, stride, PixelOrder::Rgb)?,
        SC_PIXEL_BGR8 => dst.fill_from_u8(bytes, w, h, stride, PixelOrder::Bgr)?,
        SC_PIXEL_RGBA8 => {
            let row = w
                .checked_mul(4)
                .ok_or_else(|| Fail::invalid(format!("image width {w} is too large")))?;
            if stride < row {
                return Err(Fail::invalid(format!(
                    "camera buffer: stride {stride} is less than 4 * width = {row} bytes"
                )));
            }
            let needed = h
                .checked_sub(1)
                .and_then(|r| r.checked_mul(stride))
                .and_then(|n| n.checked_add(row));
            if w == 0 || h == 0 || needed.is_none_or(|n| n > bytes.len()) {
                // The RGB path names empty and short buffers the same way.
                return Err(dst
                    .fill_from_u8(&[], w, h, w.saturating_mul(3), PixelOrder::Rgb)
                    .err()
                    .map(Fail::from)
                    .unwrap_or_else(|| {
                        Fail::invalid(format!(
                            "camera buffer: {} bytes for {h} rows of {row} bytes every \
                                 {stride} bytes: too short",
                            bytes.len()
                        ))
                    }));
            }
            packed.clear();
            for r in 0..h {
                let line = &bytes[r * stride..r * stride + row];
                for px in line.chunks_exact(4) {
                    packed.extend_from_slice(&px[..3]);
                }
            }
            dst.fill_from_u8(packed, w, h, w * 3, PixelOrder::Rgb)?;
        }
        other => {
            return Err(Fail::invalid(format!(
                "image.format {other} is not SC_PIXEL_RGB8 (1), SC_PIXEL_BGR8 (2) or \
                 SC_PIXEL_RGBA8 (3)"
            )));
        }
    }
    Ok(())
}

fn roi(region: Option<&sc_roi>) -> Option<Roi> {
    region.map(|r| Roi {
        x: r.x,
        y: r.y,
        width: r.width,
        height: r.height,
    })
}

// ---------------------------------------------------------------------------
// The crossing decision.

/// Decides for the tracker's current window at `now` (seconds on the
/// tracker's clock) and the camera `image` (NULL: the camera is down),
/// classifying the light in `light_region` of it (NULL: the whole image).
/// Fail-safe: any problem, a malformed image included, is a Don't cross
/// decision with its reason, and the call returns `SC_OK`; only a NULL
/// `session` or `out` or a wrong `struct_size` is an error status. The
/// variable-length parts stay in the session (`sc_decision_*`).
///
/// # Safety
/// `session` is a live session; `image` and `light_region` are NULL or
/// point to initialised structs (`image->data` to `image->len` bytes);
/// `out` points to a writable `sc_decision`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn sc_decide(
    session: *mut sc_session,
    image: *const sc_image,
    light_region: *const sc_roi,
    now: f64,
    out: *mut sc_decision,
) -> sc_status {
    boundary(|| {
        // SAFETY: the caller's contract.
        let session = unsafe { in_mut(session, "session") }?;
        // SAFETY: the caller's contract.
        let out = unsafe { in_mut(out, "out") }?;
        check_struct_size::<sc_decision>(out.struct_size, "sc_decision")?;
        // SAFETY: NULL or initialised (the caller's contract).
        let image = unsafe { image.as_ref() };
        // SAFETY: NULL or initialised (the caller's contract).
        let region = roi(unsafe { light_region.as_ref() });
        let frame_interval = session
            .model
            .net
            .tcnn()
            .and_then(|t| t.config().frame_interval)
            .map(f64::from);
        let robot = robot(session)?;
        let camera = match image {
            Some(img) => fill_rgb(img, &mut robot.camera, &mut robot.rgba_packed).map(|()| true),
            None => Ok(false),
        };
        let empty = streetcross::scene::window::Window::default();
        let (window, window_error) = match robot.tracker.as_mut().map(|t| t.window()) {
            Some(Ok(w)) => (w, None),
            Some(Err(e)) => (&empty, Some(e)),
            None => (&empty, None),
        };
        let d = &mut robot.decision;
        match (camera, window_error) {
            (Err(fail), _) => fail_safe(d, streetcross::Error::invalid("image", fail.message)),
            (Ok(_), Some(e)) => fail_safe(d, e),
            (Ok(has_camera), None) => robot.predictor.decide_into(
                has_camera.then_some(&robot.camera),
                region,
                window,
                now,
                d,
            ),
        }
        copy_window(&mut robot.window, window);
        robot.time_step = ros2::time_step(window, frame_interval);
        robot.labels.clear();
        if let Some(t) = robot.tracker.as_ref() {
            robot.labels.extend(
                t.slot_classes()
                    .iter()
                    .map(|c| c.map_or(ros2::label::UNKNOWN, ros2::agent_label)),
            );
        }
        robot.decided = true;
        *out = decision_struct(&robot.decision);
        Ok(())
    })
}

/// A Don't cross for an input the predictor never saw.
fn fail_safe(d: &mut Decision, e: streetcross::Error) {
    *d = Decision {
        verdict: streetcross::crossing::Verdict::DontCross {
            reason: Reason::Error(Arc::new(e)),
        },
        ..Decision::default()
    };
}

/// Copies the window a decision was made on, reusing `dst`'s buffers.
fn copy_window(
    dst: &mut streetcross::scene::window::Window,
    src: &streetcross::scene::window::Window,
) {
    dst.n_max = src.n_max;
    dst.t_obs = src.t_obs;
    dst.features = src.features;
    dst.data.clone_from(&src.data);
    dst.mask.clone_from(&src.mask);
    dst.slots.clone_from(&src.slots);
    dst.dropped.clone_from(&src.dropped);
    dst.frame_times.clone_from(&src.frame_times);
    dst.extrapolated_frames = src.extrapolated_frames;
    dst.over_capacity = src.over_capacity;
}

fn reason_code(reason: Option<&Reason>) -> sc_reason {
    match reason {
        None => SC_REASON_NONE,
        Some(r) => match r {
            Reason::BelowThreshold { .. } => SC_REASON_BELOW_THRESHOLD,
            Reason::MissingImage => SC_REASON_MISSING_IMAGE,
            Reason::EmptyWindow => SC_REASON_EMPTY_WINDOW,
            Reason::StaleWindow { .. } => SC_REASON_STALE_WINDOW,
            Reason::NonFiniteOutput => SC_REASON_NON_FINITE_OUTPUT,
            Reason::Error(_) => SC_REASON_ERROR,
            Reason::Panicked => SC_REASON_PANICKED,
            Reason::TooManyAgents { .. } => SC_REASON_TOO_MANY_AGENTS,
            Reason::FrameSpacing { .. } => SC_REASON_FRAME_SPACING,
            Reason::ImplausiblePosition { .. } => SC_REASON_IMPLAUSIBLE_POSITION,
            Reason::ImplausibleSpeed { .. } => SC_REASON_IMPLAUSIBLE_SPEED,
            Reason::ImageTooSmall { .. } => SC_REASON_IMAGE_TOO_SMALL,
            Reason::UntrainedModel { .. } => SC_REASON_UNTRAINED_MODEL,
            Reason::DeadlineMissed { .. } => SC_REASON_DEADLINE_MISSED,
        },
    }
}

fn decision_struct(d: &Decision) -> sc_decision {
    let ms = |t: Duration| t.as_secs_f64() * 1e3;
    let threshold = match &d.verdict {
        streetcross::crossing::Verdict::Cross { threshold, .. }
        | streetcross::crossing::Verdict::DontCross {
            reason: Reason::BelowThreshold { threshold, .. },
        } => *threshold,
        _ => 0.0,
    };
    sc_decision {
        struct_size: std::mem::size_of::<sc_decision>(),
        cross: d.cross().into(),
        reason: reason_code(d.verdict.reason()),
        mode: match d.mode {
            Mode::NotRun => SC_MODE_NOT_RUN,
            Mode::Full => SC_MODE_FULL,
            Mode::MotionOnly => SC_MODE_MOTION_ONLY,
        },
        has_p_cross: d.p_cross().is_some().into(),
        p_cross: d.p_cross().unwrap_or(0.0),
        threshold,
        light_state: d.light.as_ref().map_or(SC_LIGHT_NONE, |l| match l.state {
            LightState::Off => SC_LIGHT_OFF,
            LightState::Red => SC_LIGHT_RED,
            LightState::Green => SC_LIGHT_GREEN,
            LightState::Yellow => SC_LIGHT_YELLOW,
            LightState::Other(_) => SC_LIGHT_OTHER,
        }),
        light_class: d.light.as_ref().map_or(0, |l| l.class),
        light_classes: d.light.as_ref().map_or(0, |l| l.probs.len()),
        has_trajectories: d.trajectories.is_some().into(),
        dropped_agents: d.dropped_agents.len(),
        timings: sc_timings {
            preprocess_ms: ms(d.timings.preprocess),
            motion_ms: ms(d.timings.motion),
            image_ms: ms(d.timings.image),
            fusion_ms: ms(d.timings.fusion),
            total_ms: ms(d.timings.total),
        },
    }
}

fn last_decision(session: &mut sc_session) -> Result<&mut Robot, Fail> {
    let robot = robot(session)?;
    if !robot.decided {
        return Err(Fail::new(
            SC_ERR_NO_RESULT,
            "no decision yet: call sc_decide first",
        ));
    }
    Ok(robot)
}

/// The last decision's verdict as text (the reason of a Don't cross, with
/// its figures), NUL-terminated, into `buf` (`len` bytes); `needed` (may be
/// NULL) gets the bytes needed, NUL included.
///
/// # Safety
/// `session` is a live session; `buf` holds `len` writable bytes; `needed`
/// is NULL or writable.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn sc_decision_reason(
    session: *mut sc_session,
    buf: *mut c_char,
    len: usize,
    needed: *mut usize,
) -> sc_status {
    boundary(|| {
        // SAFETY: the caller's contract.
        let session = unsafe { in_mut(session, "session") }?;
        let robot = last_decision(session)?;
        let text =
            CString::new(robot.decision.verdict.to_string().replace('\0', " ")).unwrap_or_default();
        let bytes = text.as_bytes_with_nul();
        // SAFETY: `c_char` and `u8` have one layout; the caller's contract
        // for `buf` and `needed`.
        unsafe { copy_out(bytes, buf.cast::<u8>(), len, needed, "reason") }
    })
}

/// The last decision's light probabilities (model class order) into `out`.
///
/// # Safety
/// `session` is a live session; `out` holds `len` writable floats;
/// `needed` is NULL or writable.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn sc_decision_light_probs(
    session: *mut sc_session,
    out: *mut f32,
    len: usize,
    needed: *mut usize,
) -> sc_status {
    boundary(|| {
        // SAFETY: the caller's contract.
        let session = unsafe { in_mut(session, "session") }?;
        let robot = last_decision(session)?;
        let probs = robot.decision.light.as_ref().map_or(&[][..], |l| &l.probs);
        // SAFETY: the caller's contract.
        unsafe { copy_out(probs, out, len, needed, "light probabilities") }
    })
}

/// The last decision's agents that found no slot.
///
/// # Safety
/// `session` is a live session; `out` holds `len` writable ids; `needed` is
/// NULL or writable.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn sc_decision_dropped_agents(
    session: *mut sc_session,
    out: *mut u64,
    len: usize,
    needed: *mut usize,
) -> sc_status {
    boundary(|| {
        // SAFETY: the caller's contract.
        let session = unsafe { in_mut(session, "session") }?;
        let robot = last_decision(session)?;
        // SAFETY: the caller's contract.
        unsafe {
            copy_out(
                &robot.decision.dropped_agents,
                out,
                len,
                needed,
                "dropped agents",
            )
        }
    })
}

fn write_prediction(
    p: &streetcross::nets::ia_tcnn::Prediction,
    out: &sc_prediction_out,
) -> Outcome {
    check_struct_size::<sc_prediction_out>(out.struct_size, "sc_prediction_out")?;
    let none = std::ptr::null_mut();
    // SAFETY: each buffer holds its length (the caller's contract on
    // `sc_prediction_out`).
    unsafe {
        copy_out(&p.mean, out.mean, out.mean_len, none, "mean")?;
        copy_out(&p.sigma, out.sigma, out.sigma_len, none, "sigma")?;
        copy_out(&p.rho, out.rho, out.rho_len, none, "rho")?;
        copy_out(&p.p_valid, out.p_valid, out.p_valid_len, none, "p_valid")?;
        if !out.quat.is_null() && !p.quat.is_empty() {
            copy_out(&p.quat, out.quat, out.quat_len, none, "quat")?;
        }
    }
    Ok(())
}

/// The last decision's predicted trajectories (batch 1) into `out`'s
/// buffers; `SC_ERR_NO_RESULT` when the motion stream did not run.
///
/// # Safety
/// `session` is a live session; `out` points to an initialised
/// `sc_prediction_out` whose buffers hold their lengths.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn sc_decision_trajectories(
    session: *mut sc_session,
    out: *const sc_prediction_out,
) -> sc_status {
    boundary(|| {
        // SAFETY: the caller's contract.
        let session = unsafe { in_mut(session, "session") }?;
        // SAFETY: the caller's contract.
        let out = unsafe { in_ref(out, "out") }?;
        let robot = last_decision(session)?;
        let p = robot.decision.trajectories.as_ref().ok_or_else(|| {
            Fail::new(
                SC_ERR_NO_RESULT,
                "the last decision ran no motion stream: no trajectories",
            )
        })?;
        write_prediction(p, out)
    })
}

// ---------------------------------------------------------------------------
// Each network alone.

impl Alone {
    fn pool(&mut self, threads: usize) -> Result<&ThreadPool, Fail> {
        if self.pool.is_none() {
            self.pool = Some(ThreadPool::new(threads)?);
        }
        Ok(self.pool.as_ref().expect("set above"))
    }

    /// Converts and preprocesses `image` for AtteNet into `preprocessed`.
    fn preprocess(&mut self, pre: &Preprocess, image: &sc_image, region: Option<Roi>) -> Outcome {
        let img = self.image.get_or_insert_with(|| Rgb {
            width: 0,
            height: 0,
            data: Vec::new(),
        });
        fill_rgb(image, img, &mut self.rgba_packed)?;
        self.preprocessed.resize(pre.size * pre.size * 3, 0.0);
        match region {
            Some(r) => pre.apply_region(img, r, &mut self.preprocessed, &mut self.scratch)?,
            None => pre.apply(img, &mut self.preprocessed, &mut self.scratch)?,
        }
        Ok(())
    }
}

/// Runs IA-TCNN alone (the model's, or an ARCP's motion stream) on `batch`
/// scenes: `window [batch, N_max, T_obs, features]` and `mask [batch,
/// N_max, T_obs]` (0 or 1), in the caller's frame; the outputs go to
/// `out`'s buffers (see `sc_prediction_out`).
///
/// # Safety
/// `session` is a live session; `window` and `mask` hold their lengths;
/// `out` points to an initialised `sc_prediction_out`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn sc_ia_tcnn_predict(
    session: *mut sc_session,
    window: *const f32,
    window_len: usize,
    mask: *const f32,
    mask_len: usize,
    batch: usize,
    out: *const sc_prediction_out,
) -> sc_status {
    boundary(|| {
        // SAFETY: the caller's contract.
        let session = unsafe { in_mut(session, "session") }?;
        // SAFETY: the caller's contract.
        let window = unsafe { in_slice(window, window_len, "window") }?;
        // SAFETY: the caller's contract.
        let mask = unsafe { in_slice(mask, mask_len, "mask") }?;
        // SAFETY: the caller's contract.
        let out = unsafe { in_ref(out, "out") }?;
        let model = Arc::clone(&session.model);
        let net = model.net.tcnn().ok_or_else(|| {
            Fail::new(
                SC_ERR_WRONG_MODEL,
                "the model has no IA-TCNN (motion stream)",
            )
        })?;
        if batch == 0 {
            return Err(Fail::invalid("batch is 0"));
        }
        check_len(window.len(), net.window_len(batch), "window")?;
        check_len(mask.len(), net.mask_len(batch), "mask")?;
        let alone = &mut session.alone;
        if alone.tcnn.as_ref().is_none_or(|ws| ws.batch() != batch) {
            alone.tcnn = Some(net.workspace(batch));
        }
        alone.pool(session.threads)?;
        let (Some(pool), Some(ws)) = (alone.pool.as_ref(), alone.tcnn.as_mut()) else {
            return Err(Fail::invalid("no workspace"));
        };
        let p = net.forward(pool, window, mask, ws)?;
        write_prediction(p, out)
    })
}

fn check_len(got: usize, want: usize, what: &str) -> Outcome {
    if got != want {
        return Err(Fail::invalid(format!(
            "{what} has {got} floats, the model takes {want}"
        )));
    }
    Ok(())
}

/// Runs AtteNet alone (the model's, or an ARCP's image stream) on `image`
/// (or its `region`, NULL: all of it), preprocessed as the model's config
/// says; the class probabilities go to `probs` (`probs_len` at least the
/// model's classes) and the most probable class to `best` (may be NULL).
///
/// # Safety
/// `session` is a live session; `image` points to an initialised
/// `sc_image`; `region` is NULL or initialised; `probs` holds `probs_len`
/// floats; `best` is NULL or writable.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn sc_attenet_classify(
    session: *mut sc_session,
    image: *const sc_image,
    region: *const sc_roi,
    probs: *mut f32,
    probs_len: usize,
    best: *mut usize,
) -> sc_status {
    boundary(|| {
        // SAFETY: the caller's contract.
        let session = unsafe { in_mut(session, "session") }?;
        // SAFETY: the caller's contract.
        let image = unsafe { in_ref(image, "image") }?;
        // SAFETY: NULL or initialised (the caller's contract).
        let region = roi(unsafe { region.as_ref() });
        let model = Arc::clone(&session.model);
        let net = model.net.attenet().ok_or_else(|| {
            Fail::new(
                SC_ERR_WRONG_MODEL,
                "the model has no AtteNet (image stream)",
            )
        })?;
        let alone = &mut session.alone;
        alone.preprocess(&net.config().preprocess(), image, region)?;
        if alone.attenet.is_none() {
            alone.attenet = Some(net.workspace(1));
        }
        alone.pool(session.threads)?;
        let (Some(pool), Some(ws)) = (alone.pool.as_ref(), alone.attenet.as_mut()) else {
            return Err(Fail::invalid("no workspace"));
        };
        let light = net.forward(pool, &alone.preprocessed, ws)?;
        // SAFETY: the caller's contract.
        unsafe {
            copy_out(
                &light.probs,
                probs,
                probs_len,
                std::ptr::null_mut(),
                "probs",
            )
        }?;
        // SAFETY: the caller's contract.
        unsafe { write_opt(best, light.best(0)) };
        Ok(())
    })
}

/// Runs ARCP alone, without the fail-safe checks of `sc_decide`: P(cross)
/// for one scene (`window [N_max, T_obs, features]`, `mask [N_max, T_obs]`,
/// both NULL / 0 for a model without a motion stream) and `image` (NULL
/// for a model without an image stream) into `*p_cross`.
///
/// # Safety
/// As `sc_ia_tcnn_predict` and `sc_attenet_classify`; `p_cross` writable.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn sc_arcp_forward(
    session: *mut sc_session,
    window: *const f32,
    window_len: usize,
    mask: *const f32,
    mask_len: usize,
    image: *const sc_image,
    region: *const sc_roi,
    p_cross: *mut f32,
) -> sc_status {
    boundary(|| {
        // SAFETY: the caller's contract.
        let session = unsafe { in_mut(session, "session") }?;
        // SAFETY: the caller's contract.
        let window = unsafe { in_slice(window, window_len, "window") }?;
        // SAFETY: the caller's contract.
        let mask = unsafe { in_slice(mask, mask_len, "mask") }?;
        // SAFETY: NULL or initialised (the caller's contract).
        let image = unsafe { image.as_ref() };
        // SAFETY: NULL or initialised (the caller's contract).
        let region = roi(unsafe { region.as_ref() });
        // SAFETY: the caller's contract.
        let p_cross = unsafe { in_mut(p_cross, "p_cross") }?;
        let model = Arc::clone(&session.model);
        let Net::Arcp(net) = &model.net else {
            return Err(Fail::new(SC_ERR_WRONG_MODEL, "the model is not ARCP"));
        };
        let alone = &mut session.alone;
        if let Some(t) = net.tcnn() {
            check_len(window.len(), t.window_len(1), "window")?;
            check_len(mask.len(), t.mask_len(1), "mask")?;
        }
        match (net.attenet(), image) {
            (Some(a), Some(img)) => alone.preprocess(&a.config().preprocess(), img, region)?,
            (Some(_), None) => {
                return Err(Fail::invalid(
                    "the model has an image stream: give an image",
                ));
            }
            (None, _) => {}
        }
        if alone.arcp.is_none() {
            alone.arcp = Some(net.workspace(1));
        }
        alone.pool(session.threads)?;
        let (Some(pool), Some(ws)) = (alone.pool.as_ref(), alone.arcp.as_mut()) else {
            return Err(Fail::invalid("no workspace"));
        };
        let inputs = ArcpInputs {
            window: net.tcnn().map(|_| window),
            mask: net.tcnn().map(|_| mask),
            image: net.attenet().map(|_| alone.preprocessed.as_slice()),
        };
        let out = net.forward(pool, inputs, ws)?;
        *p_cross = out.p_cross[0];
        Ok(())
    })
}

// ---------------------------------------------------------------------------
// ROS 2 shaped outputs.

/// The last decision's trajectories as `PredictedObjects` fields: one
/// object per occupied slot into `objects` (`objects_needed` gets the
/// count), and object `i`'s path at `poses[i * T_pred ..]` (`poses_len` at
/// least count * T_pred). `covariances` (may be NULL with length 0) gets
/// 36 doubles per pose, each pose's 6 x 6 row-major covariance (x / y block
/// filled). The time step is the model's `frame_interval`, or the window's
/// observed frame spacing. Labels read the tracker's class codes 0..3 as
/// pedestrian, cyclist, car, other.
///
/// # Safety
/// `session` is a live session; every buffer holds its length;
/// `objects_needed` is NULL or writable.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn sc_ros2_predicted_objects(
    session: *mut sc_session,
    objects: *mut sc_ros2_predicted_object,
    objects_len: usize,
    objects_needed: *mut usize,
    poses: *mut sc_ros2_pose,
    poses_len: usize,
    covariances: *mut f64,
    covariances_len: usize,
) -> sc_status {
    boundary(|| {
        // SAFETY: the caller's contract.
        let session = unsafe { in_mut(session, "session") }?;
        let robot = last_decision(session)?;
        let p = robot.decision.trajectories.as_ref().ok_or_else(|| {
            Fail::new(
                SC_ERR_NO_RESULT,
                "the last decision ran no motion stream: no trajectories",
            )
        })?;
        let step = robot
            .time_step
            .ok_or_else(|| Fail::invalid("the window has fewer than two frames: no time step"))?;
        let found = ros2::predicted_objects(p, &robot.window, &robot.labels, step)?;
        let flat: Vec<sc_ros2_predicted_object> = found.iter().map(c_object).collect();
        // SAFETY: the caller's contract.
        unsafe { copy_out(&flat, objects, objects_len, objects_needed, "objects") }?;
        let paths: Vec<sc_ros2_pose> = found
            .iter()
            .flat_map(|o| o.predicted_paths[0].path.iter().map(c_pose))
            .collect();
        let none = std::ptr::null_mut();
        // SAFETY: the caller's contract.
        unsafe { copy_out(&paths, poses, poses_len, none, "poses") }?;
        if !covariances.is_null() || covariances_len > 0 {
            let cov: Vec<f64> = found
                .iter()
                .flat_map(|o| o.predicted_paths[0].covariance.iter().flatten().copied())
                .collect();
            // SAFETY: the caller's contract.
            unsafe { copy_out(&cov, covariances, covariances_len, none, "covariances") }?;
        }
        Ok(())
    })
}

fn c_pose(p: &ros2::Pose) -> sc_ros2_pose {
    sc_ros2_pose {
        x: p.x,
        y: p.y,
        z: p.z,
        qx: p.qx,
        qy: p.qy,
        qz: p.qz,
        qw: p.qw,
    }
}

fn c_object(o: &ros2::PredictedObject) -> sc_ros2_predicted_object {
    let path = &o.predicted_paths[0];
    sc_ros2_predicted_object {
        uuid: o.object_id,
        track_id: o.track_id,
        existence_probability: o.existence_probability,
        label: o.label,
        initial_pose: c_pose(&o.initial_pose),
        initial_covariance: o.initial_covariance,
        time_step_sec: path.time_step.sec,
        time_step_nanosec: path.time_step.nanosec,
        confidence: path.confidence,
        path_len: path.path.len(),
    }
}

/// The last decision's light reading as `TrafficLightGroup.elements`: one
/// element into `out` (`needed` gets 1), or none when the image stream did
/// not run (`needed` gets 0, `SC_OK`).
///
/// # Safety
/// `session` is a live session; `out` holds `len` writable elements;
/// `needed` is NULL or writable.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn sc_ros2_traffic_light_elements(
    session: *mut sc_session,
    out: *mut sc_ros2_traffic_light_element,
    len: usize,
    needed: *mut usize,
) -> sc_status {
    boundary(|| {
        // SAFETY: the caller's contract.
        let session = unsafe { in_mut(session, "session") }?;
        let robot = last_decision(session)?;
        let elements: Vec<sc_ros2_traffic_light_element> = robot
            .decision
            .light
            .as_ref()
            .map(ros2::traffic_light_elements)
            .unwrap_or_default()
            .iter()
            .map(|e| sc_ros2_traffic_light_element {
                color: e.color,
                shape: e.shape,
                status: e.status,
                confidence: e.confidence,
            })
            .collect();
        // SAFETY: the caller's contract.
        unsafe { copy_out(&elements, out, len, needed, "traffic light elements") }
    })
}
