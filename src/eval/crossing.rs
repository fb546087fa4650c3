//! Crossing labels from ground truth, the DUT crossing benchmark, and the
//! scores of a crossing method against those labels
//! (`docs/crossing_benchmark.md`).
//!
//! # The rule ([`CrossingRule::label`])
//! A robot waits at the kerb; its [`Corridor`] is the strip it would cross
//! along: from its position, along its heading, `length` (the road width)
//! long and `width` wide, in the track file's frame. From a tick at time
//! `t0` it would cross at `speed`, taking `D = length / speed` seconds. The
//! tick is **safe** iff all of these hold:
//! 1. **Light.** There is no light (DUT's crosswalk is unsignalised), or it
//!    shows green or is off. Off counts as unsignalised, as the `CV+TLR`
//!    rule reads it; red, yellow and unknown classes forbid crossing.
//! 2. **Corridor.** No vehicle (car), cyclist or agent of an unknown class
//!    (treated as a vehicle: fail-safe) is inside the corridor grown by
//!    `margin` on every side at any instant of `[t0, t0 + D]`. The whole
//!    corridor must stay clear for the whole crossing, not only the part
//!    the robot occupies: a car on the far lane while the robot is still on
//!    the near one is a conflict, as for a person who waits until the road
//!    is clear (the paper: "the robot is expected to wait at the sidewalk
//!    until the intersection becomes safe for crossing").
//! 3. **Robot.** No agent of any class comes within `margin` of the robot's
//!    own position at the same instant, the robot moving from the kerb at
//!    `speed` along the corridor's centre line during `[t0, t0 + D]`.
//!    Pedestrians are only subject to this check: people walking the
//!    crosswalk with the robot, or waiting beside it, are no conflict
//!    unless they come within the margin. [`CrossingRule::pedestrian_margin`]
//!    may set another distance for pedestrians, or none at all: DUT's
//!    crowds come within any sensible margin of nearly every crossing, and
//!    the recorded people never saw a robot to make room for.
//!
//! Boundaries count as conflicts (a position exactly at the margin is
//! inside), so rounding never turns a touch into "safe".
//!
//! Positions are track reference points (centres). Between two samples an
//! agent moves in a straight line at constant speed (linear interpolation),
//! so the checks are exact for piecewise-linear motion and do not depend
//! on the sample rate: a fast car cannot jump over the corridor between
//! two samples. An agent exists only over its samples' time span: before
//! its first and after its last it is out of view (it left the scene).
//! Each path point may carry a `grow` (metres) that is added to the margin
//! for the segments it bounds (a prediction's uncertainty, [`PredictThenRule`]).
//!
//! **Defaults.** `speed` [`DEFAULT_SPEED`] 1.25 m/s: the median walking
//! speed of the DUT pedestrians who cross (1.26 m/s over 486 crossers), so
//! the robot is as fast as the people it crosses with. `margin`
//! [`DEFAULT_MARGIN`] 1.5 m: centre to centre it covers a car's half width
//! (about 0.9 m) with 0.6 m to spare when a car passes along the corridor,
//! and keeps about 1 m between the bodies of a person and the robot
//! (the outer end of the personal distance of proxemics). Corridor `width`
//! [`DEFAULT_CORRIDOR_WIDTH`] 2 m, as the corridor of `CV+TLR`
//! ([`crate::scene::Corridor`]). Limit: a car's nose is about
//! 2.3 m ahead of its centre, so a car that stops for the robot with its
//! nose more than 0.8 m into the corridor is not seen as a conflict.
//!
//! **Unlabelled ticks.** A tick whose crossing would end after the last
//! sample of its scene (`t0 + D` after the clip's end) has no label: its
//! future is not fully annotated. Such ticks are counted
//! ([`Balance::unlabelled`]) and left out of every score.
//!
//! # Ticks
//! A tick is one decision of one robot: a time, a corridor, the light, and
//! the observed window a method sees (the last `t_obs` samples up to the
//! tick, the motion model's input). The first tick of a scene is its
//! `t_obs`-th sample: the robot watches for `t_obs` samples before it
//! decides (the paper's robot "has to be started in a safe area" for the
//! first seconds). See [`dut_benchmark`] and [`track_benchmark`].
//!
//! # Methods and scores
//! A method ([`CrossingMethod`]) turns each tick's observed window (and
//! light) into a [`Call`]: safe or not, with `P(safe)` when it has one.
//! [`Truth`] feeds the true future to the rule (a plumbing check that must
//! score 100 %); [`PredictThenRule`] feeds a trajectory model's predicted
//! means (constant velocity or IA-TCNN), optionally grown by `k` sigma, to
//! the same rule. [`evaluate`] scores a method as the paper does (section
//! "Evaluation of the Crossing Decision"): precision, recall and accuracy
//! of the *safe* class, plus the false-safe rate, unsafe ticks called safe
//! per 1,000 unsafe ticks: the error that puts people at risk.

use std::collections::HashMap;
use std::fmt;
use std::path::Path;

use crate::crossing::LightState;
use crate::error::{Error, Result};
use crate::eval::datasets::{
    DUT_STRIDE_FRAMES, Dataset, Split, dut_clips, dut_observed, dut_split, locate,
};
use crate::eval::trajectory::{Model, predict_windows};
use crate::io::tracks::{DUT_FPS, TrackTable, read_dut};
use crate::nets::ia_tcnn::Prediction;
use crate::scene::window::Window;
use crate::scene::{AgentClass, Detection, Profile, TimedDetection};

/// The robot's crossing speed by default, m/s (module docs).
pub const DEFAULT_SPEED: f64 = 1.25;

/// The safety margin by default, metres (module docs).
pub const DEFAULT_MARGIN: f64 = 1.5;

/// The corridor's width by default, metres (module docs).
pub const DEFAULT_CORRIDOR_WIDTH: f64 = 2.0;

/// A predicted step counts when its `p_valid` is at least this (as the
/// `CV+TLR` rule of [`crate::nets::baselines::CvTlrRule`]).
pub const MIN_P_VALID: f32 = 0.5;

/// The `k` of `k`-sigma growth that [`choose_sigma_k`] tries.
pub const SIGMA_K_CANDIDATES: [f64; 7] = [0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0];

/// The DUT crosswalk's centre line, `y` in metres of the clips' frame
/// ([`survey_dut_crosswalk`] over all 17 clips, to the centimetre).
pub const DUT_CROSSWALK_Y: f64 = 11.61;

/// The DUT road's kerbs along the crosswalk, `x` in metres (west, east):
/// the survey's, to the centimetre: an 8.02 m road.
pub const DUT_KERBS_X: [f64; 2] = [9.33, 17.35];

/// The crossing strip of one robot at the kerb, in the track file's frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Corridor {
    /// The robot's position at the kerb, x (metres).
    pub x: f64,
    /// The robot's position at the kerb, y (metres).
    pub y: f64,
    /// The crossing direction, radians counter-clockwise from +x.
    pub heading: f64,
    /// Length along the heading: the road width, metres.
    pub length: f64,
    /// Width across the heading, centred on the robot, metres.
    pub width: f64,
}

