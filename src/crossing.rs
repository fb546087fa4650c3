//! The API a robot links against: camera image and tracked agents in, a
//! fail-safe Cross / Don't cross out.
//!
//! [`CrossingPredictor::decide`] never panics and never returns an error:
//! a missing image, an empty, stale or malformed window, a non-finite
//! output, or any engine error yields [`Verdict::DontCross`] with the
//! [`Reason`]. So do agents the network would not see, frames not spaced
//! at the model's `frame_interval`, implausible positions, speeds or image
//! sizes, an untrained model and a missed deadline, each with bounds in
//! [`Safety`] (`docs/contract.md#decision-and-fail-safe`). The verdict is one enum, so "cross" can never sit beside a
//! reason that says otherwise. [`CrossingPredictor::decide_into`] fills a
//! [`Decision`] the caller keeps; after the first call it allocates nothing
//! on the normal path.
//!
//! ```
//! use streetcross::crossing::{CrossingPredictor, Reason, Verdict};
//! use streetcross::scene::{AgentClass, Detection};
//!
//! # fn main() -> streetcross::Result<()> {
//! let mut robot = CrossingPredictor::load("tests/golden/arcp_avg.safetensors", 1)?;
//! let mut tracks = robot.tracker(64)?;
//! for tick in 0..8 {
//!     let t = tick as f64 * 0.4;
//!     let (x, y) = (4.0 - 0.5 * t as f32, 2.0);
//!     let seen = [Detection { track_id: 7, class: AgentClass::Pedestrian, x, y, v: None, yaw: None }];
//!     let report = tracks.push_frame(t, &seen)?;
//!     assert_eq!(report.over_capacity, 0);
//! }
//! // No camera image: a fail-safe Don't cross, with the reason.
//! let decision = robot.decide(None, None, tracks.window()?, 2.8);
//! assert!(!decision.cross());
//! assert!(matches!(decision.verdict, Verdict::DontCross { reason: Reason::MissingImage }));
//! println!("{}", decision.verdict);
//! # Ok(())
//! # }
//! ```

use std::fmt;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant};

use crate::error::{Error, Result};
use crate::io::image::{Preprocess, Rgb, Roi};
use crate::io::weights::WeightFile;
use crate::kernels::calibrate::Selection;
use crate::kernels::{Isa, ThreadPool};
use crate::nets::arcp::{Arcp, ArcpInputs, ArcpWorkspace};
use crate::nets::ia_tcnn::Prediction;
use crate::scene::tracker::TrackerWindow;
use crate::scene::window::Window;

/// Cross or Don't cross, with what backs it.
#[derive(Clone, Debug, PartialEq)]
pub enum Verdict {
    /// The network's P(cross) reached the model's threshold.
    Cross {
        /// The network's P(cross).
        p_cross: f32,
        /// The threshold it reached.
        threshold: f32,
    },
    /// Don't cross, and why.
    DontCross {
        /// Why.
        reason: Reason,
    },
}

impl Verdict {
    /// True only for [`Verdict::Cross`].
    pub fn is_cross(&self) -> bool {
        matches!(self, Verdict::Cross { .. })
    }

    /// The network's P(cross), when a model ran and gave a finite one.
    pub fn p_cross(&self) -> Option<f32> {
        match self {
            Verdict::Cross { p_cross, .. }
            | Verdict::DontCross {
                reason: Reason::BelowThreshold { p_cross, .. },
            } => Some(*p_cross),
            Verdict::DontCross { .. } => None,
        }
    }

    /// The reason of a Don't cross; `None` for Cross.
    pub fn reason(&self) -> Option<&Reason> {
        match self {
            Verdict::Cross { .. } => None,
            Verdict::DontCross { reason } => Some(reason),
        }
    }
}

impl fmt::Display for Verdict {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Verdict::Cross { p_cross, threshold } => {
                write!(
                    f,
                    "P(cross) {p_cross:.3} is at least the threshold {threshold}"
                )
            }
            Verdict::DontCross { reason } => reason.fmt(f),
        }
    }
}

