//! The API a robot links against: camera image and tracked agents in, a
//! fail-safe Cross / Don't cross out.
//!
//! [`CrossingPredictor::decide`] never panics and never returns an error:
//! a missing image, an empty, stale or malformed window, a non-finite
//! output, or any engine error yields **Don't cross** with the reason in
//! [`Decision::reason`]. After the first call a decision allocates nothing
//! on the normal path.
//!
//! ```
//! use streetcross::crossing::CrossingPredictor;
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
//! let decision = robot.decide(None, tracks.window()?, 2.8);
//! assert!(!decision.cross);
//! println!("{}", decision.reason);
//! # Ok(())
//! # }
//! ```

use std::fmt;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::Path;
use std::time::{Duration, Instant};

use crate::error::{Error, Result};
use crate::io::image::{Preprocess, Rgb};
use crate::io::weights::WeightFile;
use crate::kernels::{Isa, ThreadPool};
use crate::nets::arcp::{Arcp, ArcpInputs, ArcpWorkspace};
use crate::nets::ia_tcnn::Prediction;
use crate::nets::tracker::TrackerWindow;
use crate::nets::window::Window;

/// Why a decision came out as it did.
#[derive(Clone, Debug, PartialEq)]
pub enum Reason {
    /// The network's P(cross) reached the threshold.
    SafeToCross {
        /// The threshold it reached.
        threshold: f32,
    },
    /// The network's P(cross) stayed below the threshold.
    NotSafe {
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
    /// An input was malformed or the engine failed; the text says which.
    Error(String),
}

impl fmt::Display for Reason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Reason::SafeToCross { threshold } => {
                write!(f, "P(cross) is at least the threshold {threshold}")
            }
            Reason::NotSafe { threshold } => {
                write!(f, "P(cross) is below the threshold {threshold}")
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
    /// No model ran (a fail-safe decision before inference).
    None,
}

/// The traffic-light reading behind a decision.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Light {
    /// Most probable class name.
    pub state: String,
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

/// One crossing decision.
#[derive(Clone, Debug, PartialEq)]
pub struct Decision {
    /// Cross (true) or Don't cross (false).
    pub cross: bool,
    /// The network's P(cross); 0 when no model ran.
    pub p_cross: f32,
    /// Why.
    pub reason: Reason,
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

impl Decision {
    fn dont_cross(reason: Reason) -> Decision {
        Decision {
            cross: false,
            p_cross: 0.0,
            reason,
            mode: Mode::None,
            light: None,
            trajectories: None,
            dropped_agents: Vec::new(),
            timings: Timings::default(),
        }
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
        let preprocess = net.attenet().map(|a| {
            let c = a.config();
            Preprocess {
                resize: c.resize,
                size: c.size,
                mean: c.mean,
                std: c.std,
            }
        });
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
    decision: Decision,
    /// Buffers of the decision's optional parts while they are `None`, so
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
            decision: Decision::dont_cross(Reason::EmptyWindow),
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
    pub fn decide(&mut self, image: Option<&Rgb>, window: &Window, now: f64) -> &Decision {
        let started = Instant::now();
        let outcome = catch_unwind(AssertUnwindSafe(|| self.try_decide(image, window, now)));
        let reason = match outcome {
            Ok(Ok(())) => None,
            Ok(Err(e)) => Some(Reason::Error(e.to_string())),
            Err(_) => Some(Reason::Error("internal error: the engine panicked".into())),
        };
        if let Some(reason) = reason {
            self.fail(reason);
        }
        self.decision.timings.total = started.elapsed();
        &self.decision
    }

    /// Resets the decision to a fail-safe Don't cross.
    fn fail(&mut self, reason: Reason) {
        let d = &mut self.decision;
        d.cross = false;
        d.p_cross = 0.0;
        d.reason = reason;
        d.mode = Mode::None;
        if let Some(l) = d.light.take() {
            self.spare_light = Some(l);
        }
        if let Some(t) = d.trajectories.take() {
            self.spare_trajectories = Some(t);
        }
        d.dropped_agents.clear();
    }

    fn try_decide(&mut self, image: Option<&Rgb>, window: &Window, now: f64) -> Result<()> {
        self.decision.timings = Timings::default();
        let Some(&newest) = window.frame_times.last() else {
            self.fail(Reason::EmptyWindow);
            return Ok(());
        };
        let age = now - newest;
        if !(age.is_finite()
            && age <= self.safety.max_window_age
            && age >= -self.safety.max_clock_skew)
        {
            self.fail(Reason::StaleWindow { age });
            return Ok(());
        }
        let (model, mode) = match (image, self.motion_only.as_mut()) {
            (Some(_), _) => (&mut self.full, Mode::Full),
            (None, Some(m)) => (m, Mode::MotionOnly),
            (None, None) if self.full.net.attenet().is_some() => {
                self.fail(Reason::MissingImage);
                return Ok(());
            }
            (None, None) => (&mut self.full, Mode::Full),
        };
        let pre_started = Instant::now();
        if let (Some(pre), Some(img)) = (&model.preprocess, image) {
            pre.apply(img, &mut model.image, &mut model.scratch)?;
        }
        let preprocess = pre_started.elapsed();
        let inputs = ArcpInputs {
            window: model.net.tcnn().map(|_| window.data.as_slice()),
            mask: model.net.tcnn().map(|_| window.mask.as_slice()),
            image: model.preprocess.as_ref().map(|_| model.image.as_slice()),
        };
        let out = model.net.forward(&self.pool, inputs, &mut model.ws)?;
        let p = out.p_cross[0];
        let threshold = model.net.config().threshold;
        let d = &mut self.decision;
        d.timings.preprocess = preprocess;
        d.timings.motion = out.timings.motion;
        d.timings.image = out.timings.image;
        d.timings.fusion = out.timings.fusion;
        if !p.is_finite() {
            self.fail(Reason::NonFiniteOutput);
            return Ok(());
        }
        d.p_cross = p;
        d.cross = p >= threshold;
        d.reason = if d.cross {
            Reason::SafeToCross { threshold }
        } else {
            Reason::NotSafe { threshold }
        };
        d.mode = mode;
        // Copy the streams' outputs into buffers kept across calls.
        match out.light {
            Some(l) => {
                let dst = d
                    .light
                    .get_or_insert_with(|| self.spare_light.take().unwrap_or_default());
                dst.state.clone_from(&l.classes[l.best(0)]);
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