impl Corridor {
    /// A corridor; position and heading finite, length and width finite
    /// and > 0.
    pub fn new(x: f64, y: f64, heading: f64, length: f64, width: f64) -> Result<Corridor> {
        let mut problems = Vec::new();
        if !(x.is_finite() && y.is_finite() && heading.is_finite()) {
            problems.push(format!(
                "position and heading must be finite, got ({x}, {y}) and {heading} rad"
            ));
        }
        if !(length.is_finite() && length > 0.0) {
            problems.push(format!("length must be finite and > 0, got {length}"));
        }
        if !(width.is_finite() && width > 0.0) {
            problems.push(format!("width must be finite and > 0, got {width}"));
        }
        if problems.is_empty() {
            Ok(Corridor {
                x,
                y,
                heading,
                length,
                width,
            })
        } else {
            Err(Error::Invalid {
                what: "corridor".into(),
                problems,
            })
        }
    }

    /// `(x, y)` in the corridor's frame: `[along, across]`, along from the
    /// kerb in the crossing direction, across positive to the robot's left.
    /// The robot's frame at the kerb, for methods that work in it.
    pub fn local(&self, x: f64, y: f64) -> [f64; 2] {
        let (s, c) = self.heading.sin_cos();
        let (dx, dy) = (x - self.x, y - self.y);
        [c * dx + s * dy, -s * dx + c * dy]
    }

    /// A heading (radians from the file's +x) in the corridor's frame,
    /// wrapped into `(-pi, pi]`.
    pub fn local_heading(&self, heading: f64) -> f64 {
        let tau = std::f64::consts::TAU;
        let h = (heading - self.heading).rem_euclid(tau);
        if h > std::f64::consts::PI { h - tau } else { h }
    }

    /// This corridor in its own robot's frame: from the origin along +x,
    /// same length and width.
    pub fn in_own_frame(&self) -> Corridor {
        Corridor {
            x: 0.0,
            y: 0.0,
            heading: 0.0,
            ..*self
        }
    }

    /// `d` in the corridor's frame ([`Self::local`]): position moved and
    /// turned, heading turned ([`Self::local_heading`]), speed kept.
    pub fn local_detection(&self, timed: &TimedDetection) -> TimedDetection {
        let d = &timed.detection;
        let [x, y] = self.local(f64::from(d.x), f64::from(d.y));
        TimedDetection {
            detection: Detection {
                x: x as f32,
                y: y as f32,
                yaw: d.yaw.map(|yaw| self.local_heading(f64::from(yaw)) as f32),
                ..*d
            },
            ..*timed
        }
    }
}

/// The safety rule of the module docs: crossing speed and margin.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CrossingRule {
    /// The robot's crossing speed, m/s.
    pub speed: f64,
    /// The clearance every check keeps, metres.
    pub margin: f64,
    /// The robot check's clearance for pedestrians: `Some(margin)` by
    /// default (the rule of the module docs); another distance, or `None`
    /// for "pedestrians are never a conflict", to study crowded scenes
    /// (`docs/crossing_benchmark.md`, label balance).
    pub pedestrian_margin: Option<f64>,
}

impl Default for CrossingRule {
    fn default() -> Self {
        CrossingRule {
            speed: DEFAULT_SPEED,
            margin: DEFAULT_MARGIN,
            pedestrian_margin: Some(DEFAULT_MARGIN),
        }
    }
}

/// One point of an agent's path.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PathPoint {
    /// Time, seconds.
    pub t: f64,
    /// Position x, metres.
    pub x: f64,
    /// Position y, metres.
    pub y: f64,
    /// Extra clearance at this point, metres (0 for the truth).
    pub grow: f64,
}

/// An agent's path: points by ascending time, straight lines between.
#[derive(Clone, Debug, PartialEq)]
pub struct AgentPath {
    /// Track id.
    pub track_id: u64,
    /// Kind of agent.
    pub class: AgentClass,
    /// The points, ascending `t`.
    pub points: Vec<PathPoint>,
}

/// Why a tick is unsafe: the first conflict found.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Conflict {
    /// The light forbids crossing.
    Light(LightState),
    /// A vehicle or cyclist is in the corridor grown by the margin.
    Corridor {
        /// Its track id.
        track_id: u64,
        /// Its class.
        class: AgentClass,
        /// When it is first inside, seconds.
        t: f64,
    },
    /// An agent comes within the margin of the robot.
    NearRobot {
        /// Its track id.
        track_id: u64,
        /// Its class.
        class: AgentClass,
        /// When it is closest (within the margin), seconds.
        t: f64,
        /// Its distance to the robot then, metres.
        distance: f64,
    },
}

/// A tick's label.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Label {
    /// Safe to cross.
    Safe,
    /// Not safe, and why.
    Unsafe(Conflict),
}

impl Label {
    /// True only for [`Label::Safe`].
    pub fn is_safe(&self) -> bool {
        matches!(self, Label::Safe)
    }
}

/// Whether `class` must keep out of the corridor (vehicles, cyclists and
/// unknown classes; not pedestrians).
pub fn keeps_out_of_corridor(class: AgentClass) -> bool {
    !matches!(class, AgentClass::Pedestrian)
}

/// Whether the light allows crossing: none, green or off.
pub fn light_allows(light: Option<LightState>) -> bool {
    matches!(light, None | Some(LightState::Green | LightState::Off))
}

impl CrossingRule {
    /// A rule; speed finite and > 0, margin finite and >= 0; pedestrians
    /// keep the same margin.
    pub fn new(speed: f64, margin: f64) -> Result<CrossingRule> {
        Self::with_pedestrian_margin(speed, margin, Some(margin))
    }

    /// A rule whose robot check keeps `pedestrian_margin` from pedestrians
    /// (`None`: pedestrians are never a conflict); finite and >= 0.
    pub fn with_pedestrian_margin(
        speed: f64,
        margin: f64,
        pedestrian_margin: Option<f64>,
    ) -> Result<CrossingRule> {
        let mut problems = Vec::new();
        if !(speed.is_finite() && speed > 0.0) {
            problems.push(format!("speed must be finite and > 0 m/s, got {speed}"));
        }
        if !(margin.is_finite() && margin >= 0.0) {
            problems.push(format!("margin must be finite and >= 0 m, got {margin}"));
        }
        if let Some(m) = pedestrian_margin
            && !(m.is_finite() && m >= 0.0)
        {
            problems.push(format!(
                "pedestrian margin must be finite and >= 0 m, got {m}"
            ));
        }
        if problems.is_empty() {
            Ok(CrossingRule {
                speed,
                margin,
                pedestrian_margin,
            })
        } else {
            Err(Error::Invalid {
                what: "crossing rule".into(),
                problems,
            })
        }
    }

    /// Seconds the robot needs to cross `corridor`.
    pub fn crossing_time(&self, corridor: &Corridor) -> f64 {
        corridor.length / self.speed
    }

