//! The API a robot links against: camera image and tracked agents in, a
//! fail-safe Cross / Don't cross out.
//!
//! [`CrossingPredictor::decide`] never panics and never returns an error:
//! a missing image, an empty, stale or malformed window, a non-finite
//! output, or any engine error yields [`Verdict::DontCross`] with the
//! [`Reason`]. The verdict is one enum, so "cross" can never sit beside a
//! reason that says otherwise. [`CrossingPredictor::decide_into`] fills a
//! [`Decision`] the caller keeps; after the first call it allocates nothing
//! on the normal path.
//!
//! ```
//! use streetcross::crossing::{CrossingPredictor, Reason, Verdict};
//! use streetcross::nets::tracker::FrameDetection;
//!
//! # fn main() -> streetcross::Result<()> {
//! let mut robot = CrossingPredictor::load("tests/golden/arcp_avg.safetensors", 1)?;
//! let mut tracks = robot.tracker(64)?;
//! for tick in 0..8 {
//!     let t = tick as f64 * 0.4;
//!     let seen = [FrameDetection { track_id: 7, class: 0, x: 4.0 - 0.5 * t as f32, y: 2.0, v: None, yaw: None }];
//!     tracks.push_frame(t, &seen)?;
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
use crate::kernels::{Isa, ThreadPool};
use crate::nets::arcp::{Arcp, ArcpInputs, ArcpWorkspace};
use crate::nets::ia_tcnn::Prediction;
use crate::nets::tracker::TrackerWindow;
use crate::nets::window::Window;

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
        }
    }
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
    /// Agents that did not fit in the window's slots.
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

/// Tunables of the fail-safe checks.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Safety {
    /// Oldest acceptable newest frame, seconds before `now`.
    pub max_window_age: f64,
    /// How far in the future a frame time may be (clock skew), seconds.
    pub max_clock_skew: f64,
}

impl Default for Safety {
    fn default() -> Self {
        Safety {
            max_window_age: 1.0,
            max_clock_skew: 0.05,
        }
    }
}

/// One loaded model with its workspace and input buffers.
#[derive(Debug)]
struct Model {
    net: Arcp,
    ws: ArcpWorkspace,
    preprocess: Option<Preprocess>,
    image: Vec<f32>,
    scratch: Vec<f32>,
}

impl Model {
    fn new(net: Arcp) -> Model {
        let preprocess = net.attenet().map(|a| a.config().preprocess());
        let image = vec![0.0; preprocess.as_ref().map_or(0, |p| p.size * p.size * 3)];
        Model {
            ws: net.workspace(1),
            net,
            preprocess,
            image,
            scratch: Vec::new(),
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

    /// [`load`](Self::load) from the bytes of a weight file.
    pub fn from_bytes(bytes: &[u8], threads: usize) -> Result<Self> {
        Self::from_file(&WeightFile::from_bytes(bytes, "<bytes>")?, threads)
    }

    fn from_file(file: &WeightFile, threads: usize) -> Result<Self> {
        let net = Arcp::from_weights(file, Isa::selected()?)?;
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
        self.motion_only = Some(Model::new(net));
        Ok(self)
    }

    /// Changes the fail-safe tunables.
    pub fn with_safety(mut self, safety: Safety) -> Self {
        self.safety = safety;
        self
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
        TrackerWindow::new(c.n_max, c.t_obs, c.profile.features() == 5, max_detections)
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
        out.timings.total = started.elapsed();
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