/// Why a decision is Don't cross.
#[derive(Clone, Debug)]
pub enum Reason {
    /// The network's P(cross) stayed below the threshold.
    BelowThreshold {
        /// The network's P(cross).
        p_cross: f32,
        /// The threshold it missed.
        threshold: f32,
    },
    /// No camera image and no motion-only model to fall back on.
    MissingImage,
    /// The window holds no frames.
    EmptyWindow,
    /// The newest frame is too old (or from the future) for `now`.
    StaleWindow {
        /// `now - newest frame time`, seconds.
        age: f64,
    },
    /// The network produced a non-finite probability.
    NonFiniteOutput,
    /// An input was malformed or the engine failed: the engine's error.
    /// Shared, so that a [`Decision`] stays cheap to clone.
    Error(Arc<Error>),
    /// The engine panicked (a bug); the predictor stays usable.
    Panicked,
    /// More agents were seen than the network can take: the ones left out
    /// are agents it did not see.
    TooManyAgents {
        /// Agents seen: in a slot, dropped for want of a slot, or never
        /// stored by the tracker (at least).
        seen: usize,
        /// Agent slots the model holds, `N_max`.
        slots: usize,
        /// Of `seen`, detections the tracker did not store (its per-frame
        /// capacity), the most of any one frame.
        not_stored: usize,
    },
    /// The window's frames are not spaced at the model's frame interval.
    FrameSpacing {
        /// The observed spacing furthest from `expected`, seconds.
        measured: f64,
        /// The model's `frame_interval`, seconds.
        expected: f64,
    },
    /// An agent's position is farther than [`Safety::max_distance`].
    ImplausiblePosition {
        /// Its track id (`None`: a window without slot ids).
        track_id: Option<u64>,
        /// Its x, metres.
        x: f32,
        /// Its y, metres.
        y: f32,
        /// The bound on |x| and |y|, metres.
        limit: f32,
    },
    /// An agent's speed (measured, or between two of its frames) is above
    /// [`Safety::max_speed`].
    ImplausibleSpeed {
        /// Its track id (`None`: a window without slot ids).
        track_id: Option<u64>,
        /// The speed, m/s.
        speed: f32,
        /// The bound, m/s.
        limit: f32,
    },
    /// The camera image (or the light region) is smaller than
    /// [`Safety::min_image_side`] on a side.
    ImageTooSmall {
        /// Its width, pixels.
        width: usize,
        /// Its height, pixels.
        height: usize,
        /// The smallest side accepted, pixels.
        min_side: usize,
    },
    /// The model's weights are not trained (its `trained_on` says so) and
    /// [`Safety::allow_untrained`] is off.
    UntrainedModel {
        /// The `trained_on` text that says so.
        trained_on: Arc<str>,
    },
    /// The decision took longer than [`Safety::deadline`].
    DeadlineMissed {
        /// The time the decision took.
        took: Duration,
        /// The deadline.
        deadline: Duration,
    },
}

/// Errors compare by their message (the engine's [`Error`] holds an
/// `std::io::Error`, which has no equality).
impl PartialEq for Reason {
    fn eq(&self, other: &Self) -> bool {
        use Reason::*;
        match (self, other) {
            (
                BelowThreshold {
                    p_cross: a,
                    threshold: t,
                },
                BelowThreshold {
                    p_cross: b,
                    threshold: u,
                },
            ) => a == b && t == u,
            (StaleWindow { age: a }, StaleWindow { age: b }) => a == b,
            (Error(a), Error(b)) => Arc::ptr_eq(a, b) || a.to_string() == b.to_string(),
            (
                TooManyAgents {
                    seen: a,
                    slots: b,
                    not_stored: c,
                },
                TooManyAgents {
                    seen: x,
                    slots: y,
                    not_stored: z,
                },
            ) => (a, b, c) == (x, y, z),
            (
                FrameSpacing {
                    measured: a,
                    expected: b,
                },
                FrameSpacing {
                    measured: x,
                    expected: y,
                },
            ) => (a, b) == (x, y),
            (
                ImplausiblePosition {
                    track_id: a,
                    x: b,
                    y: c,
                    limit: d,
                },
                ImplausiblePosition {
                    track_id: e,
                    x: f,
                    y: g,
                    limit: h,
                },
            ) => (a, b, c, d) == (e, f, g, h),
            (
                ImplausibleSpeed {
                    track_id: a,
                    speed: b,
                    limit: c,
                },
                ImplausibleSpeed {
                    track_id: x,
                    speed: y,
                    limit: z,
                },
            ) => (a, b, c) == (x, y, z),
            (
                ImageTooSmall {
                    width: a,
                    height: b,
                    min_side: c,
                },
                ImageTooSmall {
                    width: x,
                    height: y,
                    min_side: z,
                },
            ) => (a, b, c) == (x, y, z),
            (UntrainedModel { trained_on: a }, UntrainedModel { trained_on: b }) => a == b,
            (
                DeadlineMissed {
                    took: a,
                    deadline: b,
                },
                DeadlineMissed {
                    took: x,
                    deadline: y,
                },
            ) => (a, b) == (x, y),
            (MissingImage, MissingImage)
            | (EmptyWindow, EmptyWindow)
            | (NonFiniteOutput, NonFiniteOutput)
            | (Panicked, Panicked) => true,
            _ => false,
        }
    }
}