    /// The label of a tick at `t0` for a robot at `corridor` under `light`
    /// with the agents moving along `paths` (module docs). Checks the
    /// light, then the paths in order; the first conflict is returned.
    pub fn label(
        &self,
        corridor: &Corridor,
        light: Option<LightState>,
        t0: f64,
        paths: &[AgentPath],
    ) -> Label {
        if !light_allows(light) {
            return Label::Unsafe(Conflict::Light(light.unwrap_or_default()));
        }
        let t1 = t0 + self.crossing_time(corridor);
        for path in paths {
            if let Some(c) = self.path_conflict(corridor, t0, t1, path) {
                return Label::Unsafe(c);
            }
        }
        Label::Safe
    }

    /// The first conflict of one path during `[t0, t1]`.
    fn path_conflict(
        &self,
        corridor: &Corridor,
        t0: f64,
        t1: f64,
        path: &AgentPath,
    ) -> Option<Conflict> {
        let pts = &path.points;
        let corridor_check = keeps_out_of_corridor(path.class);
        let robot_margin = if corridor_check {
            Some(self.margin)
        } else {
            self.pedestrian_margin
        };
        // A lone point is a segment of zero length.
        let pairs = pts.windows(2).map(|w| (w[0], w[1]));
        let single = (pts.len() == 1).then(|| (pts[0], pts[0]));
        for (a, b) in pairs.chain(single) {
            let (ta, tb) = (a.t.max(t0), b.t.min(t1));
            if ta > tb {
                continue;
            }
            let pa = interpolate(&a, &b, ta);
            let pb = interpolate(&a, &b, tb);
            let grow = a.grow.max(b.grow);
            let clearance = self.margin + grow;
            let la = corridor.local(pa[0], pa[1]);
            let lb = corridor.local(pb[0], pb[1]);
            if corridor_check {
                let half = corridor.width / 2.0 + clearance;
                let lo = [-clearance, -half];
                let hi = [corridor.length + clearance, half];
                if let Some(s) = segment_enters(la, lb, lo, hi) {
                    return Some(Conflict::Corridor {
                        track_id: path.track_id,
                        class: path.class,
                        t: ta + s * (tb - ta),
                    });
                }
            }
            let Some(robot_margin) = robot_margin else {
                continue;
            };
            let clearance = robot_margin + grow;
            // The robot's along-position at ta and tb; across is 0.
            let ra = self.speed * (ta - t0);
            let rb = self.speed * (tb - t0);
            let r0 = [la[0] - ra, la[1]];
            let d = [(lb[0] - rb) - r0[0], lb[1] - r0[1]];
            let dd = d[0] * d[0] + d[1] * d[1];
            let s = if dd > 0.0 {
                (-(r0[0] * d[0] + r0[1] * d[1]) / dd).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let distance = (r0[0] + s * d[0]).hypot(r0[1] + s * d[1]);
            if distance <= clearance {
                return Some(Conflict::NearRobot {
                    track_id: path.track_id,
                    class: path.class,
                    t: ta + s * (tb - ta),
                    distance,
                });
            }
        }
        None
    }
}

/// The position on the straight line from `a` to `b` at time `t`.
fn interpolate(a: &PathPoint, b: &PathPoint, t: f64) -> [f64; 2] {
    let span = b.t - a.t;
    if span <= 0.0 {
        return [a.x, a.y];
    }
    let s = (t - a.t) / span;
    [a.x + s * (b.x - a.x), a.y + s * (b.y - a.y)]
}

/// Where along the segment `p0 -> p1` (0..=1) it first touches the closed
/// box `lo..=hi`, if it does (Liang-Barsky clipping).
fn segment_enters(p0: [f64; 2], p1: [f64; 2], lo: [f64; 2], hi: [f64; 2]) -> Option<f64> {
    let (mut s0, mut s1) = (0.0f64, 1.0f64);
    for k in 0..2 {
        let d = p1[k] - p0[k];
        if d == 0.0 {
            if p0[k] < lo[k] || p0[k] > hi[k] {
                return None;
            }
            continue;
        }
        let (mut a, mut b) = ((lo[k] - p0[k]) / d, (hi[k] - p0[k]) / d);
        if a > b {
            std::mem::swap(&mut a, &mut b);
        }
        s0 = s0.max(a);
        s1 = s1.min(b);
        if s0 > s1 {
            return None;
        }
    }
    Some(s0)
}

/// The true paths of every track of `table`: its rows by time, grow 0.
pub fn true_paths(table: &TrackTable) -> Vec<AgentPath> {
    let mut by_id: HashMap<u64, AgentPath> = HashMap::new();
    for &TimedDetection { t, detection: r } in &table.rows {
        by_id
            .entry(r.track_id)
            .or_insert_with(|| AgentPath {
                track_id: r.track_id,
                class: r.class,
                points: Vec::new(),
            })
            .points
            .push(PathPoint {
                t,
                x: f64::from(r.x),
                y: f64::from(r.y),
                grow: 0.0,
            });
    }
    let mut paths: Vec<AgentPath> = by_id.into_values().collect();
    for p in &mut paths {
        p.points.sort_by(|a, b| a.t.total_cmp(&b.t));
    }
    paths.sort_by_key(|p| p.track_id);
    paths
}

/// One recorded scene of a benchmark: every agent's true path.
#[derive(Clone, Debug, PartialEq)]
pub struct Scene {
    /// Its name (`intersection_05`, or the track file).
    pub name: String,
    /// Every track's true path, by track id.
    pub paths: Vec<AgentPath>,
    /// Time of its last sample, seconds: the end of its annotation.
    pub end: f64,
}

impl Scene {
    /// A scene of `table`'s tracks, ending at its last row.
    pub fn from_table(name: impl Into<String>, table: &TrackTable) -> Scene {
        let end = table
            .rows
            .iter()
            .map(|r| r.t)
            .fold(f64::NEG_INFINITY, f64::max);
        Scene {
            name: name.into(),
            paths: true_paths(table),
            end,
        }
    }

    /// The class of track `id` (`Other` for an unknown id: fail-safe).
    pub fn class_of(&self, id: u64) -> AgentClass {
        self.paths
            .binary_search_by_key(&id, |p| p.track_id)
            .map_or(AgentClass::Other, |i| self.paths[i].class)
    }
}

/// One decision of one robot.
#[derive(Clone, Debug, PartialEq)]
pub struct Tick {
    /// Where it comes from: `intersection_05 frame 121 west`.
    pub key: String,
    /// Index of its scene in [`Benchmark::scenes`].
    pub scene: usize,
    /// The robot's corridor.
    pub corridor: Corridor,
    /// The decision time, seconds (the newest observed sample).
    pub t: f64,
    /// The light, if the crossing has one.
    pub light: Option<LightState>,
    /// The observed sample times, ascending; the last is `t`.
    pub frame_times: Vec<f64>,
    /// Every observed detection of those samples (the motion model's input).
    pub observed: Vec<TimedDetection>,
    /// The label by the rule; `None` when the future is not fully annotated.
    pub label: Option<Label>,
    /// The camera's photo of the light at this tick, if any (simulated
    /// intersections, [`crate::eval::scenarios`]).
    pub image: Option<std::path::PathBuf>,
    /// The kind of crossing (`signalised`, `zebra`, ...), when known.
    pub kind: Option<String>,
    /// When the observed detections come from a tracker whose ids are not
    /// the truth's (simulated intersections): each observed track's class
    /// as the tracker reports it, by ascending id. `None`: the observed ids
    /// are the truth's, and so are the classes.
    pub tracker_classes: Option<Vec<(u64, AgentClass)>>,
}

impl Tick {
    /// The class a method knows of observed track `id`: the tracker's,
    /// else the truth's ([`Scene::class_of`]).
    pub fn class_of(&self, scene: &Scene, id: u64) -> AgentClass {
        match &self.tracker_classes {
            Some(classes) => classes
                .binary_search_by_key(&id, |c| c.0)
                .map_or(AgentClass::Other, |i| classes[i].1),
            None => scene.class_of(id),
        }
    }

