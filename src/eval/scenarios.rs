//! The simulated crossing data sets (`docs/crossing_benchmark.md`,
//! "Simulated intersections"): a folder of episodes, each one robot at one
//! kerb of one simulated intersection, read into the crossing
//! [`Benchmark`] so that every [`CrossingMethod`] and score works on it.
//!
//! # The folder
//! ```text
//! D/dataset.json                       format, version, rates, rule, episode lists
//! D/photos/<class>/<file>.jpg          the real traffic-light photos the episodes use
//! D/<split>/<id>/episode.json          intersection, kind, duration, corridor, params
//! D/<split>/<id>/tracks.csv            what the robot's tracker saw (t = k * dt_tracks)
//! D/<split>/<id>/truth.csv             every agent's true state every dt_truth
//! D/<split>/<id>/ticks.csv             t,light,image,label,conflict: one row per decision
//! ```
//! Everything is in the robot's frame: the robot waits at (0, 0) facing +x.
//!
//! # Into a benchmark ([`ScenarioSet::benchmark`])
//! One [`Scene`] per episode, its paths the truth; one [`Tick`] per row of
//! `ticks.csv` with the episode's corridor, the true light, the photo and
//! the kind. A tick observes the tracker's last `t_obs` frames up to it
//! (`tracks.csv`, times on the `dt_tracks` grid), the window the robot's
//! [`crate::scene::tracker::TrackerWindow`] would hold. The label is the
//! engine's own: [`CrossingRule::label`] on `truth.csv` with the rule of
//! `dataset.json`; [`ScenarioSet::label_mismatches`] lists every tick where
//! it differs from the simulator's `ticks.csv`.
//!
//! Every problem is a typed [`Error`] naming the file (and line): a wrong
//! format or version, a missing file, a tick off the track grid, a photo
//! that does not exist, an unknown light or label word, a corridor that is
//! not a finite positive rectangle.

use std::collections::HashMap;
use std::fmt;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use serde_json::{Map, Value};

use crate::crossing::{
    CrossingPredictor, Decision, LightState as DecidedLight, Reason, Safety, Verdict,
    window_refusal,
};
use crate::error::{Error, Result};
use crate::eval::crossing::{
    Benchmark, Call, Corridor, CrossingMethod, CrossingRule, Label, Scene, Tick,
};
use crate::eval::data::Split;
use crate::eval::datasets::{
    ExportedWindows, MIN_SCORED, TrackIndex, WindowFileProtocol, WindowShape, window_tensors,
    write_window_file,
};
use crate::eval::trajectory::TrajectoryWindow;
use crate::io::image::{Preprocess, decode_file};
use crate::io::tracks::{TrackTable, read_csv};
use crate::kernels::ThreadPool;
use crate::nets::attenet::Attenet;
use crate::nets::config::{FeatureConfig, IaTcnnConfig};
use crate::nets::forest::{self, Forest};
use crate::nets::ncp::Ncp;
use crate::scene::Profile;
use crate::scene::window::{Window, WindowBuilder};
use crate::scene::{AgentClass, TimedDetection};

/// `format` of `dataset.json`.
pub const FORMAT: &str = "streetcross-scenarios";

/// The `version` of `dataset.json` this build reads.
pub const VERSION: u64 = 1;

/// A tick's time may differ from its grid time `k * dt_tracks` by this much
/// (seconds): the times are written with 3 decimals.
const GRID_TOLERANCE: f64 = 1e-6;

/// What kind of crossing an episode is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Kind {
    /// A pedestrian light.
    Signalised,
    /// A zebra crossing: cars yield (with a probability).
    Zebra,
    /// No marking, no light.
    Unmarked,
    /// A crossing with a middle island (inside the corridor's length).
    Island,
}

impl Kind {
    /// Every kind, in the order tables list them.
    pub const ALL: [Kind; 4] = [Kind::Signalised, Kind::Zebra, Kind::Unmarked, Kind::Island];

    /// `signalised`, `zebra`, `unmarked` or `island`.
    pub fn name(self) -> &'static str {
        match self {
            Kind::Signalised => "signalised",
            Kind::Zebra => "zebra",
            Kind::Unmarked => "unmarked",
            Kind::Island => "island",
        }
    }

    /// The kind called `name`.
    pub fn from_name(name: &str) -> Option<Kind> {
        Self::ALL.into_iter().find(|k| k.name() == name)
    }
}

impl fmt::Display for Kind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// The pedestrian signal shown at a tick.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum SimLight {
    /// Red: wait.
    Red,
    /// Yellow: the clearance interval.
    Yellow,
    /// Green: walk.
    Green,
    /// No signal at this crossing.
    None,
}

impl SimLight {
    /// Parses `red|yellow|green|none`.
    pub fn from_name(name: &str) -> Option<SimLight> {
        Some(match name {
            "red" => SimLight::Red,
            "yellow" => SimLight::Yellow,
            "green" => SimLight::Green,
            "none" => SimLight::None,
            _ => return None,
        })
    }

    /// The word of `ticks.csv`.
    pub fn name(self) -> &'static str {
        match self {
            SimLight::Red => "red",
            SimLight::Yellow => "yellow",
            SimLight::Green => "green",
            SimLight::None => "none",
        }
    }

    /// The light as the rule reads it (`None`: no light).
    pub fn state(self) -> Option<DecidedLight> {
        match self {
            SimLight::Red => Some(DecidedLight::Red),
            SimLight::Yellow => Some(DecidedLight::Yellow),
            SimLight::Green => Some(DecidedLight::Green),
            SimLight::None => None,
        }
    }

    /// The `light` code of `export-crossing`: 0 red, 1 green, 2 yellow,
    /// 3 none.
    pub fn code(self) -> u8 {
        match self {
            SimLight::Red => 0,
            SimLight::Green => 1,
            SimLight::Yellow => 2,
            SimLight::None => 3,
        }
    }
}

/// The simulator's label of a tick.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SimLabel {
    /// Safe.
    Safe,
    /// Unsafe.
    Unsafe,
    /// The future is not fully simulated.
    Unlabelled,
}

impl SimLabel {
    /// Parses `safe|unsafe|unlabelled`.
    pub fn from_name(name: &str) -> Option<SimLabel> {
        Some(match name {
            "safe" => SimLabel::Safe,
            "unsafe" => SimLabel::Unsafe,
            "unlabelled" => SimLabel::Unlabelled,
            _ => return None,
        })
    }

    /// The word of `ticks.csv`.
    pub fn name(self) -> &'static str {
        match self {
            SimLabel::Safe => "safe",
            SimLabel::Unsafe => "unsafe",
            SimLabel::Unlabelled => "unlabelled",
        }
    }

    /// The simulator's word for an engine label (`None`: unlabelled).
    pub fn of(label: Option<Label>) -> SimLabel {
        match label {
            Some(Label::Safe) => SimLabel::Safe,
            Some(Label::Unsafe(_)) => SimLabel::Unsafe,
            None => SimLabel::Unlabelled,
        }
    }
}

/// One row of `ticks.csv`.
#[derive(Clone, Debug, PartialEq)]
pub struct SimTick {
    /// Its line in `ticks.csv` (1-based).
    pub line: usize,
    /// The decision time, seconds.
    pub t: f64,
    /// Its tracker frame: `t = frame * dt_tracks`.
    pub frame: u64,
    /// The true signal.
    pub light: SimLight,
    /// The photo, relative to the data set's folder; `None` without light.
    pub image: Option<PathBuf>,
    /// The simulator's label.
    pub label: SimLabel,
    /// The simulator's reason for `unsafe` (empty otherwise).
    pub conflict: String,
}