impl fmt::Display for Reason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Reason::BelowThreshold { p_cross, threshold } => {
                write!(
                    f,
                    "P(cross) {p_cross:.3} is below the threshold {threshold}"
                )
            }
            Reason::MissingImage => {
                f.write_str("no camera image, and no motion-only model to fall back on")
            }
            Reason::EmptyWindow => f.write_str("the track window holds no frames"),
            Reason::StaleWindow { age } => {
                write!(f, "the newest tracked frame is {age:.2} s from now")
            }
            Reason::NonFiniteOutput => f.write_str("the network produced a non-finite probability"),
            Reason::Error(e) => write!(f, "{e}"),
            Reason::Panicked => f.write_str("internal error: the engine panicked"),
            Reason::TooManyAgents {
                seen,
                slots,
                not_stored,
            } => {
                write!(
                    f,
                    "{seen} agents seen, the model holds {slots}: the network would not see them all"
                )?;
                if *not_stored > 0 {
                    write!(
                        f,
                        " ({not_stored} detections beyond the tracker's capacity)"
                    )?;
                }
                Ok(())
            }
            Reason::FrameSpacing { measured, expected } => write!(
                f,
                "frames are {measured:.3} s apart, the model expects {expected:.3} s"
            ),
            Reason::ImplausiblePosition {
                track_id,
                x,
                y,
                limit,
            } => write!(
                f,
                "{} at ({x}, {y}) m, beyond the plausible {limit} m",
                Agent(*track_id)
            ),
            Reason::ImplausibleSpeed {
                track_id,
                speed,
                limit,
            } => write!(
                f,
                "{} moves at {speed} m/s, above the plausible {limit} m/s",
                Agent(*track_id)
            ),
            Reason::ImageTooSmall {
                width,
                height,
                min_side,
            } => write!(
                f,
                "the camera image is {width} x {height} pixels, smaller than {min_side} x {min_side}"
            ),
            Reason::UntrainedModel { trained_on } => write!(
                f,
                "UNTRAINED model (trained_on: {trained_on:?}): its decisions mean nothing"
            ),
            Reason::DeadlineMissed { took, deadline } => write!(
                f,
                "the decision took {:.1} ms, past the deadline of {:.1} ms",
                took.as_secs_f64() * 1e3,
                deadline.as_secs_f64() * 1e3
            ),
        }
    }
}

/// An agent by track id, for messages.
struct Agent(Option<u64>);

impl fmt::Display for Agent {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.0 {
            Some(id) => write!(f, "track {id}"),
            None => f.write_str("an agent"),
        }
    }
}

/// Whether a config's `trained_on` says the weights are not trained: empty,
/// or containing "random", "untrained" or "seeded" (any case). The
/// example models and test goldens say "random init, seed N".
pub fn untrained(trained_on: &str) -> bool {
    let t = trained_on.to_ascii_lowercase();
    t.trim().is_empty()
        || ["random", "untrained", "seeded"]
            .iter()
            .any(|w| t.contains(w))
}

/// Which model made the decision.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// The full model on image and tracks.
    Full,
    /// The motion-only model (ARCP(MP)), used while the camera is down.
    MotionOnly,
    /// No model ran: the decision is a fail-safe one, made before inference.
    NotRun,
}

/// The traffic light's state, from the AtteNet class the model rates most
/// probable (class names matched case-insensitively). Not to be confused
/// with [`crate::nets::attenet::LightState`], AtteNet's raw batch output.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum LightState {
    /// No light lit (or none visible).
    #[default]
    Off,
    /// Red.
    Red,
    /// Green.
    Green,
    /// Yellow (amber).
    Yellow,
    /// A class of a model trained on other names: its index in the model's
    /// class order (`model().attenet().unwrap().config().classes`).
    Other(usize),
}