    /// Whether the true agent `id` is in the tick's observed window: one of
    /// its observed tracks; with a tracker of its own ids, whether the
    /// agent is in the scene (has a true sample) during the observed
    /// frames, seen or not.
    fn observes(&self, scene: &Scene, id: u64) -> bool {
        match &self.tracker_classes {
            None => self.observed.iter().any(|d| d.detection.track_id == id),
            Some(_) => {
                let from = self.frame_times.first().copied().unwrap_or(self.t);
                scene
                    .paths
                    .binary_search_by_key(&id, |p| p.track_id)
                    .is_ok_and(|i| {
                        let pts = &scene.paths[i].points;
                        pts.first().is_some_and(|a| a.t <= self.t)
                            && pts.last().is_some_and(|b| b.t >= from)
                    })
            }
        }
    }
}

/// How many ticks are safe, unsafe and unlabelled.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Balance {
    /// Labelled safe.
    pub safe: usize,
    /// Labelled unsafe.
    pub unsafe_: usize,
    /// Without a label (future not fully annotated).
    pub unlabelled: usize,
}

/// Ticks with their scenes, labelled by one rule.
#[derive(Clone, Debug, PartialEq)]
pub struct Benchmark {
    /// Its name: `dut test`, or the track file.
    pub name: String,
    /// The rule the labels follow.
    pub rule: CrossingRule,
    /// Seconds between observed samples (the motion model's step).
    pub dt: f64,
    /// Observed samples per tick.
    pub t_obs: usize,
    /// Whether the detections carry speed and heading (DUT: pose).
    pub profile: Profile,
    /// The scenes.
    pub scenes: Vec<Scene>,
    /// Every tick, scene by scene, in time order, robot by robot.
    pub ticks: Vec<Tick>,
}

impl Benchmark {
    /// The label balance.
    pub fn balance(&self) -> Balance {
        let mut b = Balance::default();
        for t in &self.ticks {
            match t.label {
                Some(Label::Safe) => b.safe += 1,
                Some(Label::Unsafe(_)) => b.unsafe_ += 1,
                None => b.unlabelled += 1,
            }
        }
        b
    }

    /// The labelled ticks, in order.
    pub fn labelled(&self) -> Vec<&Tick> {
        self.ticks.iter().filter(|t| t.label.is_some()).collect()
    }

    /// This benchmark with every tick in its own robot's frame (the frame
    /// of ARCP's motion stream and of the forest's features: the robot at
    /// the kerb at the origin, crossing along +x).
    ///
    /// Each tick's observed detections are moved and turned into the frame
    /// of its corridor ([`Corridor::local_detection`]: headings turn,
    /// speeds stay), its corridor becomes [`Corridor::in_own_frame`], and
    /// its scene becomes a copy of the scene with every true path in that
    /// same frame: one scene per scene and robot (`<scene> robot k`), so a
    /// method that reads the truth ([`Truth`]) sees it consistently. The
    /// labels are kept: the rule only measures distances and times, which
    /// a rigid motion leaves alone (`tests/crossing_dut.rs` relabels and
    /// compares). A benchmark already in its robots' frames comes back
    /// unchanged but for the scene names.
    pub fn in_robot_frames(&self) -> Benchmark {
        let mut robots: Vec<Corridor> = Vec::new();
        let mut scene_of: HashMap<(usize, usize), usize> = HashMap::new();
        let mut scenes: Vec<Scene> = Vec::new();
        let mut ticks = Vec::with_capacity(self.ticks.len());
        for tick in &self.ticks {
            let c = tick.corridor;
            let robot = robots.iter().position(|r| *r == c).unwrap_or_else(|| {
                robots.push(c);
                robots.len() - 1
            });
            let scene = *scene_of.entry((tick.scene, robot)).or_insert_with(|| {
                let world = &self.scenes[tick.scene];
                scenes.push(Scene {
                    name: format!("{} robot {robot}", world.name),
                    paths: world
                        .paths
                        .iter()
                        .map(|p| AgentPath {
                            points: p
                                .points
                                .iter()
                                .map(|q| {
                                    let [x, y] = c.local(q.x, q.y);
                                    PathPoint { x, y, ..*q }
                                })
                                .collect(),
                            ..p.clone()
                        })
                        .collect(),
                    end: world.end,
                });
                scenes.len() - 1
            });
            ticks.push(Tick {
                scene,
                corridor: c.in_own_frame(),
                observed: tick.observed.iter().map(|d| c.local_detection(d)).collect(),
                ..tick.clone()
            });
        }
        Benchmark {
            name: self.name.clone(),
            rule: self.rule,
            dt: self.dt,
            t_obs: self.t_obs,
            profile: self.profile,
            scenes,
            ticks,
        }
    }

    /// The labels of `ticks` (of this benchmark): the truth a method is
    /// scored against.
    pub(crate) fn label_ticks(&mut self) {
        let labels = self.rule_labels();
        for (tick, label) in self.ticks.iter_mut().zip(labels) {
            tick.label = label;
        }
    }

    /// Every tick's label by the rule, computed afresh from its scene's
    /// paths and its corridor (what [`Tick::label`] holds once the
    /// benchmark is built): `None` when the crossing would end after the
    /// scene's annotation.
    pub fn rule_labels(&self) -> Vec<Option<Label>> {
        self.ticks
            .iter()
            .map(|tick| {
                let scene = &self.scenes[tick.scene];
                let d = self.rule.crossing_time(&tick.corridor);
                (tick.t + d <= scene.end).then(|| {
                    self.rule
                        .label(&tick.corridor, tick.light, tick.t, &scene.paths)
                })
            })
            .collect()
    }
}