/// One episode: `episode.json` and its three tables.
#[derive(Clone, Debug, PartialEq)]
pub struct Episode {
    /// Its id (the folder's name).
    pub id: String,
    /// Its split.
    pub split: Split,
    /// The simulated intersection it happens at.
    pub intersection: String,
    /// The crossing's kind.
    pub kind: Kind,
    /// Seconds simulated for decisions (ticks up to this time).
    pub duration: f64,
    /// Whether the crossing has a pedestrian light.
    pub signal: bool,
    /// The robot's corridor (robot frame).
    pub corridor: Corridor,
    /// The simulator's seed of this episode.
    pub seed: u64,
    /// The simulator's free-form parameters.
    pub params: Value,
    /// What the robot's tracker saw.
    pub tracks: TrackTable,
    /// Every agent's true states.
    pub truth: TrackTable,
    /// The decision ticks.
    pub ticks: Vec<SimTick>,
}

/// `dataset.json`.
#[derive(Clone, Debug, PartialEq)]
pub struct DatasetInfo {
    /// Seconds between tracker frames.
    pub dt_tracks: f64,
    /// Seconds between truth samples.
    pub dt_truth: f64,
    /// Tracker frames a robot watches before its first tick.
    pub t_obs: usize,
    /// The labelling rule.
    pub rule: CrossingRule,
    /// The corridor width the simulator used, metres.
    pub corridor_width: f64,
    /// Episode ids per split (`[train, val, test]`).
    pub episodes: [Vec<String>; 3],
    /// The command that generated the data set.
    pub command: String,
    /// The simulator's seed.
    pub seed: Value,
    /// Where each split's photos come from.
    pub photos: Value,
}

/// One split of a simulated data set, read and checked.
#[derive(Clone, Debug, PartialEq)]
pub struct ScenarioSet {
    /// The data set's folder.
    pub root: PathBuf,
    /// `dataset.json`.
    pub info: DatasetInfo,
    /// The split read.
    pub split: Split,
    /// Its episodes, in `dataset.json`'s order.
    pub episodes: Vec<Episode>,
}

/// A tick whose engine label differs from the simulator's.
#[derive(Clone, Debug, PartialEq)]
pub struct Mismatch {
    /// The tick's key (`<episode> t <t>`).
    pub key: String,
    /// The engine's label, as the simulator's word.
    pub engine: SimLabel,
    /// The engine's conflict (empty when safe or unlabelled).
    pub engine_conflict: String,
    /// The simulator's label.
    pub sim: SimLabel,
    /// The simulator's conflict text.
    pub sim_conflict: String,
}

impl fmt::Display for Mismatch {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}: engine {} ({}), simulator {} ({})",
            self.key,
            self.engine.name(),
            if self.engine_conflict.is_empty() {
                "-"
            } else {
                &self.engine_conflict
            },
            self.sim.name(),
            if self.sim_conflict.is_empty() {
                "-"
            } else {
                &self.sim_conflict
            }
        )
    }
}

fn split_index(split: Split) -> usize {
    match split {
        Split::Train => 0,
        Split::Val => 1,
        Split::Test => 2,
    }
}

fn read_json(path: &Path) -> Result<Map<String, Value>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    match serde_json::from_str::<Value>(&text) {
        Ok(Value::Object(m)) => Ok(m),
        Ok(_) => Err(Error::invalid(
            path.display().to_string(),
            "not a JSON object",
        )),
        Err(e) => Err(Error::invalid(
            path.display().to_string(),
            format!("line {}: not JSON: {e}", e.line()),
        )),
    }
}

/// Typed reads of JSON fields, every problem collected.
struct Fields<'a> {
    map: &'a Map<String, Value>,
    prefix: &'a str,
    problems: Vec<String>,
}

impl<'a> Fields<'a> {
    fn new(map: &'a Map<String, Value>, prefix: &'a str) -> Self {
        Fields {
            map,
            prefix,
            problems: Vec::new(),
        }
    }

    fn missing(&mut self, key: &str, want: &str) {
        self.problems
            .push(format!("{}{key}: expected {want}", self.prefix));
    }

    fn num(&mut self, key: &str) -> f64 {
        match self.map.get(key).and_then(Value::as_f64) {
            Some(v) if v.is_finite() => v,
            _ => {
                self.missing(key, "a finite number");
                f64::NAN
            }
        }
    }

    fn positive(&mut self, key: &str) -> f64 {
        let v = self.num(key);
        if v.is_finite() && v <= 0.0 {
            self.problems
                .push(format!("{}{key}: must be > 0, got {v}", self.prefix));
        }
        v
    }

    fn text(&mut self, key: &str) -> String {
        match self.map.get(key).and_then(Value::as_str) {
            Some(s) => s.to_owned(),
            None => {
                self.missing(key, "a string");
                String::new()
            }
        }
    }

    fn object(&mut self, key: &str) -> Map<String, Value> {
        match self.map.get(key).and_then(Value::as_object) {
            Some(m) => m.clone(),
            None => {
                self.missing(key, "an object");
                Map::new()
            }
        }
    }
}

impl ScenarioSet {
    /// Reads `dataset.json` of the data set in `root` and every episode of
    /// `split` (module docs), checking each file.
    pub fn open(root: impl AsRef<Path>, split: Split) -> Result<ScenarioSet> {
        let root = root.as_ref().to_path_buf();
        let info = read_info(&root)?;
        let ids = info.episodes[split_index(split)].clone();
        if ids.is_empty() {
            return Err(Error::invalid(
                root.join("dataset.json").display().to_string(),
                format!("the {split} split lists no episode in this copy"),
            ));
        }
        let mut episodes = Vec::with_capacity(ids.len());
        for id in &ids {
            episodes.push(read_episode(&root, &info, split, id)?);
        }
        Ok(ScenarioSet {
            root,
            info,
            split,
            episodes,
        })
    }

    /// The benchmark of this split (module docs): ticks observe the last
    /// `t_obs` tracker frames (the model's; frames before the episode's
    /// start are empty, as in a tracker that has just started); the labels
    /// are the engine's.
    pub fn benchmark(&self, t_obs: usize) -> Result<Benchmark> {
        if t_obs == 0 {
            return Err(Error::invalid(
                "scenarios",
                "a tick needs at least one observed frame (t_obs >= 1)",
            ));
        }
        let dt = self.info.dt_tracks;
        let mut bench = Benchmark {
            name: format!("scenarios {}", self.split),
            rule: self.info.rule,
            dt,
            t_obs,
            profile: Profile::Xy,
            scenes: Vec::with_capacity(self.episodes.len()),
            ticks: Vec::new(),
        };
        for (si, ep) in self.episodes.iter().enumerate() {
            let by_frame = frames_of(&ep.tracks, dt);
            bench.scenes.push(Scene::from_table(&ep.id, &ep.truth));
            for st in &ep.ticks {
                let first = st.frame as i64 - t_obs as i64 + 1;
                let frames: Vec<i64> = (first..=st.frame as i64).collect();
                let frame_times: Vec<f64> = frames.iter().map(|&k| k as f64 * dt).collect();
                let observed: Vec<TimedDetection> = frames
                    .iter()
                    .filter(|&&k| k >= 0)
                    .filter_map(|&k| by_frame.get(&(k as u64)))
                    .flatten()
                    .copied()
                    .collect();
                bench.ticks.push(Tick {
                    key: format!("{} t {:.3}", ep.id, st.t),
                    scene: si,
                    corridor: ep.corridor,
                    t: st.frame as f64 * dt,
                    light: st.light.state(),
                    frame_times,
                    tracker_classes: Some(tracker_classes(&observed)),
                    observed,
                    label: None,
                    image: st.image.as_ref().map(|p| self.root.join(p)),
                    kind: Some(ep.kind.name().to_owned()),
                });
            }
        }
        bench.label_ticks();
        Ok(bench)
    }

    /// The simulator's ticks in the order of [`Self::benchmark`]'s.
    pub fn sim_ticks(&self) -> impl Iterator<Item = (&Episode, &SimTick)> {
        self.episodes
            .iter()
            .flat_map(|e| e.ticks.iter().map(move |t| (e, t)))
    }