impl LightState {
    /// The state for class `index` named `name`.
    pub fn from_class(index: usize, name: &str) -> LightState {
        // No allocation: this runs on every decision.
        let is = |n: &str| name.eq_ignore_ascii_case(n);
        if is("off") {
            LightState::Off
        } else if is("red") {
            LightState::Red
        } else if is("green") {
            LightState::Green
        } else if is("yellow") || is("amber") {
            LightState::Yellow
        } else {
            LightState::Other(index)
        }
    }
}

impl fmt::Display for LightState {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            LightState::Off => f.write_str("off"),
            LightState::Red => f.write_str("red"),
            LightState::Green => f.write_str("green"),
            LightState::Yellow => f.write_str("yellow"),
            LightState::Other(i) => write!(f, "class {i}"),
        }
    }
}

/// The traffic-light reading behind a decision.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Light {
    /// The most probable state.
    pub state: LightState,
    /// Index of the most probable class, in the model's class order.
    pub class: usize,
    /// Probability per class, in the model's class order.
    pub probs: Vec<f32>,
}

/// Wall time per stage of one decision.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Timings {
    /// Image resize, crop and normalisation.
    pub preprocess: Duration,
    /// IA-TCNN and the motion map.
    pub motion: Duration,
    /// AtteNet.
    pub image: Duration,
    /// Fusion classifier.
    pub fusion: Duration,
    /// The whole call.
    pub total: Duration,
}

/// One crossing decision, owned by the caller.
#[derive(Clone, Debug, PartialEq)]
pub struct Decision {
    /// Cross or Don't cross, with P(cross) or the reason.
    pub verdict: Verdict,
    /// Which model decided.
    pub mode: Mode,
    /// The light state, when the image stream ran.
    pub light: Option<Light>,
    /// Every slot's predicted trajectory, when the motion stream ran
    /// (`batch` 1, positions in the caller's frame).
    pub trajectories: Option<Prediction>,
    /// Agents that did not fit in the window's slots, listed with
    /// [`Reason::TooManyAgents`]; a decision of the model has none (a
    /// window with dropped agents is not decided on).
    pub dropped_agents: Vec<u64>,
    /// Time per stage.
    pub timings: Timings,
}

/// A fail-safe Don't cross ([`Reason::EmptyWindow`]: nothing seen yet), the
/// starting value for [`CrossingPredictor::decide_into`].
impl Default for Decision {
    fn default() -> Self {
        Decision {
            verdict: Verdict::DontCross {
                reason: Reason::EmptyWindow,
            },
            mode: Mode::NotRun,
            light: None,
            trajectories: None,
            dropped_agents: Vec::new(),
            timings: Timings::default(),
        }
    }
}

impl Decision {
    /// True only when the verdict is Cross.
    pub fn cross(&self) -> bool {
        self.verdict.is_cross()
    }

    /// The network's P(cross), when a model ran and gave a finite one.
    pub fn p_cross(&self) -> Option<f32> {
        self.verdict.p_cross()
    }
}

/// Tunables of the fail-safe checks (`docs/contract.md#decision-and-fail-safe`).
/// Build one with `..Safety::default()` so that new checks keep their
/// defaults.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Safety {
    /// Oldest acceptable newest frame, seconds before `now` (default 1).
    pub max_window_age: f64,
    /// How far in the future a frame time may be (clock skew), seconds
    /// (default 0.05).
    pub max_clock_skew: f64,
    /// Largest relative difference between two observed frames' spacing
    /// and the model's `frame_interval` (default 0.25: 0.3 to 0.5 s at
    /// 0.4 s). Unused for a model whose config states no interval.
    pub frame_interval_tolerance: f64,
    /// Bound on an agent's |x| and |y| in the window, metres (default
    /// 1000: the robot's frame, a kilometre either way).
    pub max_distance: f32,
    /// Bound on an agent's speed, measured or between two of its frames,
    /// m/s (default 60, above any road vehicle in a city).
    pub max_speed: f32,
    /// Smallest side of the camera image (or of the light region, when
    /// one is given), pixels (default 8).
    pub min_image_side: usize,
    /// Whether a model whose `trained_on` says it is untrained (see
    /// [`untrained`]) may decide (default false: it gives Don't cross).
    pub allow_untrained: bool,
    /// Longest a decision may take; a later one whose model ran is Don't
    /// cross with [`Reason::DeadlineMissed`] (default `None`: no deadline).
    pub deadline: Option<Duration>,
}