/// The two DUT robots, at the west kerb crossing east and at the east
/// kerb crossing west, on the crosswalk's centre line
/// ([`DUT_CROSSWALK_Y`], [`DUT_KERBS_X`]), corridors `width` wide.
pub fn dut_corridors(width: f64) -> Result<[(&'static str, Corridor); 2]> {
    let [west, east] = DUT_KERBS_X;
    let length = east - west;
    Ok([
        (
            "west",
            Corridor::new(west, DUT_CROSSWALK_Y, 0.0, length, width)?,
        ),
        (
            "east",
            Corridor::new(east, DUT_CROSSWALK_Y, std::f64::consts::PI, length, width)?,
        ),
    ])
}

/// The DUT crossing benchmark of `split` under `data_dir` (the folder
/// holding `dut/trajectories_filtered/`): the clips of that split by
/// [`dut_split`], pedestrians and cars together; per clip one sample
/// every [`DUT_STRIDE_FRAMES`] video frames from its first frame, as the
/// windows of `eval-trajectories --dataset dut` (1.998 fps, the shipped
/// DUT model's rate); a tick at every sample from the 10th
/// ([`Dataset::Dut`]'s `t_obs`), one per robot of [`dut_corridors`]. The
/// observed detections carry the DUT feature rule's speed and heading; the
/// truth is every row of the clip (23.976 fps). The clip ends at its last
/// row; there is no light.
pub fn dut_benchmark(
    data_dir: &Path,
    split: Split,
    rule: CrossingRule,
    width: f64,
) -> Result<Benchmark> {
    let dir = locate(Dataset::Dut, data_dir)?;
    let p = Dataset::Dut.protocol();
    let corridors = dut_corridors(width)?;
    let mut bench = Benchmark {
        name: format!("dut {split}"),
        rule,
        dt: p.dt,
        t_obs: p.t_obs,
        profile: Profile::Pose,
        scenes: Vec::new(),
        ticks: Vec::new(),
    };
    for (n, ped, veh) in dut_clips(&dir)? {
        if dut_split(n) != split {
            continue;
        }
        let table = read_dut(&ped, &veh)?;
        let frames = table.rows.iter().map(|r| (r.t * DUT_FPS).round() as u64);
        let (Some(f0), Some(f1)) = (frames.clone().min(), frames.max()) else {
            continue;
        };
        let grid: Vec<u64> = (f0..=f1).step_by(DUT_STRIDE_FRAMES as usize).collect();
        let samples: Vec<Vec<u64>> = grid.windows(p.t_obs).map(<[u64]>::to_vec).collect();
        let observed = dut_observed(&table, &samples)?;
        let name = format!("intersection_{n:02}");
        let scene = bench.scenes.len();
        bench.scenes.push(Scene::from_table(&name, &table));
        for (frames, seen) in samples.iter().zip(observed) {
            let last = frames[frames.len() - 1];
            for (side, corridor) in &corridors {
                bench.ticks.push(Tick {
                    key: format!("{name} frame {last} {side}"),
                    scene,
                    corridor: *corridor,
                    t: last as f64 / DUT_FPS,
                    light: None,
                    frame_times: frames.iter().map(|&f| f as f64 / DUT_FPS).collect(),
                    observed: seen.clone(),
                    label: None,
                    image: None,
                    kind: None,
                    tracker_classes: None,
                });
            }
        }
    }
    if bench.scenes.is_empty() {
        return Err(Error::invalid(
            dir.display().to_string(),
            format!("no DUT clip of the {split} split here"),
        ));
    }
    bench.label_ticks();
    Ok(bench)
}

/// The benchmark of any track table with one robot at `corridor` under
/// `light`: the table's distinct times are the samples, `dt` their most
/// common difference (rounded to the microsecond); a tick at every sample
/// from the `t_obs`-th, observing the rows of the last `t_obs` samples
/// (speed and heading as the table gives them, else derived by the window
/// builder). The truth is every row; the scene ends at the last one.
/// Fewer than `t_obs` samples (or 2) is an error.
pub fn track_benchmark(
    table: &TrackTable,
    corridor: Corridor,
    light: Option<LightState>,
    rule: CrossingRule,
    t_obs: usize,
) -> Result<Benchmark> {
    if t_obs == 0 {
        return Err(Error::invalid(
            &table.source,
            "a tick needs at least one observed sample (t_obs >= 1)",
        ));
    }
    let times = table.times();
    if times.len() < t_obs.max(2) {
        return Err(Error::invalid(
            &table.source,
            format!(
                "{} distinct times, fewer than the {} observed samples of a tick",
                times.len(),
                t_obs.max(2)
            ),
        ));
    }
    // Microseconds from the first sample: whole numbers for the step count.
    let micros = times.iter().map(|t| ((t - times[0]) * 1e6).round() as u64);
    let dt = crate::io::tracks::most_common_step(micros).unwrap_or(1) as f64 / 1e6;
    let mut by_time: Vec<Vec<TimedDetection>> = vec![Vec::new(); times.len()];
    for r in &table.rows {
        if let Ok(i) = times.binary_search_by(|t| t.total_cmp(&r.t)) {
            by_time[i].push(*r);
        }
    }
    let name = table.source.clone();
    let mut bench = Benchmark {
        name: name.clone(),
        rule,
        dt,
        t_obs,
        profile: Profile::Xy,
        scenes: vec![Scene::from_table(&name, table)],
        ticks: Vec::new(),
    };
    let file = Path::new(&name)
        .file_name()
        .map_or(name.clone(), |f| f.to_string_lossy().into_owned());
    for i in t_obs - 1..times.len() {
        let span = i + 1 - t_obs..=i;
        bench.ticks.push(Tick {
            key: format!("{file} t {}", times[i]),
            scene: 0,
            corridor,
            t: times[i],
            light,
            frame_times: times[span.clone()].to_vec(),
            observed: by_time[span].concat(),
            label: None,
            image: None,
            kind: None,
            tracker_classes: None,
        });
    }
    bench.label_ticks();
    Ok(bench)
}

/// What the crosswalk survey found ([`survey_dut_crosswalk`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CrosswalkSurvey {
    /// The cars' lane: median x of moving car rows, metres.
    pub lane_x: f64,
    /// The crosswalk's centre line: median y of crossing pedestrians'
    /// rows within 3 m of the lane, metres.
    pub crosswalk_y: f64,
    /// The kerbs: the 5th and 95th percentile x of moving car rows within
    /// 2 m of the centre line, each widened by 1 m (half a car's width).
    pub kerbs_x: [f64; 2],
    /// Median walking speed of the crossing pedestrians, m/s.
    pub crossing_speed: f64,
    /// Crossing pedestrians found.
    pub crossers: usize,
    /// Moving car rows found.
    pub car_rows: usize,
}