    /// Every tick of `bench` (made by [`Self::benchmark`]) whose engine
    /// label is not the simulator's, in tick order.
    pub fn label_mismatches(&self, bench: &Benchmark) -> Vec<Mismatch> {
        bench
            .ticks
            .iter()
            .zip(self.sim_ticks())
            .filter_map(|(tick, (_, st))| {
                let engine = SimLabel::of(tick.label);
                (engine != st.label).then(|| Mismatch {
                    key: tick.key.clone(),
                    engine,
                    engine_conflict: match tick.label {
                        Some(Label::Unsafe(c)) => c.to_string(),
                        _ => String::new(),
                    },
                    sim: st.label,
                    sim_conflict: st.conflict.clone(),
                })
            })
            .collect()
    }
}

/// Detections of each tracker frame (`round(t / dt)`), at the frame's time.
fn frames_of(tracks: &TrackTable, dt: f64) -> HashMap<u64, Vec<TimedDetection>> {
    let mut out: HashMap<u64, Vec<TimedDetection>> = HashMap::new();
    for r in &tracks.rows {
        let k = (r.t / dt).round() as u64;
        let t = k as f64 * dt;
        out.entry(k).or_default().push(TimedDetection { t, ..*r });
    }
    out
}

/// The tracker's class of each observed track, by ascending id: its
/// newest detection's.
fn tracker_classes(observed: &[TimedDetection]) -> Vec<(u64, AgentClass)> {
    let mut newest: Vec<(u64, f64, AgentClass)> = observed
        .iter()
        .map(|r| (r.detection.track_id, r.t, r.detection.class))
        .collect();
    newest.sort_by(|a, b| a.0.cmp(&b.0).then(b.1.total_cmp(&a.1)));
    newest.dedup_by_key(|n| n.0);
    newest.into_iter().map(|(id, _, c)| (id, c)).collect()
}

/// Reads and checks `dataset.json` of the data set in `root`.
pub fn read_info(root: &Path) -> Result<DatasetInfo> {
    let path = root.join("dataset.json");
    let what = path.display().to_string();
    if !root.is_dir() {
        return Err(Error::invalid(
            root.display().to_string(),
            "no such folder: a simulated data set is a folder holding dataset.json",
        ));
    }
    let map = read_json(&path)?;
    let mut f = Fields::new(&map, "");
    let format = f.text("format");
    if !format.is_empty() && format != FORMAT {
        f.problems
            .push(format!("format: expected {FORMAT:?}, got {format:?}"));
    }
    match map.get("version").and_then(Value::as_u64) {
        Some(VERSION) => {}
        Some(v) => f
            .problems
            .push(format!("version {v}: this build reads version {VERSION}")),
        None => f.missing("version", "an integer"),
    }
    let dt_tracks = f.positive("dt_tracks");
    let dt_truth = f.positive("dt_truth");
    let t_obs = match map.get("t_obs").and_then(Value::as_u64) {
        Some(n) if n >= 1 => n as usize,
        _ => {
            f.missing("t_obs", "an integer >= 1");
            0
        }
    };
    let rule_map = f.object("rule");
    let mut r = Fields::new(&rule_map, "rule.");
    let speed = r.num("speed");
    let margin = r.num("margin");
    let pedestrian_margin = match rule_map.get("pedestrian_margin") {
        Some(Value::Null) => None,
        _ => Some(r.num("pedestrian_margin")),
    };
    let corridor_width = r.positive("corridor_width");
    f.problems.append(&mut r.problems);
    let lists = f.object("episodes");
    let mut episodes: [Vec<String>; 3] = Default::default();
    for split in Split::ALL {
        match lists.get(split.name()).and_then(Value::as_array) {
            Some(a) => {
                for v in a {
                    match v.as_str() {
                        Some(s) => episodes[split_index(split)].push(s.to_owned()),
                        None => f.problems.push(format!(
                            "episodes.{split}: {v} is not an episode id (a string)"
                        )),
                    }
                }
            }
            None => f.missing(&format!("episodes.{split}"), "a list of ids ([] if absent)"),
        }
    }
    let command = f.text("command");
    let mut problems = f.problems;
    let rule = if problems.is_empty() {
        match CrossingRule::with_pedestrian_margin(speed, margin, pedestrian_margin) {
            Ok(rule) => Some(rule),
            Err(e) => {
                problems.extend(e.problems().iter().map(|p| format!("rule: {p}")));
                None
            }
        }
    } else {
        None
    };
    match rule {
        Some(rule) if problems.is_empty() => Ok(DatasetInfo {
            dt_tracks,
            dt_truth,
            t_obs,
            rule,
            corridor_width,
            episodes,
            command,
            seed: map.get("seed").cloned().unwrap_or(Value::Null),
            photos: map.get("photos").cloned().unwrap_or(Value::Null),
        }),
        _ => Err(Error::Invalid { what, problems }),
    }
}

fn read_episode(root: &Path, info: &DatasetInfo, split: Split, id: &str) -> Result<Episode> {
    let dir = root.join(split.name()).join(id);
    let path = dir.join("episode.json");
    let what = path.display().to_string();
    let map = read_json(&path)?;
    let mut f = Fields::new(&map, "");
    let got_id = f.text("id");
    if !got_id.is_empty() && got_id != id {
        f.problems.push(format!(
            "id {got_id:?} differs from its folder's name {id:?}"
        ));
    }
    let got_split = f.text("split");
    if !got_split.is_empty() && got_split != split.name() {
        f.problems.push(format!(
            "split {got_split:?}, but the episode is listed and stored under {split}"
        ));
    }
    let intersection = f.text("intersection");
    let kind_name = f.text("kind");
    let kind = Kind::from_name(&kind_name);
    if kind.is_none() && !kind_name.is_empty() {
        f.problems.push(format!(
            "kind {kind_name:?}: expected signalised, zebra, unmarked or island"
        ));
    }
    let duration = f.positive("duration");
    let signal = match map.get("signal").and_then(Value::as_bool) {
        Some(b) => b,
        None => {
            f.missing("signal", "true or false");
            false
        }
    };
    let cmap = f.object("corridor");
    let mut c = Fields::new(&cmap, "corridor.");
    let (cx, cy, heading, length, width) = (
        c.num("x"),
        c.num("y"),
        c.num("heading_deg"),
        c.num("length"),
        c.num("width"),
    );
    f.problems.append(&mut c.problems);
    let corridor = match Corridor::new(cx, cy, heading.to_radians(), length, width) {
        Ok(c) => Some(c),
        Err(e) => {
            if f.problems.iter().all(|p| !p.starts_with("corridor.")) {
                f.problems.extend(
                    e.problems()
                        .iter()
                        .map(|p| format!("corridor: {p} (a finite positive rectangle)")),
                );
            }
            None
        }
    };
    let seed = map.get("seed").and_then(Value::as_u64).unwrap_or(0);
    let params = map.get("params").cloned().unwrap_or(Value::Null);
    let problems = f.problems;
    let (Some(kind), Some(corridor), true) = (kind, corridor, problems.is_empty()) else {
        return Err(Error::Invalid { what, problems });
    };
    let tracks = read_table(&dir.join("tracks.csv"))?;
    let truth = read_table(&dir.join("truth.csv"))?;
    check_grid(&tracks, info.dt_tracks, &dir.join("tracks.csv"))?;
    let ticks = read_ticks(root, &dir.join("ticks.csv"), info)?;
    Ok(Episode {
        id: id.to_owned(),
        split,
        intersection,
        kind,
        duration,
        signal,
        corridor,
        seed,
        params,
        tracks,
        truth,
        ticks,
    })
}