impl Default for Safety {
    fn default() -> Self {
        Safety {
            max_window_age: 1.0,
            max_clock_skew: 0.05,
            frame_interval_tolerance: 0.25,
            max_distance: 1000.0,
            max_speed: 60.0,
            min_image_side: 8,
            allow_untrained: false,
            deadline: None,
        }
    }
}

/// One loaded model with its workspace and input buffers.
#[derive(Debug)]
struct Model {
    /// Shared, so that predictors on several threads use one copy of the
    /// weights ([`CrossingPredictor::from_shared`]).
    net: Arc<Arcp>,
    ws: ArcpWorkspace,
    preprocess: Option<Preprocess>,
    image: Vec<f32>,
    scratch: Vec<f32>,
    /// The first `trained_on` (ARCP's, IA-TCNN's, AtteNet's) that says the
    /// weights are untrained.
    untrained: Option<Arc<str>>,
    /// The IA-TCNN's `frame_interval`, seconds.
    frame_interval: Option<f64>,
}

impl Model {
    fn new(net: Arc<Arcp>) -> Model {
        let preprocess = net.attenet().map(|a| a.config().preprocess());
        let image = vec![0.0; preprocess.as_ref().map_or(0, |p| p.size * p.size * 3)];
        let texts = [
            Some(net.config().trained_on.as_str()),
            net.tcnn().map(|t| t.config().trained_on.as_str()),
            net.attenet().map(|a| a.config().trained_on.as_str()),
        ];
        let untrained = texts
            .into_iter()
            .flatten()
            .find(|t| untrained(t))
            .map(Arc::from);
        let frame_interval = net
            .tcnn()
            .and_then(|t| t.config().frame_interval)
            .map(f64::from);
        Model {
            ws: net.workspace(1),
            net,
            preprocess,
            image,
            scratch: Vec::new(),
            untrained,
            frame_interval,
        }
    }
}

/// The fused crossing model, ready for a robot loop. `Send`; use one per
/// thread (decide takes `&mut self` because it reuses its buffers).
#[derive(Debug)]
pub struct CrossingPredictor {
    full: Model,
    motion_only: Option<Model>,
    pool: ThreadPool,
    safety: Safety,
    /// Buffers of a decision's optional parts while they are `None`, so
    /// that switching modes does not allocate.
    spare_light: Option<Light>,
    spare_trajectories: Option<Prediction>,
}

impl CrossingPredictor {
    /// Loads an ARCP weight file; the engine runs on `threads` threads.
    pub fn load(path: impl AsRef<Path>, threads: usize) -> Result<Self> {
        Self::from_file(&WeightFile::open(path.as_ref())?, threads)
    }

    /// [`load`](Self::load) with every conv layer's algorithm chosen by
    /// timing the candidates on this CPU at `threads` threads, for windows
    /// of about `agents` agents ([`Selection::Measure`]): faster where the
    /// cost rule's fit does not match this CPU, for a longer load (tens of
    /// ms for the shipped models) whose choice can differ from one load to
    /// the next (outputs within the golden tolerance either way).
    pub fn load_calibrated(path: impl AsRef<Path>, threads: usize, agents: usize) -> Result<Self> {
        let file = WeightFile::open(path.as_ref())?;
        let pool = ThreadPool::new(threads)?;
        let selection = Selection::Measure {
            pool: &pool,
            batch: 1,
            agents: agents.max(1),
        };
        let net = Arcp::from_weights_with(&file, Isa::selected()?, selection)?;
        Self::from_shared(Arc::new(net), threads)
    }

    /// [`load`](Self::load) from the bytes of a weight file.
    pub fn from_bytes(bytes: &[u8], threads: usize) -> Result<Self> {
        Self::from_file(&WeightFile::from_bytes(bytes, "<bytes>")?, threads)
    }

    fn from_file(file: &WeightFile, threads: usize) -> Result<Self> {
        let net = Arcp::from_weights(file, Isa::selected()?)?;
        Self::from_shared(Arc::new(net), threads)
    }

    /// A predictor over an ARCP already loaded, shared with other
    /// predictors (one per thread, as a C or Python caller holds one model
    /// and a session per thread): the weights are not copied, only the
    /// workspace and the thread pool are this predictor's own.
    pub fn from_shared(net: Arc<Arcp>, threads: usize) -> Result<Self> {
        Ok(CrossingPredictor {
            full: Model::new(net),
            motion_only: None,
            pool: ThreadPool::new(threads)?,
            safety: Safety::default(),
            spare_light: None,
            spare_trajectories: None,
        })
    }