/// Finds the crosswalk and the kerbs from DUT tracks (one table per clip,
/// pooled): pedestrians that *cross* travel at least 6 m along x and at
/// most half that along y between their first and last row; cars *move*
/// above 0.5 m/s (their `v`). The lane is where the moving cars are, the
/// crosswalk where the crossers are while near the lane, the road as wide
/// as the cars spread on the crosswalk (5th..95th percentile, so one odd
/// turn does not widen it) plus half a car's width each side. `None`
/// without crossers or moving cars near them.
pub fn survey_dut_crosswalk(tables: &[TrackTable]) -> Option<CrosswalkSurvey> {
    let mut crossers: Vec<Vec<[f64; 2]>> = Vec::new();
    let mut speeds = Vec::new();
    let mut cars: Vec<[f64; 2]> = Vec::new();
    for table in tables {
        for path in true_paths(table) {
            let pts = &path.points;
            if path.class != AgentClass::Pedestrian {
                continue;
            }
            let (Some(a), Some(b)) = (pts.first(), pts.last()) else {
                continue;
            };
            let (dx, dy) = ((b.x - a.x).abs(), (b.y - a.y).abs());
            if dx >= 6.0 && dy <= dx / 2.0 && b.t > a.t {
                let walked: f64 = pts
                    .windows(2)
                    .map(|w| (w[1].x - w[0].x).hypot(w[1].y - w[0].y))
                    .sum();
                speeds.push(walked / (b.t - a.t));
                crossers.push(pts.iter().map(|p| [p.x, p.y]).collect());
            }
        }
        for TimedDetection { detection: r, .. } in &table.rows {
            if r.class == AgentClass::Car && r.v.is_some_and(|v| v > 0.5) {
                cars.push([f64::from(r.x), f64::from(r.y)]);
            }
        }
    }
    let lane_x = median(cars.iter().map(|c| c[0]).collect())?;
    let near: Vec<f64> = crossers
        .iter()
        .flatten()
        .filter(|p| (p[0] - lane_x).abs() <= 3.0)
        .map(|p| p[1])
        .collect();
    let crosswalk_y = median(near)?;
    let mut on: Vec<f64> = cars
        .iter()
        .filter(|c| (c[1] - crosswalk_y).abs() <= 2.0)
        .map(|c| c[0])
        .collect();
    if on.is_empty() {
        return None;
    }
    on.sort_by(f64::total_cmp);
    let pct = |q: f64| on[((on.len() - 1) as f64 * q).round() as usize];
    Some(CrosswalkSurvey {
        lane_x,
        crosswalk_y,
        kerbs_x: [pct(0.05) - 1.0, pct(0.95) + 1.0],
        crossing_speed: median(speeds)?,
        crossers: crossers.len(),
        car_rows: cars.len(),
    })
}

/// The median (mean of the middle two for an even count); `None` if empty.
fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    })
}

/// One method's call on one tick.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Call {
    /// Whether the method calls the tick safe.
    pub safe: bool,
    /// The method's P(safe), when it has one.
    pub p_safe: Option<f32>,
    /// Agents of the tick's window the method could not take in (beyond
    /// its `N_max` slots).
    pub dropped_agents: usize,
}

/// A crossing method: anything that turns a tick's observed window (and
/// light) into a [`Call`]. Future methods (ARCP, learned baselines) plug in
/// here; a method must not read a tick's label or its scene's future,
/// except [`Truth`], the plumbing check.
pub trait CrossingMethod {
    /// The method's name in tables.
    fn name(&self) -> String;

    /// One call per tick of `ticks` (all of `bench`), in order;
    /// `progress(done, total)` as it goes.
    fn calls(
        &mut self,
        bench: &Benchmark,
        ticks: &[&Tick],
        progress: &mut dyn FnMut(usize, usize),
    ) -> Result<Vec<Call>>;
}

/// A borrowed method is a method: the caller keeps it to read what it
/// counted (ARCP's refusals) after [`evaluate`].
impl<M: CrossingMethod + ?Sized> CrossingMethod for &mut M {
    fn name(&self) -> String {
        (**self).name()
    }

    fn calls(
        &mut self,
        bench: &Benchmark,
        ticks: &[&Tick],
        progress: &mut dyn FnMut(usize, usize),
    ) -> Result<Vec<Call>> {
        (**self).calls(bench, ticks, progress)
    }
}

/// The true future through the rule: the labels themselves, through the
/// same code path as any method's calls. Must score 100 %.
#[derive(Clone, Copy, Debug, Default)]
pub struct Truth;

impl CrossingMethod for Truth {
    fn name(&self) -> String {
        "truth".into()
    }

    fn calls(
        &mut self,
        bench: &Benchmark,
        ticks: &[&Tick],
        progress: &mut dyn FnMut(usize, usize),
    ) -> Result<Vec<Call>> {
        let calls = ticks
            .iter()
            .map(|t| {
                let scene = &bench.scenes[t.scene];
                let safe = bench
                    .rule
                    .label(&t.corridor, t.light, t.t, &scene.paths)
                    .is_safe();
                Call {
                    safe,
                    p_safe: Some(if safe { 1.0 } else { 0.0 }),
                    dropped_agents: 0,
                }
            })
            .collect();
        progress(ticks.len(), ticks.len());
        Ok(calls)
    }
}

/// Prediction then rule: a trajectory model predicts every observed
/// agent's means over its horizon and the rule of the benchmark judges
/// them as if they were the truth:
/// - Each agent's path starts at its last observed position (at that
///   sample's time), then its predicted means at `t + k dt`, `k = 1..=T_pred`;
///   a step with `p_valid` below [`MIN_P_VALID`] ends the path (the model
///   says the agent has left).
/// - Beyond the horizon, when the crossing lasts longer, the path goes on
///   in a straight line at the velocity of its last two points (the last
///   predicted one), to the crossing's end, with the last step's growth.
/// - With `sigma_k > 0` every predicted point's clearance grows by
///   `sigma_k * max(sigma_x, sigma_y)` of that step (the last observed
///   point by 0): the rule keeps the margin from the k-sigma ellipse's
///   outer radius instead of the mean.
/// - Agents the model did not observe (not yet in view) are unknown to it.
///
/// `P(safe)` is none: the rule is a yes/no decision.
#[derive(Clone, Copy, Debug)]
pub struct PredictThenRule<'a> {
    /// The trajectory model: `Model::Cv` (`cv-rule`) or `Model::IaTcnn`.
    pub model: Model<'a>,
    /// `k` of the k-sigma growth (0: the means alone).
    pub sigma_k: f64,
    /// Threads to run a network on.
    pub threads: usize,
}

impl CrossingMethod for PredictThenRule<'_> {
    fn name(&self) -> String {
        let base = match self.model {
            Model::Cv(_) => "cv-rule".to_owned(),
            m => m.name(),
        };
        if self.sigma_k > 0.0 {
            format!("{base}+{}s", self.sigma_k)
        } else {
            base
        }
    }

    fn calls(
        &mut self,
        bench: &Benchmark,
        ticks: &[&Tick],
        progress: &mut dyn FnMut(usize, usize),
    ) -> Result<Vec<Call>> {
        if let Model::IaTcnn(net) = self.model
            && net.config().t_obs != bench.t_obs
        {
            return Err(Error::invalid(
                net.config().variant.name(),
                format!(
                    "the model observes {} samples, the benchmark's ticks {}",
                    net.config().t_obs,
                    bench.t_obs
                ),
            ));
        }
        if !(self.sigma_k.is_finite() && self.sigma_k >= 0.0) {
            return Err(Error::invalid(
                "sigma k",
                format!("must be finite and >= 0, got {}", self.sigma_k),
            ));
        }
        let mut calls = vec![
            Call {
                safe: false,
                p_safe: None,
                dropped_agents: 0,
            };
            ticks.len()
        ];
        let sigma_k = self.sigma_k;
        let mut predictor = self
            .model
            .predictor(bench.profile, self.threads, ticks.len())?;
        predict_windows(
            predictor.as_mut(),
            ticks,
            |t| (t.observed.as_slice(), t.frame_times.as_slice()),
            |i, tick, built, pred, b| {
                let scene = &bench.scenes[tick.scene];
                let end = tick.t + bench.rule.crossing_time(&tick.corridor);
                let paths = predicted_paths(scene, tick, end, bench.dt, built, pred, b, sigma_k);
                let label = bench.rule.label(&tick.corridor, tick.light, tick.t, &paths);
                calls[i] = Call {
                    safe: label.is_safe(),
                    p_safe: None,
                    dropped_agents: built.dropped.len(),
                };
                Ok(())
            },
            progress,
        )?;
        Ok(calls)
    }
}