fn read_table(path: &Path) -> Result<TrackTable> {
    if !path.is_file() {
        return Err(Error::invalid(
            path.display().to_string(),
            "missing: every episode holds tracks.csv, truth.csv and ticks.csv",
        ));
    }
    read_csv(path)
}

/// The grid frame of `t`, or `None` when `t` is off the `dt` grid.
fn grid_frame(t: f64, dt: f64) -> Option<u64> {
    let k = (t / dt).round();
    (k >= 0.0 && (t - k * dt).abs() <= GRID_TOLERANCE).then_some(k as u64)
}

/// Every tracker row on the `dt` grid (its line named otherwise: rows
/// keep file order, one per line after the header).
fn check_grid(tracks: &TrackTable, dt: f64, path: &Path) -> Result<()> {
    let problems: Vec<String> = tracks
        .rows
        .iter()
        .filter(|r| grid_frame(r.t, dt).is_none())
        .take(10)
        .map(|r| {
            format!(
                "t = {} s (track {}) is off the tracker grid k * {dt} s",
                r.t, r.detection.track_id
            )
        })
        .collect();
    if problems.is_empty() {
        Ok(())
    } else {
        Err(Error::Invalid {
            what: path.display().to_string(),
            problems,
        })
    }
}

fn read_ticks(root: &Path, path: &Path, info: &DatasetInfo) -> Result<Vec<SimTick>> {
    let what = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim_end_matches('\r')))
        .filter(|(_, l)| !l.trim().is_empty());
    let mut problems = Vec::new();
    match lines.next() {
        Some((_, h))
            if h.split(',')
                .map(str::trim)
                .eq(["t", "light", "image", "label", "conflict"]) => {}
        Some((n, h)) => problems.push(format!(
            "line {n}: header {h:?}, expected t,light,image,label,conflict"
        )),
        None => problems.push("empty: no header t,light,image,label,conflict".into()),
    }
    let mut ticks = Vec::new();
    let mut last: Option<u64> = None;
    for (n, line) in lines {
        let f: Vec<&str> = line.split(',').map(str::trim).collect();
        if f.len() != 5 {
            problems.push(format!("line {n}: {} fields, expected 5", f.len()));
            continue;
        }
        let before = problems.len();
        let t = f[0].parse::<f64>().ok().filter(|t| t.is_finite());
        let frame = match t {
            None => {
                problems.push(format!("line {n}: t {:?} is not a finite number", f[0]));
                None
            }
            Some(t) => match grid_frame(t, info.dt_tracks) {
                None => {
                    problems.push(format!(
                        "line {n}: t = {t} s is off the tracker grid k * {} s",
                        info.dt_tracks
                    ));
                    None
                }
                Some(k) if last.is_some_and(|l| k <= l) => {
                    problems.push(format!(
                        "line {n}: t = {t} s does not follow the tick before"
                    ));
                    None
                }
                Some(k) => Some(k),
            },
        };
        let light = SimLight::from_name(f[1]);
        if light.is_none() {
            problems.push(format!(
                "line {n}: light {:?}: expected red, yellow, green or none",
                f[1]
            ));
        }
        let label = SimLabel::from_name(f[3]);
        if label.is_none() {
            problems.push(format!(
                "line {n}: label {:?}: expected safe, unsafe or unlabelled",
                f[3]
            ));
        }
        let image = (!f[2].is_empty()).then(|| PathBuf::from(f[2]));
        match (&image, light) {
            (Some(p), _) if !root.join(p).is_file() => problems.push(format!(
                "line {n}: image {} does not exist under {}",
                p.display(),
                root.display()
            )),
            (Some(_), Some(SimLight::None)) => {
                problems.push(format!("line {n}: an image where the light is none"))
            }
            (None, Some(l)) if l != SimLight::None => {
                problems.push(format!("line {n}: light {} without an image", l.name()))
            }
            _ => {}
        }
        if problems.len() > before {
            if problems.len() >= 20 {
                break;
            }
            continue;
        }
        let (Some(t), Some(frame), Some(light), Some(label)) = (t, frame, light, label) else {
            continue;
        };
        last = Some(frame);
        ticks.push(SimTick {
            line: n,
            t,
            frame,
            light,
            image,
            label,
            conflict: f[4].to_owned(),
        });
    }
    if problems.is_empty() {
        Ok(ticks)
    } else {
        Err(Error::Invalid { what, problems })
    }
}

/// The light as AtteNet reads it from a tick's photo, each photo read once
/// (a phase shows one photo; [`LightProbs`] caches it). No photo: no light.
pub struct LightReader<'a> {
    probs: LightProbs<'a>,
}

impl<'a> LightReader<'a> {
    /// A reader running `net` on `threads` threads.
    pub fn new(net: &'a Attenet, threads: usize) -> Result<Self> {
        Ok(LightReader {
            probs: LightProbs::new(net, threads)?,
        })
    }

    /// The state the network rates most probable on the photo at `path`
    /// (ties to the lower class, as [`crate::nets::attenet::LightState::best`]).
    pub fn read(&mut self, path: &Path) -> Result<DecidedLight> {
        let net = self.probs.net;
        let row = self.probs.probs(path)?;
        let best = (0..row.len()).fold(0, |best, i| if row[i] > row[best] { i } else { best });
        Ok(DecidedLight::from_class(best, &net.config().classes[best]))
    }
}

/// `CV+TLR` (`docs/contract.md#baselines`) and its IA-TCNN twin: the light as AtteNet reads the
/// tick's photo (none without one: unsignalised), then `inner` (a
/// prediction-then-rule method) on the tick with that light in place of
/// the true one.
pub struct PerceivedLight<'a, M> {
    /// The method that judges the ticks once their light is read.
    pub inner: M,
    /// The light reader.
    pub reader: LightReader<'a>,
}

impl<M: CrossingMethod> CrossingMethod for PerceivedLight<'_, M> {
    fn name(&self) -> String {
        format!("{}+tlr", self.inner.name())
    }

    fn calls(
        &mut self,
        bench: &Benchmark,
        ticks: &[&Tick],
        progress: &mut dyn FnMut(usize, usize),
    ) -> Result<Vec<Call>> {
        let mut seen: Vec<Tick> = Vec::with_capacity(ticks.len());
        for t in ticks {
            let mut t = (*t).clone();
            t.light = match &t.image {
                Some(p) => Some(self.reader.read(p)?),
                None => None,
            };
            seen.push(t);
        }
        let refs: Vec<&Tick> = seen.iter().collect();
        self.inner.calls(bench, &refs, progress)
    }
}

/// The short name of a fail-safe refusal (every Don't cross that is not a
/// probability below the threshold), for counts.
pub fn refusal_kind(reason: &Reason) -> &'static str {
    match reason {
        Reason::BelowThreshold { .. } => "below threshold",
        Reason::MissingImage => "missing image",
        Reason::EmptyWindow => "empty window",
        Reason::StaleWindow { .. } => "stale window",
        Reason::NonFiniteOutput => "non-finite output",
        Reason::Error(_) => "engine error",
        Reason::Panicked => "panicked",
        Reason::TooManyAgents { .. } => "too many agents",
        Reason::FrameSpacing { .. } => "frame spacing",
        Reason::ImplausiblePosition { .. } => "implausible position",
        Reason::ImplausibleSpeed { .. } => "implausible speed",
        Reason::ImageTooSmall { .. } => "image too small",
        Reason::UntrainedModel { .. } => "untrained model",
        Reason::DeadlineMissed { .. } => "deadline missed",
    }
}