    /// Adds a motion-only ARCP (`modalities: ["motion"]`) that decides while
    /// the camera is down; its window shape must match the main model's.
    pub fn with_motion_only(mut self, path: impl AsRef<Path>) -> Result<Self> {
        let net = Arcp::load(path, Isa::selected()?)?;
        let (Some(mine), Some(theirs)) = (self.full.net.tcnn(), net.tcnn()) else {
            return Err(Error::invalid(
                "motion-only model",
                "both models need a motion stream",
            ));
        };
        if net.attenet().is_some() {
            return Err(Error::invalid(
                "motion-only model",
                "it must not need an image",
            ));
        }
        let (a, b) = (mine.config(), theirs.config());
        if (a.n_max, a.t_obs, a.profile) != (b.n_max, b.t_obs, b.profile) {
            return Err(Error::invalid(
                "motion-only model",
                format!(
                    "window N_max {} / T_obs {} / {} differs from the main model's {} / {} / {}",
                    b.n_max,
                    b.t_obs,
                    b.profile.name(),
                    a.n_max,
                    a.t_obs,
                    a.profile.name()
                ),
            ));
        }
        self.motion_only = Some(Model::new(Arc::new(net)));
        Ok(self)
    }

    /// Changes the fail-safe tunables.
    pub fn with_safety(mut self, safety: Safety) -> Self {
        self.safety = safety;
        self
    }

    /// Changes the fail-safe tunables of a predictor in use.
    pub fn set_safety(&mut self, safety: Safety) {
        self.safety = safety;
    }

    /// The fail-safe tunables in force.
    pub fn safety(&self) -> Safety {
        self.safety
    }

    /// The `trained_on` of the first loaded model (main, then motion-only;
    /// ARCP, then its sub-networks) that says its weights are untrained
    /// (see [`untrained`]); `None` when every model says it is trained.
    pub fn untrained(&self) -> Option<&str> {
        self.full
            .untrained
            .as_deref()
            .or_else(|| self.motion_only.as_ref()?.untrained.as_deref())
    }

    /// A streaming track window shaped for this model, holding at most
    /// `max_detections` detections per frame.
    pub fn tracker(&self, max_detections: usize) -> Result<TrackerWindow> {
        let c = self
            .full
            .net
            .tcnn()
            .ok_or_else(|| Error::invalid("crossing", "the model has no motion stream"))?
            .config();
        TrackerWindow::new(c.n_max, c.t_obs, c.profile, max_detections)
    }

    /// The main model.
    pub fn model(&self) -> &Arcp {
        &self.full.net
    }

    /// Decides for the scene in `window` (newest frame at or before `now`,
    /// seconds on the window's clock) and the camera `image`, if any.
    /// Never fails: any problem gives Don't cross with the reason.
    ///
    /// `light_region`, when the robot's map or detector knows where the
    /// traffic light is, is that region of `image` (pixels of the image):
    /// the light is classified from those pixels alone, as if they were an
    /// image of their own. `None` uses the whole image. A region that is
    /// empty or not inside the image gives Don't cross with
    /// [`Reason::Error`] naming both; without an image it is unused.
    ///
    /// Returns a new [`Decision`]; a loop that must not allocate keeps one
    /// and calls [`decide_into`](Self::decide_into) instead.
    pub fn decide(
        &mut self,
        image: Option<&Rgb>,
        light_region: Option<Roi>,
        window: &Window,
        now: f64,
    ) -> Decision {
        let mut decision = Decision::default();
        self.decide_into(image, light_region, window, now, &mut decision);
        decision
    }

    /// [`decide`](Self::decide) into a decision the caller keeps: every
    /// field of `out` is overwritten, and its buffers are reused, so after
    /// the first call a decision allocates nothing on the normal path.
    pub fn decide_into(
        &mut self,
        image: Option<&Rgb>,
        light_region: Option<Roi>,
        window: &Window,
        now: f64,
        out: &mut Decision,
    ) {
        let started = Instant::now();
        let outcome = catch_unwind(AssertUnwindSafe(|| {
            self.try_decide(image, light_region, window, now, &mut *out)
        }));
        let reason = match outcome {
            Ok(Ok(())) => None,
            Ok(Err(e)) => Some(Reason::Error(Arc::new(e))),
            Err(_) => Some(Reason::Panicked),
        };
        if let Some(reason) = reason {
            self.fail(out, reason);
        }
        let took = started.elapsed();
        out.timings.total = took;
        // A fail-safe reason found before inference is kept: it is the
        // more useful one, and that decision is Don't cross already.
        if let Some(deadline) = self.safety.deadline
            && took > deadline
            && out.mode != Mode::NotRun
        {
            self.fail(out, Reason::DeadlineMissed { took, deadline });
        }
    }