/// The paths of every slot of scene `b` of `pred` ([`PredictThenRule`]),
/// predicted steps `dt` apart from `t0`, extended to `end`.
#[allow(clippy::too_many_arguments)]
fn predicted_paths(
    scene: &Scene,
    tick: &Tick,
    end: f64,
    dt: f64,
    built: &Window,
    pred: &Prediction,
    b: usize,
    sigma_k: f64,
) -> Vec<AgentPath> {
    let t0 = tick.t;
    let dims = pred.mean_dims;
    let mut out = Vec::new();
    for (slot, id) in built.slots.iter().enumerate() {
        let Some(id) = *id else { continue };
        let Some(last) = (0..built.t_obs).rev().find(|&t| built.valid(slot, t)) else {
            continue;
        };
        let f = built.feature(slot, last);
        let mut points = vec![PathPoint {
            t: built.frame_times[last],
            x: f64::from(f[0]),
            y: f64::from(f[1]),
            grow: 0.0,
        }];
        let mut full = true;
        for k in 0..pred.t_pred {
            let o = (b * pred.n_max + slot) * pred.t_pred + k;
            let (x, y) = (pred.mean[o * dims], pred.mean[o * dims + 1]);
            if pred.p_valid[o] < MIN_P_VALID || !(x.is_finite() && y.is_finite()) {
                full = false;
                break;
            }
            let sigma = pred.sigma[o * dims].max(pred.sigma[o * dims + 1]);
            points.push(PathPoint {
                t: t0 + (k + 1) as f64 * dt,
                x: f64::from(x),
                y: f64::from(y),
                grow: sigma_k * f64::from(sigma),
            });
        }
        let n = points.len();
        if full && n >= 2 && points[n - 1].t < end {
            let (p, q) = (points[n - 2], points[n - 1]);
            let span = q.t - p.t;
            if span > 0.0 {
                let ahead = end - q.t;
                points.push(PathPoint {
                    t: end,
                    x: q.x + (q.x - p.x) / span * ahead,
                    y: q.y + (q.y - p.y) / span * ahead,
                    grow: q.grow,
                });
            }
        }
        out.push(AgentPath {
            track_id: id,
            class: tick.class_of(scene, id),
            points,
        });
    }
    out
}

/// The confusion counts of the *safe* class.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Confusion {
    /// Safe ticks called safe.
    pub true_safe: usize,
    /// Unsafe ticks called safe: the dangerous error.
    pub false_safe: usize,
    /// Unsafe ticks called unsafe.
    pub true_unsafe: usize,
    /// Safe ticks called unsafe: a missed chance to cross.
    pub false_unsafe: usize,
}

impl Confusion {
    /// Adds one call on a tick labelled `safe`.
    pub fn add(&mut self, label_safe: bool, called_safe: bool) {
        match (label_safe, called_safe) {
            (true, true) => self.true_safe += 1,
            (false, true) => self.false_safe += 1,
            (false, false) => self.true_unsafe += 1,
            (true, false) => self.false_unsafe += 1,
        }
    }

    /// Ticks counted.
    pub fn total(&self) -> usize {
        self.true_safe + self.false_safe + self.true_unsafe + self.false_unsafe
    }

    /// Of the ticks called safe, the share that are safe; `None` if none
    /// was called safe.
    pub fn precision(&self) -> Option<f64> {
        ratio(self.true_safe, self.true_safe + self.false_safe)
    }

    /// Of the safe ticks, the share called safe; `None` without safe ticks.
    pub fn recall(&self) -> Option<f64> {
        ratio(self.true_safe, self.true_safe + self.false_unsafe)
    }

    /// The share of ticks called right; `None` without ticks.
    pub fn accuracy(&self) -> Option<f64> {
        ratio(self.true_safe + self.true_unsafe, self.total())
    }

    /// Unsafe ticks called safe per 1,000 unsafe ticks; `None` without
    /// unsafe ticks.
    pub fn false_safe_per_1000(&self) -> Option<f64> {
        ratio(self.false_safe, self.false_safe + self.true_unsafe).map(|r| r * 1000.0)
    }
}

fn ratio(num: usize, den: usize) -> Option<f64> {
    (den > 0).then(|| num as f64 / den as f64)
}

/// One method's scores on one benchmark.
#[derive(Clone, Debug, PartialEq)]
pub struct CrossingResult {
    /// The benchmark's name.
    pub benchmark: String,
    /// The method's name.
    pub method: String,
    /// Every tick, labelled or not.
    pub ticks: usize,
    /// The label balance.
    pub balance: Balance,
    /// The calls against the labels (labelled ticks only).
    pub confusion: Confusion,
    /// Agents the method could not take in, summed over ticks.
    pub dropped_agents: usize,
    /// Every unsafe tick called safe, in tick order.
    pub false_safes: Vec<FalseSafe>,
}

/// An unsafe tick a method called safe.
#[derive(Clone, Debug, PartialEq)]
pub struct FalseSafe {
    /// The tick's key.
    pub key: String,
    /// The first conflict of its label.
    pub conflict: Conflict,
    /// Whether the agent of the conflict is in the tick's observed window
    /// (`false`: it came into view only later, beyond any predictor).
    pub observed: bool,
}

impl fmt::Display for Conflict {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Conflict::Light(l) => write!(f, "the light is {l}"),
            Conflict::Corridor { track_id, class, t } => {
                write!(f, "{class} {track_id} in the corridor at {t:.2} s")
            }
            Conflict::NearRobot {
                track_id,
                class,
                t,
                distance,
            } => write!(
                f,
                "{class} {track_id} {distance:.2} m from the robot at {t:.2} s"
            ),
        }
    }
}

impl Conflict {
    /// The track of the agent in conflict; `None` for the light.
    pub fn track_id(&self) -> Option<u64> {
        match self {
            Conflict::Light(_) => None,
            Conflict::Corridor { track_id, .. } | Conflict::NearRobot { track_id, .. } => {
                Some(*track_id)
            }
        }
    }
}