/// ARCP (any of its variants) as the robot runs it: each tick through
/// [`CrossingPredictor::decide`] with the tick's photo decoded and the
/// window of its observed frames; Cross is a safe call with `P(safe)` =
/// P(cross). A fail-safe Don't cross is an unsafe call; its reason is
/// counted in [`Self::refusals`].
pub struct ArcpDecision {
    /// The predictor (with its motion-only fallback, if any).
    pub predictor: CrossingPredictor,
    /// Fail-safe refusals by [`refusal_kind`], with the first message of
    /// each kind.
    pub refusals: Vec<(&'static str, usize, String)>,
}

impl ArcpDecision {
    /// Wraps a predictor.
    pub fn new(predictor: CrossingPredictor) -> Self {
        ArcpDecision {
            predictor,
            refusals: Vec::new(),
        }
    }

    fn count(&mut self, reason: &Reason) {
        count_refusal(&mut self.refusals, reason);
    }
}

/// Counts a fail-safe refusal by [`refusal_kind`], keeping the first
/// message of each kind.
fn count_refusal(refusals: &mut Vec<(&'static str, usize, String)>, reason: &Reason) {
    let kind = refusal_kind(reason);
    match refusals.iter_mut().find(|r| r.0 == kind) {
        Some(r) => r.1 += 1,
        None => refusals.push((kind, 1, reason.to_string())),
    }
}

/// The first of `trained_on` texts that says its weights are untrained
/// ([`crate::crossing::untrained`]), as the refusal ARCP gives.
fn untrained_refusal(texts: &[&str], safety: &Safety) -> Option<Reason> {
    if safety.allow_untrained {
        return None;
    }
    texts
        .iter()
        .find(|t| crate::crossing::untrained(t))
        .map(|t| Reason::UntrainedModel {
            trained_on: Arc::from(*t),
        })
}

/// A refused tick: Don't cross without a probability.
fn refused(window: &Window) -> Call {
    Call {
        safe: false,
        p_safe: None,
        dropped_agents: window.dropped.len(),
    }
}

/// A tick the model decided: Cross iff `p_cross >= threshold`.
fn decided(window: &Window, p_cross: f32, threshold: f32) -> Call {
    Call {
        safe: p_cross >= threshold,
        p_safe: Some(p_cross),
        dropped_agents: window.dropped.len(),
    }
}

/// NCP(TLR+MP) ([`Ncp`]) on the benchmark: each tick's window and mask
/// (the NCP's IA-TCNN layout) and its photo through the AtteNet
/// preprocessing (no image without a photo) through [`Ncp::forward`]; Cross
/// iff P(cross) >= the file's threshold. Windows ARCP would refuse
/// ([`window_refusal`]), a photo too small, an untrained model (unless
/// [`Safety::allow_untrained`]) and a non-finite output are refused (an
/// unsafe call without a probability) and counted in [`Self::refusals`].
pub struct NcpDecision<'a> {
    /// The network.
    pub net: &'a Ncp,
    /// Its threads.
    pub pool: ThreadPool,
    /// The fail-safe bounds (ARCP's defaults).
    pub safety: Safety,
    /// Fail-safe refusals by [`refusal_kind`], with the first message of
    /// each kind.
    pub refusals: Vec<(&'static str, usize, String)>,
}

impl<'a> NcpDecision<'a> {
    /// `net` on `threads` threads with the default [`Safety`].
    pub fn new(net: &'a Ncp, threads: usize) -> Result<Self> {
        Ok(NcpDecision {
            net,
            pool: ThreadPool::new(threads)?,
            safety: Safety::default(),
            refusals: Vec::new(),
        })
    }
}

impl CrossingMethod for NcpDecision<'_> {
    fn name(&self) -> String {
        "ncp(tlr+mp)".into()
    }

    fn calls(
        &mut self,
        bench: &Benchmark,
        ticks: &[&Tick],
        progress: &mut dyn FnMut(usize, usize),
    ) -> Result<Vec<Call>> {
        let c = self.net.config();
        check_motion_model("ncp", &c.tcnn, bench)?;
        let builder = window_builder(&c.tcnn)?;
        let frame_interval = c.tcnn.frame_interval.map(f64::from);
        let pre = c.attenet.preprocess();
        let untrained = untrained_refusal(
            &[&c.trained_on, &c.tcnn.trained_on, &c.attenet.trained_on],
            &self.safety,
        );
        let mut image = vec![0.0; pre.size * pre.size * 3];
        let mut scratch = Vec::new();
        let mut ws = self.net.workspace(1);
        let mut window = Window::default();
        let mut calls = Vec::with_capacity(ticks.len());
        for (i, tick) in ticks.iter().enumerate() {
            builder.build_into(&tick.observed, &tick.frame_times, &mut window)?;
            let photo = match &tick.image {
                Some(p) => Some(decode_file(p)?),
                None => None,
            };
            let refusal = untrained
                .clone()
                .or_else(|| window_refusal(&window, tick.t, frame_interval, &self.safety))
                .or_else(|| {
                    let img = photo.as_ref()?;
                    (img.width.min(img.height) < self.safety.min_image_side).then_some(
                        Reason::ImageTooSmall {
                            width: img.width,
                            height: img.height,
                            min_side: self.safety.min_image_side,
                        },
                    )
                });
            let call = match refusal {
                Some(reason) => {
                    count_refusal(&mut self.refusals, &reason);
                    refused(&window)
                }
                None => {
                    if let Some(img) = &photo {
                        pre.apply(img, &mut image, &mut scratch)?;
                    }
                    let input = photo.as_ref().map(|_| image.as_slice());
                    let out =
                        self.net
                            .forward(&self.pool, &window.data, &window.mask, input, &mut ws)?;
                    let p = out.p_cross[0];
                    if p.is_finite() {
                        decided(&window, p, c.threshold)
                    } else {
                        count_refusal(&mut self.refusals, &Reason::NonFiniteOutput);
                        refused(&window)
                    }
                }
            };
            calls.push(call);
            if (i + 1) % 64 == 0 || i + 1 == ticks.len() {
                progress(i + 1, ticks.len());
            }
        }
        Ok(calls)
    }
}

/// AtteNet's probabilities of a photo, each photo read once.
pub struct LightProbs<'a> {
    net: &'a Attenet,
    preprocess: Preprocess,
    pool: ThreadPool,
    input: Vec<f32>,
    scratch: Vec<f32>,
    seen: HashMap<PathBuf, Vec<f32>>,
}

impl<'a> LightProbs<'a> {
    /// A reader running `net` on `threads` threads.
    pub fn new(net: &'a Attenet, threads: usize) -> Result<Self> {
        let preprocess = net.config().preprocess();
        let s = preprocess.size;
        Ok(LightProbs {
            net,
            preprocess,
            pool: ThreadPool::new(threads)?,
            input: vec![0.0; s * s * 3],
            scratch: Vec::new(),
            seen: HashMap::new(),
        })
    }

    /// The light classes L of the probabilities.
    pub fn classes(&self) -> usize {
        self.net.config().classes.len()
    }

    /// The network's softmax over its classes on the photo at `path`.
    pub fn probs(&mut self, path: &Path) -> Result<&[f32]> {
        if !self.seen.contains_key(path) {
            let img = decode_file(path)?;
            self.preprocess
                .apply(&img, &mut self.input, &mut self.scratch)?;
            let mut ws = self.net.workspace(1);
            let out = self.net.forward(&self.pool, &self.input, &mut ws)?;
            self.seen.insert(path.to_path_buf(), out.probs.clone());
        }
        Ok(self.seen.get(path).map_or(&[][..], Vec::as_slice))
    }
}