    /// Resets `d` to a fail-safe Don't cross.
    fn fail(&mut self, d: &mut Decision, reason: Reason) {
        d.verdict = Verdict::DontCross { reason };
        d.mode = Mode::NotRun;
        if let Some(l) = d.light.take() {
            self.spare_light = Some(l);
        }
        if let Some(t) = d.trajectories.take() {
            self.spare_trajectories = Some(t);
        }
        d.dropped_agents.clear();
    }

    fn try_decide(
        &mut self,
        image: Option<&Rgb>,
        light_region: Option<Roi>,
        window: &Window,
        now: f64,
        d: &mut Decision,
    ) -> Result<()> {
        d.timings = Timings::default();
        let Some(&newest) = window.frame_times.last() else {
            self.fail(d, Reason::EmptyWindow);
            return Ok(());
        };
        let age = now - newest;
        if !(age.is_finite()
            && age <= self.safety.max_window_age
            && age >= -self.safety.max_clock_skew)
        {
            self.fail(d, Reason::StaleWindow { age });
            return Ok(());
        }
        let (model, mode) = match (image, self.motion_only.as_mut()) {
            (Some(_), _) => (&mut self.full, Mode::Full),
            (None, Some(m)) => (m, Mode::MotionOnly),
            (None, None) if self.full.net.attenet().is_some() => {
                self.fail(d, Reason::MissingImage);
                return Ok(());
            }
            (None, None) => (&mut self.full, Mode::Full),
        };
        let safety = self.safety;
        let refusal = match &model.untrained {
            Some(t) if !safety.allow_untrained => Some(Reason::UntrainedModel {
                trained_on: Arc::clone(t),
            }),
            _ => None,
        }
        .or_else(|| {
            model
                .net
                .tcnn()
                .and_then(|_| check_window(window, model.frame_interval, &safety))
        })
        .or_else(|| {
            let img = image.filter(|_| model.preprocess.is_some())?;
            let (width, height) =
                light_region.map_or((img.width, img.height), |r| (r.width, r.height));
            (width.min(height) < safety.min_image_side).then_some(Reason::ImageTooSmall {
                width,
                height,
                min_side: safety.min_image_side,
            })
        });
        if let Some(reason) = refusal {
            let too_many = matches!(reason, Reason::TooManyAgents { .. });
            self.fail(d, reason);
            if too_many {
                // Who was left out; a failure path, so it may allocate.
                d.dropped_agents.clone_from(&window.dropped);
            }
            return Ok(());
        }
        let pre_started = Instant::now();
        if let (Some(pre), Some(img)) = (&model.preprocess, image) {
            match light_region {
                Some(region) => {
                    pre.apply_region(img, region, &mut model.image, &mut model.scratch)?
                }
                None => pre.apply(img, &mut model.image, &mut model.scratch)?,
            }
        }
        let preprocess = pre_started.elapsed();
        let inputs = ArcpInputs {
            window: model.net.tcnn().map(|_| window.data.as_slice()),
            mask: model.net.tcnn().map(|_| window.mask.as_slice()),
            image: model.preprocess.as_ref().map(|_| model.image.as_slice()),
        };
        let out = model.net.forward(&self.pool, inputs, &mut model.ws)?;
        let p_cross = out.p_cross[0];
        let threshold = model.net.config().threshold;
        d.timings.preprocess = preprocess;
        d.timings.motion = out.timings.motion;
        d.timings.image = out.timings.image;
        d.timings.fusion = out.timings.fusion;
        if !p_cross.is_finite() {
            self.fail(d, Reason::NonFiniteOutput);
            return Ok(());
        }
        d.verdict = if p_cross >= threshold {
            Verdict::Cross { p_cross, threshold }
        } else {
            Verdict::DontCross {
                reason: Reason::BelowThreshold { p_cross, threshold },
            }
        };
        d.mode = mode;
        // Copy the streams' outputs into buffers kept across calls.
        match out.light {
            Some(l) => {
                let dst = d
                    .light
                    .get_or_insert_with(|| self.spare_light.take().unwrap_or_default());
                let best = l.best(0);
                dst.class = best;
                dst.state = LightState::from_class(best, &l.classes[best]);
                dst.probs.clone_from(&l.probs);
            }
            None => {
                if let Some(l) = d.light.take() {
                    self.spare_light = Some(l);
                }
            }
        }
        match out.trajectories {
            Some(t) => d
                .trajectories
                .get_or_insert_with(|| self.spare_trajectories.take().unwrap_or_default())
                .copy_from(t),
            None => {
                if let Some(t) = d.trajectories.take() {
                    self.spare_trajectories = Some(t);
                }
            }
        }
        d.dropped_agents.clone_from(&window.dropped);
        Ok(())
    }
}