/// Scores `method` on the labelled ticks of `bench`. No labelled tick is
/// an error.
pub fn evaluate(
    bench: &Benchmark,
    method: &mut dyn CrossingMethod,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<CrossingResult> {
    evaluate_calls(bench, method, progress).map(|(r, _)| r)
}

/// [`evaluate`], also returning the calls, one per labelled tick in order
/// ([`Benchmark::labelled`]), for scores over a part of the ticks.
pub fn evaluate_calls(
    bench: &Benchmark,
    method: &mut dyn CrossingMethod,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<(CrossingResult, Vec<Call>)> {
    let ticks = bench.labelled();
    if ticks.is_empty() {
        return Err(Error::invalid(
            &bench.name,
            format!(
                "no labelled tick: every one of the {} ticks ends its crossing after the \
                 annotation does",
                bench.ticks.len()
            ),
        ));
    }
    let calls = method.calls(bench, &ticks, progress)?;
    if calls.len() != ticks.len() {
        return Err(Error::invalid(
            method.name(),
            format!("{} calls for {} ticks", calls.len(), ticks.len()),
        ));
    }
    let mut confusion = Confusion::default();
    let mut dropped = 0;
    let mut false_safes = Vec::new();
    for (tick, call) in ticks.iter().zip(&calls) {
        let Some(label) = tick.label else { continue };
        confusion.add(label.is_safe(), call.safe);
        dropped += call.dropped_agents;
        if let (Label::Unsafe(conflict), true) = (label, call.safe) {
            let scene = &bench.scenes[tick.scene];
            let observed = conflict
                .track_id()
                .is_none_or(|id| tick.observes(scene, id));
            false_safes.push(FalseSafe {
                key: tick.key.clone(),
                conflict,
                observed,
            });
        }
    }
    let result = CrossingResult {
        benchmark: bench.name.clone(),
        method: method.name(),
        ticks: bench.ticks.len(),
        balance: bench.balance(),
        confusion,
        dropped_agents: dropped,
        false_safes,
    };
    Ok((result, calls))
}

/// The confusion of `calls` (one per labelled tick of `bench`, as
/// [`evaluate_calls`] returns them) over the labelled ticks of each kind,
/// by kind name; ticks without a kind are under `""`.
pub fn confusion_by_kind(bench: &Benchmark, calls: &[Call]) -> Vec<(String, Confusion)> {
    let mut out: Vec<(String, Confusion)> = Vec::new();
    for (tick, call) in bench.labelled().iter().zip(calls) {
        let Some(label) = tick.label else { continue };
        let kind = tick.kind.clone().unwrap_or_default();
        let i = match out.iter().position(|(k, _)| *k == kind) {
            Some(i) => i,
            None => {
                out.push((kind, Confusion::default()));
                out.len() - 1
            }
        };
        out[i].1.add(label.is_safe(), call.safe);
    }
    out.sort_by(|a, b| a.0.cmp(&b.0));
    out
}

/// Chooses `k` of the k-sigma growth for `model` on `bench` (a validation
/// split, never the test split): the candidate of [`SIGMA_K_CANDIDATES`]
/// with the highest accuracy, the smaller on a tie. Returns `k` and every
/// candidate's result.
pub fn choose_sigma_k(
    bench: &Benchmark,
    model: Model<'_>,
    threads: usize,
) -> Result<(f64, Vec<(f64, CrossingResult)>)> {
    let mut results = Vec::new();
    let mut best: Option<(f64, f64)> = None;
    for k in SIGMA_K_CANDIDATES {
        let mut method = PredictThenRule {
            model,
            sigma_k: k,
            threads,
        };
        let r = evaluate(bench, &mut method, &mut |_, _| {})?;
        let acc = r.confusion.accuracy().unwrap_or(0.0);
        if best.is_none_or(|(_, a)| acc > a) {
            best = Some((k, acc));
        }
        results.push((k, r));
    }
    Ok((best.map_or(0.0, |b| b.0), results))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point(t: f64, x: f64, y: f64) -> PathPoint {
        PathPoint { t, x, y, grow: 0.0 }
    }

    fn path(id: u64, class: AgentClass, pts: &[(f64, f64, f64)]) -> AgentPath {
        AgentPath {
            track_id: id,
            class,
            points: pts.iter().map(|&(t, x, y)| point(t, x, y)).collect(),
        }
    }

    /// A 4 m road crossed along +x at 1 m/s from the origin: 4 s.
    fn setup() -> (CrossingRule, Corridor) {
        (
            CrossingRule::new(1.0, 1.0).unwrap(),
            Corridor::new(0.0, 0.0, 0.0, 4.0, 2.0).unwrap(),
        )
    }

    #[test]
    fn local_frame_turns_with_the_heading() {
        let c = Corridor::new(10.0, 5.0, std::f64::consts::FRAC_PI_2, 4.0, 2.0).unwrap();
        let [u, w] = c.local(10.0, 7.0);
        assert!((u - 2.0).abs() < 1e-12 && w.abs() < 1e-12, "{u} {w}");
        let [u, w] = c.local(9.0, 5.0);
        assert!(u.abs() < 1e-12 && (w - 1.0).abs() < 1e-12, "{u} {w}");
    }

    #[test]
    fn a_fast_car_cannot_jump_the_corridor_between_samples() {
        let (rule, c) = setup();
        // 20 m/s across x = 2, samples 1 s apart on either side.
        let car = path(1, AgentClass::Car, &[(0.5, 2.0, -10.0), (1.5, 2.0, 10.0)]);
        let label = rule.label(&c, None, 0.0, &[car]);
        match label {
            Label::Unsafe(Conflict::Corridor { t, .. }) => {
                // Enters y = -2 (half width 1 + margin 1) at 0.5 + 8/20 s.
                assert!((t - 0.9).abs() < 1e-9, "{t}");
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn segment_clipping_finds_entry_and_misses() {
        let lo = [0.0, 0.0];
        let hi = [1.0, 1.0];
        assert_eq!(segment_enters([-1.0, 0.5], [3.0, 0.5], lo, hi), Some(0.25));
        assert_eq!(segment_enters([-1.0, 2.0], [3.0, 2.0], lo, hi), None);
        assert_eq!(segment_enters([0.5, 0.5], [0.5, 0.5], lo, hi), Some(0.0));
        assert_eq!(segment_enters([1.0, 1.0], [2.0, 2.0], lo, hi), Some(0.0));
    }

    #[test]
    fn red_forbids_and_off_allows() {
        let (rule, c) = setup();
        assert_eq!(
            rule.label(&c, Some(LightState::Red), 0.0, &[]),
            Label::Unsafe(Conflict::Light(LightState::Red))
        );
        assert!(rule.label(&c, Some(LightState::Off), 0.0, &[]).is_safe());
        assert!(rule.label(&c, Some(LightState::Green), 0.0, &[]).is_safe());
        assert!(!rule.label(&c, Some(LightState::Yellow), 0.0, &[]).is_safe());
    }

    #[test]
    fn confusion_rates() {
        let mut c = Confusion::default();
        for (l, p) in [
            (true, true),
            (true, true),
            (true, false),
            (false, true),
            (false, false),
        ] {
            c.add(l, p);
        }
        assert_eq!(c.precision(), Some(2.0 / 3.0));
        assert_eq!(c.recall(), Some(2.0 / 3.0));
        assert_eq!(c.accuracy(), Some(3.0 / 5.0));
        assert_eq!(c.false_safe_per_1000(), Some(500.0));
        assert_eq!(Confusion::default().precision(), None);
    }

    #[test]
    fn bad_rule_and_corridor_are_errors() {
        assert!(CrossingRule::new(0.0, 1.0).is_err());
        assert!(CrossingRule::new(1.0, -0.1).is_err());
        assert!(CrossingRule::new(f64::NAN, 1.0).is_err());
        assert!(Corridor::new(0.0, 0.0, 0.0, 0.0, 2.0).is_err());
        let e = Corridor::new(f64::INFINITY, 0.0, 0.0, 4.0, -1.0).unwrap_err();
        assert_eq!(e.problems().len(), 2, "{e}");
    }
}