/// The Random Forest ([`Forest`]) on the benchmark: each tick's features as
/// `export-crossing` computes them ([`tick_forest_features`]: the window in
/// the layout of `layout`, the tracker's classes, AtteNet's probabilities
/// of the photo, none without one, and the tick's own corridor in place of
/// the file's default); Cross iff P(cross) >= the file's threshold. Refused
/// and counted as [`NcpDecision`] does (no image checks: the forest reads
/// only probabilities). The ticks must be in their robots' frames
/// ([`Benchmark::in_robot_frames`]; a corridor not along +x is an error).
pub struct ForestDecision<'a> {
    /// The forest.
    pub forest: &'a Forest,
    /// The motion model whose window layout (slots, frames, profile) and
    /// frame interval the features were exported with.
    pub layout: IaTcnnConfig,
    /// The light model's probabilities; `None` for a forest without light
    /// classes (DUT's unsignalised crosswalk).
    pub lights: Option<LightProbs<'a>>,
    /// The fail-safe bounds (ARCP's defaults).
    pub safety: Safety,
    /// Fail-safe refusals by [`refusal_kind`], with the first message of
    /// each kind.
    pub refusals: Vec<(&'static str, usize, String)>,
}

impl<'a> ForestDecision<'a> {
    /// `forest` on windows of `layout`, light probabilities from `lights`,
    /// the default [`Safety`].
    pub fn new(forest: &'a Forest, layout: IaTcnnConfig, lights: Option<LightProbs<'a>>) -> Self {
        ForestDecision {
            forest,
            layout,
            lights,
            safety: Safety::default(),
            refusals: Vec::new(),
        }
    }
}

impl CrossingMethod for ForestDecision<'_> {
    fn name(&self) -> String {
        "forest".into()
    }

    fn calls(
        &mut self,
        bench: &Benchmark,
        ticks: &[&Tick],
        progress: &mut dyn FnMut(usize, usize),
    ) -> Result<Vec<Call>> {
        let features = *self.forest.features();
        let light_classes = self.lights.as_ref().map_or(0, LightProbs::classes);
        if features.light_classes != light_classes {
            return Err(Error::invalid(
                "forest",
                format!(
                    "the forest reads {} light probabilities, the light model gives {}",
                    features.light_classes, light_classes
                ),
            ));
        }
        check_motion_model("forest (its feature window)", &self.layout, bench)?;
        let builder = window_builder(&self.layout)?;
        let frame_interval = self.layout.frame_interval.map(f64::from);
        let untrained = untrained_refusal(&[&self.forest.config().trained_on], &self.safety);
        let threshold = self.forest.config().threshold;
        let mut row = vec![0.0; forest::feature_count(&features)];
        let mut window = Window::default();
        let mut calls = Vec::with_capacity(ticks.len());
        for (i, tick) in ticks.iter().enumerate() {
            builder.build_into(&tick.observed, &tick.frame_times, &mut window)?;
            let refusal = untrained
                .clone()
                .or_else(|| window_refusal(&window, tick.t, frame_interval, &self.safety));
            let call = match refusal {
                Some(reason) => {
                    count_refusal(&mut self.refusals, &reason);
                    refused(&window)
                }
                None => {
                    let probs = match (&tick.image, self.lights.as_mut()) {
                        (Some(p), Some(lights)) => Some(lights.probs(p)?),
                        (Some(p), None) => {
                            return Err(Error::invalid(
                                "forest",
                                format!(
                                    "tick {} has a photo ({}), the forest reads no light",
                                    tick.key,
                                    p.display()
                                ),
                            ));
                        }
                        (None, _) => None,
                    };
                    tick_forest_features(
                        &bench.scenes[tick.scene],
                        tick,
                        &window,
                        probs,
                        &features,
                        &mut row,
                    )?;
                    let p = self.forest.predict(&row)?;
                    if p.is_finite() {
                        decided(&window, p, threshold)
                    } else {
                        count_refusal(&mut self.refusals, &Reason::NonFiniteOutput);
                        refused(&window)
                    }
                }
            };
            calls.push(call);
            if (i + 1) % 64 == 0 || i + 1 == ticks.len() {
                progress(i + 1, ticks.len());
            }
        }
        Ok(calls)
    }
}

/// The window builder of an IA-TCNN config (slots, frames, profile).
pub fn window_builder(c: &IaTcnnConfig) -> Result<WindowBuilder> {
    WindowBuilder::new(c.n_max, c.t_obs, c.profile)
}

/// Relative difference between a model's `frame_interval` and a
/// benchmark's `dt` that still counts as the same rate (DUT's 0.5005 s is
/// written to four decimals in places).
const FRAME_INTERVAL_TOLERANCE: f64 = 0.01;

/// Whether the motion model `c` (of the method `what`) reads the
/// benchmark's ticks as it was trained to: the same observed frames, the
/// same frame interval (when the model records one) and a profile that
/// fits the detections. Ticks with measured speed and heading (DUT's) need
/// a `pose` model: an `xy` one would drop them. A `pose` model may read
/// ticks of positions alone (the simulator's): the window builder derives
/// speed and heading from the positions, as on a robot whose tracker
/// reports none. A clear error naming every difference otherwise.
pub fn check_motion_model(what: &str, c: &IaTcnnConfig, bench: &Benchmark) -> Result<()> {
    let mut problems = Vec::new();
    if c.t_obs != bench.t_obs {
        problems.push(format!(
            "the model observes {} frames, the benchmark's ticks {}",
            c.t_obs, bench.t_obs
        ));
    }
    if let Some(interval) = c.frame_interval.map(f64::from)
        && (interval - bench.dt).abs() > FRAME_INTERVAL_TOLERANCE * bench.dt
    {
        problems.push(format!(
            "the model's frames are {interval:.4} s apart, the benchmark's {:.4} s",
            bench.dt
        ));
    }
    if bench.profile == Profile::Pose && c.profile != Profile::Pose {
        problems.push(format!(
            "the model reads the {} profile, the benchmark's detections are pose (they carry \
             measured speed and heading)",
            c.profile.name()
        ));
    }
    if problems.is_empty() {
        Ok(())
    } else {
        Err(Error::Invalid {
            what: format!("{what} on {}", bench.name),
            problems,
        })
    }
}

impl CrossingMethod for ArcpDecision {
    fn name(&self) -> String {
        let m = &self.predictor.model().config().modalities;
        format!("arcp({})", modalities_name(m))
    }

    fn calls(
        &mut self,
        bench: &Benchmark,
        ticks: &[&Tick],
        progress: &mut dyn FnMut(usize, usize),
    ) -> Result<Vec<Call>> {
        // ARCP(TLR) has no motion stream: its window carries only the
        // frame times, which the staleness check reads.
        let tcnn = self.predictor.model().tcnn().map(|t| t.config().clone());
        if let Some(c) = &tcnn {
            check_motion_model("arcp", c, bench)?;
        }
        let builder = tcnn.as_ref().map(window_builder).transpose()?;
        let mut window = Window::default();
        let mut decision = Decision::default();
        let mut calls = Vec::with_capacity(ticks.len());
        for (i, tick) in ticks.iter().enumerate() {
            match &builder {
                Some(b) => b.build_into(&tick.observed, &tick.frame_times, &mut window)?,
                None => window.frame_times.clone_from(&tick.frame_times),
            }
            let image = match &tick.image {
                Some(p) => Some(decode_file(p)?),
                None => None,
            };
            self.predictor
                .decide_into(image.as_ref(), None, &window, tick.t, &mut decision);
            let call = match &decision.verdict {
                Verdict::Cross { p_cross, .. } => Call {
                    safe: true,
                    p_safe: Some(*p_cross),
                    dropped_agents: window.dropped.len(),
                },
                Verdict::DontCross { reason } => {
                    let p_safe = decision.verdict.p_cross();
                    if p_safe.is_none() {
                        let reason = reason.clone();
                        self.count(&reason);
                    }
                    Call {
                        safe: false,
                        p_safe,
                        dropped_agents: window.dropped.len(),
                    }
                }
            };
            calls.push(call);
            if (i + 1) % 64 == 0 || i + 1 == ticks.len() {
                progress(i + 1, ticks.len());
            }
        }
        Ok(calls)
    }
}

fn modalities_name(m: &crate::nets::config::Modalities) -> &'static str {
    match (m.image, m.motion) {
        (true, true) => "tlr+mp",
        (true, false) => "tlr",
        (false, true) => "mp",
        (false, false) => "none",
    }
}