/// The fail-safe checks of a motion window before it reaches the network:
/// agents left out, frame spacing, implausible positions and speeds. Values
/// that are not finite are left to the engine, which names them.
/// The fail-safe checks [`CrossingPredictor::decide`] makes of a motion
/// window at time `now` before any network runs (empty or stale window,
/// agents left out, frame spacing against `frame_interval`, implausible
/// positions and speeds), for deciders other than ARCP that must refuse the
/// same windows (the crossing benchmark's NCP and forest).
pub fn window_refusal(
    window: &Window,
    now: f64,
    frame_interval: Option<f64>,
    safety: &Safety,
) -> Option<Reason> {
    let Some(&newest) = window.frame_times.last() else {
        return Some(Reason::EmptyWindow);
    };
    let age = now - newest;
    if !(age.is_finite() && age <= safety.max_window_age && age >= -safety.max_clock_skew) {
        return Some(Reason::StaleWindow { age });
    }
    check_window(window, frame_interval, safety)
}

fn check_window(window: &Window, frame_interval: Option<f64>, safety: &Safety) -> Option<Reason> {
    let in_slots = window.slots.iter().flatten().count();
    if !window.dropped.is_empty() || window.over_capacity > 0 {
        return Some(Reason::TooManyAgents {
            seen: in_slots + window.dropped.len() + window.over_capacity,
            slots: window.n_max,
            not_stored: window.over_capacity,
        });
    }
    let times = &window.frame_times;
    let observed = &times[window.extrapolated_frames.min(times.len())..];
    if let Some(expected) = frame_interval {
        let worst = observed
            .windows(2)
            .map(|w| w[1] - w[0])
            .max_by(|a, b| (a - expected).abs().total_cmp(&(b - expected).abs()));
        // Written so that a NaN tolerance refuses rather than passes.
        let within = |m: f64| (m - expected).abs() <= safety.frame_interval_tolerance * expected;
        if let Some(measured) = worst.filter(|&m| !within(m)) {
            return Some(Reason::FrameSpacing { measured, expected });
        }
    }
    let (t_obs, nf) = (window.t_obs, window.features);
    if nf < 2
        || window.data.len() < window.n_max * t_obs * nf
        || window.mask.len() < window.n_max * t_obs
    {
        return None; // misshapen: the engine's error says how
    }
    for r in 0..window.n_max {
        let track_id = window.slots.get(r).copied().flatten();
        let mut prev: Option<(usize, f32, f32)> = None;
        for f in 0..t_obs {
            if window.mask[r * t_obs + f] == 0.0 {
                continue;
            }
            let px = &window.data[(r * t_obs + f) * nf..(r * t_obs + f + 1) * nf];
            let (x, y) = (px[0], px[1]);
            if !(x.is_finite() && y.is_finite()) {
                return None;
            }
            if x.abs() > safety.max_distance || y.abs() > safety.max_distance {
                return Some(Reason::ImplausiblePosition {
                    track_id,
                    x,
                    y,
                    limit: safety.max_distance,
                });
            }
            let measured = if nf == 5 { Some(px[2].abs()) } else { None };
            let between = prev.and_then(|(g, gx, gy)| {
                let dt = times.get(f)? - times.get(g)?;
                let dist = (f64::from(x) - f64::from(gx)).hypot(f64::from(y) - f64::from(gy));
                (dt > 0.0).then(|| (dist / dt) as f32)
            });
            for speed in [measured, between].into_iter().flatten() {
                if speed.is_finite() && speed > safety.max_speed {
                    return Some(Reason::ImplausibleSpeed {
                        track_id,
                        speed,
                        limit: safety.max_speed,
                    });
                }
            }
            prev = Some((f, x, y));
        }
    }
    None
}