/// A corridor as the robot-frame rectangle the forest's features read:
/// along `[x, x + length]`, across `y -+ width / 2`. Only a corridor
/// heading along +x (every simulated episode's: the robot at the origin
/// facing +x) is such a rectangle; another heading is an error.
pub fn feature_corridor(c: &Corridor) -> Result<crate::scene::Corridor> {
    if c.heading != 0.0 {
        return Err(Error::invalid(
            "forest features",
            format!(
                "the corridor heads {} rad, the features read a corridor along +x (the robot's \
                 frame)",
                c.heading
            ),
        ));
    }
    let half = c.width / 2.0;
    Ok(crate::scene::Corridor {
        x_min: c.x as f32,
        x_max: (c.x + c.length) as f32,
        y_min: (c.y - half) as f32,
        y_max: (c.y + half) as f32,
    })
}

/// The forest's features of `tick` of `scene` into `out`
/// ([`forest::tick_features_into`]): `window` built from the tick's
/// observation, each slot's class as the tick knows it
/// ([`Tick::class_of`]; empty slots `Other`), `light_probs` AtteNet's of the
/// tick's photo (`None` without one), and `base` with the tick's own
/// corridor ([`feature_corridor`]; episodes differ in road length).
pub fn tick_forest_features(
    scene: &Scene,
    tick: &Tick,
    window: &Window,
    light_probs: Option<&[f32]>,
    base: &FeatureConfig,
    out: &mut [f32],
) -> Result<()> {
    let config = base.with_corridor(feature_corridor(&tick.corridor)?);
    let classes: Vec<AgentClass> = window
        .slots
        .iter()
        .map(|slot| slot.map_or(AgentClass::Other, |id| tick.class_of(scene, id)))
        .collect();
    forest::tick_features_into(window, &classes, light_probs, &config, out)
}

/// The `light` codes of [`CrossingExport`], by code.
pub const LIGHT_CODES: [&str; 4] = ["red", "green", "yellow", "none"];

/// The training tensors of every labelled tick of a benchmark, simulated
/// or DUT's (`streetcross export-crossing`), row-major f32, B ticks.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CrossingExport {
    /// Ticks B.
    pub ticks: usize,
    /// Agent slots N_max.
    pub n_max: usize,
    /// Observed frames T_obs.
    pub t_obs: usize,
    /// Features F.
    pub features: usize,
    /// Side S of the image input (0 without an image stream).
    pub size: usize,
    /// `[B, N_max, T_obs, F]`: the window IA-TCNN receives inside
    /// [`CrossingPredictor::decide`], before its own normalisation.
    pub window: Vec<f32>,
    /// `[B, N_max, T_obs]`, 1 where the slot's agent was tracked.
    pub mask: Vec<f32>,
    /// `[B, S, S, 3]`: the tick's photo through the AtteNet preprocessing;
    /// zeros without a photo.
    pub image: Vec<f32>,
    /// `[B]`: 1 with a photo.
    pub has_image: Vec<f32>,
    /// `[B]`: 1 safe, 0 unsafe (the engine's label).
    pub label: Vec<f32>,
    /// `[B]`: the true light, an index into [`LIGHT_CODES`].
    pub light: Vec<f32>,
    /// `[B]`: an index into [`Kind::ALL`], -1 for a tick of no simulated
    /// kind (DUT).
    pub kind: Vec<f32>,
    /// `[B]`: the tick's time, seconds.
    pub t: Vec<f32>,
    /// `[B]`: the tick's scene, an index into [`Benchmark::scenes`] (the
    /// split's episodes; DUT's clips and robots).
    pub episode: Vec<f32>,
    /// `[B]`: agents of the tick beyond `N_max` (not in the window).
    pub slots_dropped: Vec<f32>,
    /// Light classes L of `light_probs`.
    pub light_classes: usize,
    /// `[B, L]`: AtteNet's probabilities of the tick's photo; zeros
    /// without a photo (or without a light model).
    pub light_probs: Vec<f32>,
    /// Values per tick of `features`, [`forest::feature_count`].
    pub feature_count: usize,
    /// `[B, feature_count]`: the forest's features of the tick
    /// ([`tick_forest_features`]).
    pub forest_features: Vec<f32>,
}

/// The tensors of every labelled tick of `bench` (a simulated split from
/// [`ScenarioSet::benchmark`], or DUT's
/// [`crate::eval::crossing::dut_benchmark`] moved into its robots' frames
/// by [`Benchmark::in_robot_frames`]: the features read a corridor along
/// +x) for a model whose motion stream is `tcnn`
/// ([`check_motion_model`]).
/// `lights` is the light model whose preprocessing the `image` tensor
/// follows and whose probabilities of each photo `light_probs` and the
/// forest features hold (`None`: no image content, `size` 0, no light
/// probabilities). `features` is the forest's feature config; each tick's
/// features use the tick's own corridor in its place
/// ([`tick_forest_features`]), and its `light_classes` must be the light
/// model's class count.
pub fn export_crossing(
    bench: &Benchmark,
    tcnn: &IaTcnnConfig,
    lights: Option<(&Attenet, &ThreadPool)>,
    features: &FeatureConfig,
) -> Result<CrossingExport> {
    let preprocess = lights.map(|(net, _)| net.config().preprocess());
    let preprocess = preprocess.as_ref();
    if let Some((net, _)) = lights
        && net.config().classes.len() != features.light_classes
    {
        return Err(Error::invalid(
            "export-crossing",
            format!(
                "the feature config holds {} light classes, the light model has {}",
                features.light_classes,
                net.config().classes.len()
            ),
        ));
    }
    check_motion_model("export-crossing (the motion model)", tcnn, bench)?;
    let builder = window_builder(tcnn)?;
    let size = preprocess.map_or(0, |p| p.size);
    let pixels = size * size * 3;
    let ticks = bench.labelled();
    let b = ticks.len();
    let mut e = CrossingExport {
        ticks: b,
        n_max: tcnn.n_max,
        t_obs: tcnn.t_obs,
        features: builder.features(),
        size,
        image: vec![0.0; b * pixels],
        light_classes: features.light_classes,
        feature_count: forest::feature_count(features),
        ..CrossingExport::default()
    };
    let mut window = Window::default();
    let mut scratch = Vec::new();
    // Each photo is preprocessed and read once: a phase shows one photo.
    let mut photos: HashMap<&Path, (Vec<f32>, Vec<f32>)> = HashMap::new();
    let mut light_ws = lights.map(|(net, _)| net.workspace(1));
    let mut row = vec![0.0; e.feature_count];
    for (i, tick) in ticks.iter().enumerate() {
        builder.build_into(&tick.observed, &tick.frame_times, &mut window)?;
        e.window.extend_from_slice(&window.data);
        e.mask.extend_from_slice(&window.mask);
        e.slots_dropped.push(window.dropped.len() as f32);
        let photo = match (&tick.image, preprocess, lights, light_ws.as_mut()) {
            (Some(path), Some(pre), Some((net, pool)), Some(ws)) => {
                if !photos.contains_key(path.as_path()) {
                    let mut out = vec![0.0; pixels];
                    pre.apply(&decode_file(path)?, &mut out, &mut scratch)?;
                    let probs = net.forward(pool, &out, ws)?.probs.clone();
                    photos.insert(path.as_path(), (out, probs));
                }
                photos.get(path.as_path())
            }
            _ => None,
        };
        match photo {
            Some((p, probs)) => {
                e.image[i * pixels..(i + 1) * pixels].copy_from_slice(p);
                e.light_probs.extend_from_slice(probs);
            }
            None => e
                .light_probs
                .extend(std::iter::repeat_n(0.0, e.light_classes)),
        }
        let probs = photo.map(|(_, probs)| probs.as_slice());
        tick_forest_features(
            &bench.scenes[tick.scene],
            tick,
            &window,
            probs,
            features,
            &mut row,
        )?;
        e.forest_features.extend_from_slice(&row);
        e.has_image
            .push(if tick.image.is_some() { 1.0 } else { 0.0 });
        e.label.push(if tick.label.is_some_and(|l| l.is_safe()) {
            1.0
        } else {
            0.0
        });
        let light = match tick.light {
            Some(DecidedLight::Red) => SimLight::Red,
            Some(DecidedLight::Green) => SimLight::Green,
            Some(DecidedLight::Yellow) => SimLight::Yellow,
            _ => SimLight::None,
        };
        e.light.push(f32::from(light.code()));
        // -1: a crossing of no simulated kind (DUT's real crosswalk).
        let kind = tick
            .kind
            .as_deref()
            .and_then(Kind::from_name)
            .and_then(|k| Kind::ALL.iter().position(|&x| x == k))
            .map_or(-1.0, |i| i as f32);
        e.kind.push(kind);
        e.t.push(tick.t as f32);
        e.episode.push(tick.scene as f32);
    }
    Ok(e)
}

/// The bytes of a safetensors file of `e` with `metadata` (keys sorted, so
/// the same inputs give the same bytes). Tensors: `window`, `mask`,
/// `image`, `has_image`, `label`, `light`, `kind`, `t`, `episode`,
/// `slots_dropped`, `light_probs`, `features`. No tick is an error.
pub fn crossing_export_bytes(
    e: &CrossingExport,
    metadata: &std::collections::BTreeMap<String, String>,
) -> Result<Vec<u8>> {
    if e.ticks == 0 {
        return Err(Error::invalid(
            "export-crossing",
            "no labelled tick to export",
        ));
    }
    let (b, n, t, f, s) = (e.ticks, e.n_max, e.t_obs, e.features, e.size);
    let (window_shape, mask_shape, image_shape, per_tick) =
        ([b, n, t, f], [b, n, t], [b, s, s, 3], [b]);
    let (light_shape, features_shape) = ([b, e.light_classes], [b, e.feature_count]);
    let tensors: Vec<(&str, &[usize], &[f32])> = vec![
        ("window", &window_shape, &e.window),
        ("mask", &mask_shape, &e.mask),
        ("image", &image_shape, &e.image),
        ("has_image", &per_tick, &e.has_image),
        ("label", &per_tick, &e.label),
        ("light", &per_tick, &e.light),
        ("kind", &per_tick, &e.kind),
        ("t", &per_tick, &e.t),
        ("episode", &per_tick, &e.episode),
        ("slots_dropped", &per_tick, &e.slots_dropped),
        ("light_probs", &light_shape, &e.light_probs),
        ("features", &features_shape, &e.forest_features),
    ];
    let meta: HashMap<String, String> = metadata.clone().into_iter().collect();
    let bytes = crate::io::tensor_file::tensors_to_bytes(&tensors, Some(&meta))?;
    sorted_header(bytes)
}

/// A safetensors file's bytes with its JSON header's keys in sorted order
/// (the writer follows a hash map's order): same length, same data.
fn sorted_header(mut bytes: Vec<u8>) -> Result<Vec<u8>> {
    let bad = || {
        Error::invalid(
            "export-crossing",
            "the safetensors writer gave a bad header",
        )
    };
    let n = u64::from_le_bytes(
        bytes
            .get(..8)
            .ok_or_else(bad)?
            .try_into()
            .map_err(|_| bad())?,
    ) as usize;
    let header = bytes.get(8..8 + n).ok_or_else(bad)?;
    // serde_json's map is a BTreeMap in this build: keys come out sorted.
    let value: Value = serde_json::from_slice(header).map_err(|_| bad())?;
    let mut text = serde_json::to_vec(&value).map_err(|_| bad())?;
    if text.len() > n {
        return Err(bad());
    }
    text.resize(n, b' ');
    bytes[8..8 + n].copy_from_slice(&text);
    Ok(bytes)
}

/// Observed samples of a simulated-intersection window (the shipped
/// ETH/UCY models' `T_obs`).
pub const SCENARIOS_T_OBS: usize = 8;

/// Predicted samples of a simulated-intersection window.
pub const SCENARIOS_T_PRED: usize = 12;

/// Agent slots of exported simulated-intersection windows by default.
pub const SCENARIOS_N_MAX: usize = 80;

/// The split rule of simulated windows, in words.
pub const SCENARIOS_SPLIT_RULE: &str = "the simulator's: episodes of a split come from \
    intersections that occur in no other split; per episode every run of 20 tracker frames \
    (k * dt_tracks, k = 0, 1, ...), stride 1 frame";

/// The feature rule of simulated windows, in words.
pub const SCENARIOS_FEATURE_RULE: &str = "x, y in metres of the robot frame as the tracker \
    saw them (tracks.csv: noisy, misses, ghosts, id switches); the future is the tracker's too";

/// The trajectory windows of a simulated split :
/// per episode, the tracker frames `k * dt_tracks` from 0 to the last one;
/// every run of [`SCENARIOS_T_OBS`] + [`SCENARIOS_T_PRED`] frames, stride
/// 1, is a window of `(x, y)` features from `tracks.csv` (what the robot
/// sees, observed and future alike), kept with at least [`MIN_SCORED`]
/// agent tracked in all 20 frames. Keys: `<episode> frame <k>`.
pub fn scenario_windows(set: &ScenarioSet) -> Result<Vec<TrajectoryWindow>> {
    let dt = set.info.dt_tracks;
    let fps = 1.0 / dt;
    let shape = WindowShape {
        t_obs: SCENARIOS_T_OBS,
        profile: Profile::Xy,
        min_scored: MIN_SCORED,
    };
    let n = SCENARIOS_T_OBS + SCENARIOS_T_PRED;
    let mut out = Vec::new();
    for ep in &set.episodes {
        let index = TrackIndex::new(&ep.tracks, fps)?;
        let Some(&last) = index.frames.last() else {
            continue;
        };
        let grid: Vec<u64> = (0..=last).collect();
        let at = |f: u64| f as f64 * dt;
        for seq in grid.windows(n) {
            let key = format!("{} frame {}", ep.id, seq[0]);
            if let Some(w) = index.window(&shape, seq, 1, set.split, key, &at, fps) {
                out.push(w);
            }
        }
    }
    Ok(out)
}

/// Writes [`scenario_windows`] of `set` to a safetensors file in the
/// layout of [`write_export`](crate::eval::datasets::write_export) (the same tensors; `dataset` `scenarios`,
/// profile `xy`, `fps` 1 / `dt_tracks`, plus `data` (the folder) and
/// `dataset_command`, the simulator's command). Zero windows is an error.
pub fn write_scenario_export(
    path: &Path,
    set: &ScenarioSet,
    windows: &[TrajectoryWindow],
    n_max: usize,
) -> Result<ExportedWindows> {
    if windows.is_empty() {
        return Err(Error::invalid(
            format!("scenarios {}", set.split),
            "no windows to export",
        ));
    }
    let e = window_tensors(
        Profile::Xy,
        SCENARIOS_T_OBS,
        SCENARIOS_T_PRED,
        windows,
        n_max,
    )?;
    let dt = set.info.dt_tracks;
    let about = WindowFileProtocol {
        dataset: "scenarios",
        split: set.split,
        profile: Profile::Xy,
        fps: 1.0 / dt,
        dt,
        min_scored: MIN_SCORED,
        split_rule: SCENARIOS_SPLIT_RULE,
        feature_rule: SCENARIOS_FEATURE_RULE,
    };
    let extra = [
        ("data", set.root.display().to_string()),
        ("dataset_command", set.info.command.clone()),
    ];
    write_window_file(path, &about, windows, &e, &extra)?;
    Ok(e)
}
