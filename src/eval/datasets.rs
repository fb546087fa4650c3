//! The L-CAS and DUT evaluation protocols, next to ETH/UCY's
//! ([`crate::eval::eth_ucy`]): deterministic train / val / test splits,
//! windows and pose features, scored by the trajectory evaluator
//! ([`crate::eval::trajectory`]: ADE / FDE, the probabilistic figures of
//! [`crate::eval::prob`] and, for the `pose` profile, heading and speed
//! errors), and the window tensors a trainer learns from; and the windows
//! of any TrajNet++ file ([`trajnet_windows`]).
//!
//! Neither data set is shipped with the crate; both are read from a data
//! folder (`../shared/data` of the project) holding [`LCAS_FILE`] and
//! [`DUT_DIR`].
//!
//! # L-CAS ([`Dataset::Lcas`], `xy` profile)
//! The TrajNet++ conversion (`lcas.ndjson`, 2.5 fps, metres): 889 scenes of
//! 21 frames, each around a primary pedestrian. Only a training split is
//! published, so the split is ours:
//! - **Windows.** One per scene: its *last* 20 frames (`e - 19 ..= e`),
//!   [`T_OBS`](crate::eval::eth_ucy::T_OBS) 8 observed (3.2 s) and
//!   [`T_PRED`](crate::eval::eth_ucy::T_PRED) 12 predicted (4.8 s), as for ETH/UCY
//!   (not TrajNet++'s 9 / 12), so one model shape serves both.
//! - **Split** ([`lcas_splits`]). Scenes sorted by (first frame, id), i.e.
//!   in time order; the first `floor(0.7 n)` are train, the next up to
//!   `floor(0.8 n)` val, the rest test. So that no frame is shared between
//!   splits, a val scene whose window starts at or before the last window
//!   frame of any train scene is dropped, and likewise a test scene against
//!   train and val.
//! - On the staged file: train 622 windows (4,457 scored agents), val 58
//!   (466; 31 scenes dropped), test 126 (1,010; 52 dropped).
//!
//! # DUT ([`Dataset::Dut`], `pose` profile)
//! The 17 crosswalk clips `intersection_NN`, pedestrians and cars together
//! (car ids offset by [`DUT_VEHICLE_ID_OFFSET`](crate::io::tracks::DUT_VEHICLE_ID_OFFSET)),
//! positions already in metres (the pixel-to-metre ratios are not needed),
//! video at 23.976 fps.
//! - **Rate.** Every [`DUT_STRIDE_FRAMES`] (12) video frames, one sample:
//!   1.998 fps, `dt` = 12 / 23.976 = 0.5005 s. Windows of 20 samples,
//!   10 observed (5.0 s) and 10 predicted (5.0 s): the paper's FSC setting
//!   (5 s observed, 5 s predicted). The sample grid of a clip starts at its
//!   first video frame (either file); windows slide by one sample. Clips
//!   shorter than 19 * 12 + 1 = 229 video frames (02, 12, 13, 14, 15, 17)
//!   give no window.
//! - **Split by clip** ([`dut_split`]): clip number `NN mod 5 == 0` is test
//!   (05, 10, 15), `NN mod 5 == 2` is val (02, 07, 12, 17), every other clip
//!   train (01, 03, 04, 06, 08, 09, 11, 13, 14, 16).
//! - On the staged clips: train 84 windows (1,269 scored agents), val 9
//!   (243), test 28 (536); at most 93 agents in one window's observed samples.
//!
//! # Windows and scoring (both)
//! Every agent with a row in an observed frame feeds the input; an agent
//! with a row in all 20 frames is *scored*; a window is kept when at least
//! [`MIN_SCORED`] (1) agent is scored (L-CAS: the primary pedestrian always
//! is; DUT: a window may hold only a car).
//!
//! # Pose features (DUT)
//! `(x, y, v, qw, qz)` with `(qw, qz) = (cos(yaw/2), sin(yaw/2))`, computed
//! per row before the window is built (so the window builder never derives
//! anything itself):
//! - **Cars:** `v = vel_est`, `yaw = psi_est`, as the data gives them.
//! - **Pedestrians:** from positions of the **past only**: the backward
//!   difference from the track's row at the latest video frame at or before
//!   `frame - 12` (one sample earlier); if the track has none, from its first
//!   row when that is earlier than `frame`. `v = |d| / dt` with `dt` the two
//!   rows' frame difference / 23.976; `yaw = atan2(dy, dx)`. Where `d` is
//!   zero, the heading of the same rule applied at the earlier row, going
//!   back until a nonzero difference (else 0). A track's first row has
//!   `v = 0`, `yaw = 0`. The data's own pedestrian velocities (`vx_est`,
//!   `vy_est`, from a filter that may look ahead) are **not** used.
//! - Truth at the predicted steps uses the same rule (for pedestrians,
//!   the difference to the previous sample, itself truth).
//!
//! L-CAS rows get the same derivation (one frame back) for their truth
//! states, but the `xy` profile feeds and scores only `(x, y)`.
//!
//! # Metrics
//! Per scored agent and predicted step: the Euclidean error of the mean
//! (ADE = mean over steps, FDE = last step, metres; [`agent_errors`](crate::eval::trajectory::agent_errors)), and
//! for `pose` the absolute wrapped difference between the predicted heading
//! `2 atan2(qz, qw)` and the true one (degrees, in `[0, 180]`) and the
//! absolute speed error (m/s), each averaged over the steps. The figures are
//! means over all scored agents of the split. Scored agents that do not fit
//! into `N_max` slots are counted in [`TrajectoryResult::unscored_dropped`]
//! and left out.
//!
//! The constant-velocity baseline ([`Model::Cv`]) moves every agent with the
//! difference of its last two observed positions; for `pose` it holds the
//! last observed speed and heading features (cars: the data's; pedestrians:
//! the same past difference). So do the other baselines of record
//! (`cv-k`, `cv-gauss`, `cv-s`), whose parameters are fitted on the
//! *train* split ([`fit_cv`](crate::eval::trajectory::fit_cv)); the probabilistic figures are of the (x, y)
//! positions only.
//!
//! # Any TrajNet++ file ([`trajnet_windows`], `--dataset trajnetpp`)
//! One window per scene: its last `t_obs + t_pred` frames (8 + 12 by
//! default), on each scene's own `fps` and frame step (the most common
//! difference between consecutive frame numbers of its tracks), `xy`
//! profile. Scored, as for L-CAS: the scene's primary pedestrian and every
//! other agent present in all window frames. The file is evaluated whole
//! (split `all`): there is no training split, so `cv-k` and `cv-gauss` take
//! their parameter from the caller or, only when asked, are fitted on the
//! evaluated file itself. On `lcas.ndjson` every window is the L-CAS
//! protocol's window of the same scene (889 windows, 6,646 scored agents).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};
pub use crate::eval::data::{Dataset, Split};
use crate::eval::trajectory::{
    self, AgentTruth, EvalSpec, Evaluated, Model, State, TrajectoryResult, TrajectoryWindow,
};
use crate::io::tensor_file::write_tensors;
use crate::io::tracks::{
    DUT_FPS, TRAJNET_FPS, TrackTable, TrajnetScene, most_common_step, read_dut, read_trajnet,
};
use crate::scene::window::{Window, WindowBuilder};
use crate::scene::{AgentClass, Detection, Profile, TimedDetection};

/// The L-CAS file, relative to the data folder.
pub const LCAS_FILE: &str = "lcas/trajnetpp/lcas.ndjson";

/// The DUT trajectory folder, relative to the data folder.
pub const DUT_DIR: &str = "dut/trajectories_filtered";

/// DUT video frames per window sample (1.998 fps).
pub const DUT_STRIDE_FRAMES: u64 = 12;

/// Longest DUT clip accepted, in video frames (24 hours).
const MAX_CLIP_FRAMES: u64 = 2_071_526;

/// A window is kept with at least this many scored agents.
pub const MIN_SCORED: usize = 1;

/// Where the data sets come from, for "not found" messages.
const WHERE_TO_GET: &str = "these data sets are not shipped with streetcross: L-CAS is \
    DATA_BLOCK/trajdata/train/lcas.ndjson of github.com/vita-epfl/trajnetplusplusbaselines \
    (CC BY-NC-SA 4.0, non-commercial) -> <DIR>/lcas/trajnetpp/lcas.ndjson; DUT is \
    data/trajectories_filtered/intersection_*_traj_{ped,veh}_filtered.csv of \
    github.com/dongfang-steven-yang/vci-dataset-dut -> <DIR>/dut/trajectories_filtered/; \
    then pass --data DIR (the project keeps them in ../shared/data)";

impl Dataset {
    /// The data set's protocol constants.
    pub fn protocol(self) -> Protocol {
        match self {
            Dataset::Lcas => Protocol {
                dataset: self,
                profile: Profile::Xy,
                fps: TRAJNET_FPS,
                dt: 1.0 / TRAJNET_FPS,
                t_obs: 8,
                t_pred: 12,
                min_scored: MIN_SCORED,
                n_max: 64,
                split_rule: "scenes sorted by (first frame, id); first floor(0.7n) train, \
                             next up to floor(0.8n) val, rest test; a val/test scene whose \
                             20-frame window starts at or before the last window frame of an \
                             earlier split is dropped; window = the scene's last 20 frames",
                feature_rule: "x, y in metres as in the file",
            },
            Dataset::Dut => Protocol {
                dataset: self,
                profile: Profile::Pose,
                fps: DUT_FPS / DUT_STRIDE_FRAMES as f64,
                dt: DUT_STRIDE_FRAMES as f64 / DUT_FPS,
                t_obs: 10,
                t_pred: 10,
                min_scored: MIN_SCORED,
                n_max: 96,
                split_rule: "by clip: intersection_NN with NN mod 5 == 0 test, NN mod 5 == 2 \
                             val, else train; one sample every 12 video frames from the \
                             clip's first frame, windows of 20 samples, stride 1 sample",
                feature_rule: "x, y, v, qw=cos(yaw/2), qz=sin(yaw/2); cars: v=vel_est, \
                               yaw=psi_est; pedestrians: backward difference to the track's \
                               row at the latest frame <= frame-12 (else its first row if \
                               earlier), v=|d|/dt, yaw=atan2(dy,dx), zero d keeps the \
                               earlier heading, first row v=0 yaw=0; past only",
            },
        }
    }
}

/// The constants of one data set's protocol ([module docs](self)).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Protocol {
    /// The data set.
    pub dataset: Dataset,
    /// Feature profile: `xy` for L-CAS, `pose` for DUT.
    pub profile: Profile,
    /// Window samples per second.
    pub fps: f64,
    /// Seconds between window samples.
    pub dt: f64,
    /// Observed samples per window.
    pub t_obs: usize,
    /// Predicted (scored) samples per window.
    pub t_pred: usize,
    /// Fewest scored agents of a kept window.
    pub min_scored: usize,
    /// Default agent slots of exported windows.
    pub n_max: usize,
    /// The split rule, in words (also written to exported files).
    pub split_rule: &'static str,
    /// The feature rule, in words (also written to exported files).
    pub feature_rule: &'static str,
}

impl Protocol {
    /// Samples per window, observed and predicted.
    pub fn window_frames(&self) -> usize {
        self.t_obs + self.t_pred
    }

    /// Features per agent and sample: 2 (`xy`) or 5 (`pose`).
    pub fn features(&self) -> usize {
        self.profile.features()
    }

    fn shape(&self) -> WindowShape {
        WindowShape {
            t_obs: self.t_obs,
            profile: self.profile,
            min_scored: self.min_scored,
        }
    }

    /// The protocol as an [`EvalSpec`] for `split`.
    pub fn spec(&self, split: Split) -> EvalSpec {
        EvalSpec {
            evaluated: Evaluated::Split(self.dataset, split),
            profile: self.profile,
            t_obs: self.t_obs,
            t_pred: self.t_pred,
            dt: self.dt,
        }
    }
}

/// What cutting a window needs to know of a protocol.
pub(crate) struct WindowShape {
    pub(crate) t_obs: usize,
    pub(crate) profile: Profile,
    pub(crate) min_scored: usize,
}

/// The folder of `dataset` under `data_dir`, or an error saying where to
/// get the data when it is missing.
pub fn locate(dataset: Dataset, data_dir: &Path) -> Result<PathBuf> {
    let path = match dataset {
        Dataset::Lcas => data_dir.join(LCAS_FILE),
        Dataset::Dut => data_dir.join(DUT_DIR),
    };
    if path.exists() {
        Ok(path)
    } else {
        Err(Error::invalid(
            path.display().to_string(),
            format!("{} data not found here; {WHERE_TO_GET}", dataset.name()),
        ))
    }
}

/// L-CAS scenes with their split, in time order (dropped gap scenes left
/// out; [module docs](self)). A scene of fewer than 20 frames is an error.
pub fn lcas_splits(scenes: &[TrajnetScene], source: &str) -> Result<Vec<(Split, TrajnetScene)>> {
    let frames = Dataset::Lcas.protocol().window_frames() as u64;
    let short: Vec<String> = scenes
        .iter()
        .filter(|s| s.end - s.start < frames - 1)
        .map(|s| {
            format!(
                "scene {} spans frames {}..={}, fewer than {frames}",
                s.id, s.start, s.end
            )
        })
        .collect();
    if !short.is_empty() {
        return Err(Error::Invalid {
            what: source.to_owned(),
            problems: short,
        });
    }
    let mut order: Vec<TrajnetScene> = scenes.to_vec();
    order.sort_by_key(|s| (s.start, s.id));
    let n = order.len();
    let (a, b) = (n * 7 / 10, n * 8 / 10);
    let mut last_end: [Option<u64>; 3] = [None; 3];
    let mut out = Vec::with_capacity(n);
    for (i, s) in order.into_iter().enumerate() {
        let split = if i < a {
            Split::Train
        } else if i < b {
            Split::Val
        } else {
            Split::Test
        };
        let k = split as usize;
        let first = s.end - (frames - 1);
        let earlier = last_end[..k].iter().flatten().max();
        if earlier.is_some_and(|&e| first <= e) {
            continue;
        }
        last_end[k] = Some(last_end[k].map_or(s.end, |e| e.max(s.end)));
        out.push((split, s));
    }
    Ok(out)
}

/// The split of DUT clip number `clip` (`intersection_NN`).
pub fn dut_split(clip: u32) -> Split {
    match clip % 5 {
        0 => Split::Test,
        2 => Split::Val,
        _ => Split::Train,
    }
}

/// The DUT clips under `dir` (the `trajectories_filtered` folder):
/// `(number, pedestrian csv, vehicle csv)` of every
/// `intersection_NN_traj_ped_filtered.csv`, by number. A missing vehicle
/// file is an error; other files are ignored.
pub fn dut_clips(dir: &Path) -> Result<Vec<(u32, PathBuf, PathBuf)>> {
    let read = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    let mut clips = Vec::new();
    for entry in read {
        let entry = entry.map_err(|e| Error::io(dir, e))?;
        let name = entry.file_name().to_string_lossy().into_owned();
        let Some(num) = name
            .strip_prefix("intersection_")
            .and_then(|r| r.strip_suffix("_traj_ped_filtered.csv"))
        else {
            continue;
        };
        let Ok(n) = num.parse::<u32>() else { continue };
        let veh = dir.join(format!("intersection_{num}_traj_veh_filtered.csv"));
        if !veh.is_file() {
            return Err(Error::invalid(
                veh.display().to_string(),
                format!("vehicle file of clip intersection_{num} is missing"),
            ));
        }
        clips.push((n, entry.path(), veh));
    }
    if clips.is_empty() {
        return Err(Error::invalid(
            dir.display().to_string(),
            "no intersection_NN_traj_ped_filtered.csv files in this folder",
        ));
    }
    clips.sort();
    Ok(clips)
}

/// The windows of `split` of `dataset` under `data_dir`, in split order
/// (L-CAS: time order; DUT: clip, then start).
pub fn dataset_windows(
    dataset: Dataset,
    data_dir: &Path,
    split: Split,
) -> Result<Vec<TrajectoryWindow>> {
    let path = locate(dataset, data_dir)?;
    match dataset {
        Dataset::Lcas => {
            let (table, scenes) = read_trajnet(&path)?;
            lcas_windows(&table, &scenes, split)
        }
        Dataset::Dut => {
            let mut out = Vec::new();
            for (n, ped, veh) in dut_clips(&path)? {
                if dut_split(n) != split {
                    continue;
                }
                let table = read_dut(&ped, &veh)?;
                out.extend(dut_clip_windows(
                    &table,
                    &format!("intersection_{n:02}"),
                    split,
                )?);
            }
            Ok(out)
        }
    }
}

/// The L-CAS windows of `split` from a parsed TrajNet++ file.
pub fn lcas_windows(
    table: &TrackTable,
    scenes: &[TrajnetScene],
    split: Split,
) -> Result<Vec<TrajectoryWindow>> {
    let p = Dataset::Lcas.protocol();
    let index = TrackIndex::new(table, TRAJNET_FPS)?;
    let frames = p.window_frames() as u64;
    let mut out = Vec::new();
    for (s, scene) in lcas_splits(scenes, &table.source)? {
        if s != split {
            continue;
        }
        let seq: Vec<u64> = (scene.end - (frames - 1)..=scene.end).collect();
        let key = format!("lcas scene {}", scene.id);
        let at = |f: u64| f as f64 / TRAJNET_FPS;
        if let Some(w) = index.window(&p.shape(), &seq, 1, split, key, &at, TRAJNET_FPS) {
            out.push(w);
        }
    }
    Ok(out)
}

/// The windows of one DUT clip (a [`read_dut`] table), all given `split`;
/// `clip` names them (`intersection_NN`).
pub fn dut_clip_windows(
    table: &TrackTable,
    clip: &str,
    split: Split,
) -> Result<Vec<TrajectoryWindow>> {
    let p = Dataset::Dut.protocol();
    let index = TrackIndex::new(table, DUT_FPS)?;
    let (Some(&f0), Some(&f1)) = (index.frames.first(), index.frames.last()) else {
        return Ok(Vec::new());
    };
    if f1 - f0 > MAX_CLIP_FRAMES {
        return Err(Error::invalid(
            table.source.clone(),
            format!(
                "frames {f0}..={f1} span more than {MAX_CLIP_FRAMES} video frames (24 h): \
                 not a DUT clip"
            ),
        ));
    }
    let grid: Vec<u64> = (f0..=f1).step_by(DUT_STRIDE_FRAMES as usize).collect();
    let n = p.window_frames();
    let mut out = Vec::new();
    for seq in grid.windows(n) {
        let key = format!("{clip} frame {}", seq[0]);
        let at = |f: u64| f as f64 / DUT_FPS;
        if let Some(w) = index.window(&p.shape(), seq, DUT_STRIDE_FRAMES, split, key, &at, DUT_FPS)
        {
            out.push(w);
        }
    }
    Ok(out)
}

/// The observed rows of one DUT clip (a [`read_dut`] table) for each
/// list of sample frames in `ticks` (video frame numbers), exactly as a
/// window of [`dut_clip_windows`] holds its observed samples: file order,
/// `t = frame / 23.976`, and `v`, `yaw` by the feature rule ([module
/// docs](self), "Pose features"). For windows that end where no full
/// 20-sample window exists (the crossing benchmark's ticks).
pub fn dut_observed(table: &TrackTable, ticks: &[Vec<u64>]) -> Result<Vec<Vec<TimedDetection>>> {
    let index = TrackIndex::new(table, DUT_FPS)?;
    let at = |f: u64| f as f64 / DUT_FPS;
    Ok(ticks
        .iter()
        .map(|frames| index.observed(frames, Profile::Pose, DUT_STRIDE_FRAMES, &at, DUT_FPS))
        .collect())
}

/// A table's rows by track and by integer frame (`round(t * fps)`).
pub(crate) struct TrackIndex<'a> {
    rows: &'a [TimedDetection],
    fps: f64,
    /// Per track: (frame, row index), ascending frame.
    tracks: HashMap<u64, Vec<(u64, usize)>>,
    /// Per frame: row indices in file order.
    by_frame: HashMap<u64, Vec<usize>>,
    /// Distinct frames, ascending.
    pub(crate) frames: Vec<u64>,
}

impl<'a> TrackIndex<'a> {
    /// Indexes `table`; two rows of one track in one frame are an error.
    pub(crate) fn new(table: &'a TrackTable, fps: f64) -> Result<Self> {
        let mut tracks: HashMap<u64, Vec<(u64, usize)>> = HashMap::new();
        let mut by_frame: HashMap<u64, Vec<usize>> = HashMap::new();
        for (i, r) in table.rows.iter().enumerate() {
            let f = (r.t * fps).round() as u64;
            tracks.entry(r.detection.track_id).or_default().push((f, i));
            by_frame.entry(f).or_default().push(i);
        }
        let mut problems = Vec::new();
        for (id, list) in tracks.iter_mut() {
            list.sort_unstable();
            for w in list.windows(2) {
                if w[0].0 == w[1].0 && problems.len() < 20 {
                    let r = &table.rows[w[1].1];
                    problems.push(format!(
                        "track {id} has two rows in frame {} (t = {} s)",
                        w[0].0, r.t
                    ));
                }
            }
        }
        if !problems.is_empty() {
            problems.sort();
            return Err(Error::Invalid {
                what: table.source.clone(),
                problems,
            });
        }
        let mut frames: Vec<u64> = by_frame.keys().copied().collect();
        frames.sort_unstable();
        Ok(TrackIndex {
            rows: &table.rows,
            fps,
            tracks,
            by_frame,
            frames,
        })
    }

    fn row_at(&self, id: u64, frame: u64) -> Option<&Detection> {
        let list = self.tracks.get(&id)?;
        let i = list.binary_search_by_key(&frame, |&(f, _)| f).ok()?;
        Some(&self.rows[list[i].1].detection)
    }

    /// The row the past difference at `frame` starts from: the latest at or
    /// before `frame - lag`, else the track's first row if before `frame`.
    fn past_row(&self, id: u64, frame: u64, lag: u64) -> Option<(u64, &Detection)> {
        let list = self.tracks.get(&id)?;
        let pick = match frame.checked_sub(lag) {
            Some(target) => {
                let n = list.partition_point(|&(f, _)| f <= target);
                n.checked_sub(1).map(|i| list[i])
            }
            None => None,
        };
        let (f, i) = pick.or_else(|| list.first().copied().filter(|&(f, _)| f < frame))?;
        Some((f, &self.rows[i].detection))
    }

    /// The state of track `id` at `frame` by the feature rule.
    /// `fps` converts frame differences to seconds (the index's own rate,
    /// or a TrajNet++ scene's `step * fps`).
    fn state(&self, id: u64, frame: u64, lag: u64, fps: f64) -> Option<State> {
        let row = self.row_at(id, frame)?;
        if row.class != AgentClass::Pedestrian
            && let (Some(v), Some(yaw)) = (row.v, row.yaw)
        {
            return Some(State {
                x: row.x,
                y: row.y,
                v,
                yaw,
            });
        }
        let (mut v, mut yaw) = (0.0f32, 0.0f32);
        if let Some((g, prev)) = self.past_row(id, frame, lag) {
            let (dx, dy) = (
                f64::from(row.x) - f64::from(prev.x),
                f64::from(row.y) - f64::from(prev.y),
            );
            let dt = (frame - g) as f64 / fps;
            v = (dx.hypot(dy) / dt) as f32;
            yaw = self.heading(id, frame, lag).unwrap_or(0.0) as f32;
        }
        Some(State {
            x: row.x,
            y: row.y,
            v,
            yaw,
        })
    }

    /// The direction of the first nonzero past difference going back from
    /// `frame`.
    fn heading(&self, id: u64, mut frame: u64, lag: u64) -> Option<f64> {
        let mut cur = self.row_at(id, frame)?;
        while let Some((g, prev)) = self.past_row(id, frame, lag) {
            let dx = f64::from(cur.x) - f64::from(prev.x);
            let dy = f64::from(cur.y) - f64::from(prev.y);
            if dx != 0.0 || dy != 0.0 {
                return Some(dy.atan2(dx));
            }
            frame = g;
            cur = prev;
        }
        None
    }

    /// Every row of the sample frames `obs`, in file order, as detections
    /// at `time_of(frame)`; with `pose`, `v` and `yaw` by the feature rule.
    fn observed(
        &self,
        obs: &[u64],
        profile: Profile,
        lag: u64,
        time_of: &dyn Fn(u64) -> f64,
        fps: f64,
    ) -> Vec<TimedDetection> {
        self.detections(&self.rows_in(obs), profile, lag, time_of, fps)
    }

    /// Indices of the rows at the frames `frames`, in file order.
    fn rows_in(&self, frames: &[u64]) -> Vec<usize> {
        let mut rows: Vec<usize> = frames
            .iter()
            .filter_map(|f| self.by_frame.get(f))
            .flatten()
            .copied()
            .collect();
        rows.sort_unstable();
        rows
    }

    /// The detections of `rows`, as [`Self::observed`] describes.
    fn detections(
        &self,
        rows: &[usize],
        profile: Profile,
        lag: u64,
        time_of: &dyn Fn(u64) -> f64,
        fps: f64,
    ) -> Vec<TimedDetection> {
        rows.iter()
            .map(|&i| {
                let r = &self.rows[i];
                let f = (r.t * self.fps).round() as u64;
                let mut d = TimedDetection {
                    t: time_of(f),
                    ..*r
                };
                d.detection.v = None;
                d.detection.yaw = None;
                if profile == Profile::Pose
                    && let Some(s) = self.state(r.detection.track_id, f, lag, fps)
                {
                    d.detection.v = Some(s.v);
                    d.detection.yaw = Some(s.yaw);
                }
                d
            })
            .collect()
    }

    /// The window over the sample frames `seq` (observed then predicted),
    /// or `None` with fewer than `min_scored` scored agents. Frame `f` is
    /// at `time_of(f)` seconds, for the frame times and the detections;
    /// `fps` frames make a second for the speed features.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn window(
        &self,
        p: &WindowShape,
        seq: &[u64],
        lag: u64,
        split: Split,
        key: String,
        time_of: &dyn Fn(u64) -> f64,
        fps: f64,
    ) -> Option<TrajectoryWindow> {
        let (obs, fut) = seq.split_at(p.t_obs);
        let rows = self.rows_in(obs);
        let mut ids: Vec<u64> = rows
            .iter()
            .map(|&i| self.rows[i].detection.track_id)
            .collect();
        ids.sort_unstable();
        ids.dedup();
        let agents: Vec<AgentTruth> = ids
            .iter()
            .map(|&id| AgentTruth {
                track_id: id,
                class: self.tracks[&id]
                    .first()
                    .map_or(AgentClass::Other, |&(_, i)| self.rows[i].detection.class),
                scored: seq.iter().all(|&f| self.row_at(id, f).is_some()),
                future: fut.iter().map(|&f| self.state(id, f, lag, fps)).collect(),
            })
            .collect();
        if agents.iter().filter(|a| a.scored).count() < p.min_scored {
            return None;
        }
        let observed = self.detections(&rows, p.profile, lag, time_of, fps);
        Some(TrajectoryWindow {
            split,
            key,
            t_obs: p.t_obs,
            frame_times: seq.iter().map(|&f| time_of(f)).collect(),
            observed,
            agents,
        })
    }
}

/// Evaluates `model` on `split` of `dataset` under `data_dir`; see
/// [`evaluate_dataset_windows`].
pub fn evaluate_dataset(
    dataset: Dataset,
    split: Split,
    data_dir: &Path,
    model: Model<'_>,
    threads: usize,
    progress: impl FnMut(usize, usize),
) -> Result<TrajectoryResult> {
    let windows = dataset_windows(dataset, data_dir, split)?;
    evaluate_dataset_windows(dataset, split, &windows, model, threads, progress)
}

/// Evaluates `model` on given windows (at least one) of `dataset`: the
/// trajectory evaluator ([`trajectory::evaluate`]) with the protocol's
/// [`Protocol::spec`].
pub fn evaluate_dataset_windows(
    dataset: Dataset,
    split: Split,
    windows: &[TrajectoryWindow],
    model: Model<'_>,
    threads: usize,
    progress: impl FnMut(usize, usize),
) -> Result<TrajectoryResult> {
    let spec = dataset.protocol().spec(split);
    trajectory::evaluate(&spec, windows, model, threads, progress)
}

/// The default observed frames of [`trajnet_windows`].
pub const TRAJNET_T_OBS: usize = 8;

/// The default predicted frames of [`trajnet_windows`].
pub const TRAJNET_T_PRED: usize = 12;

/// How to cut windows from any TrajNet++ file ([`trajnet_windows`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrajnetOptions {
    /// Observed frames per window (default 8).
    pub t_obs: usize,
    /// Predicted frames per window (default 12).
    pub t_pred: usize,
    /// The frame step of every scene; `None` (the default) takes each
    /// scene's own.
    pub frame_step: Option<u64>,
}

impl Default for TrajnetOptions {
    fn default() -> Self {
        TrajnetOptions {
            t_obs: TRAJNET_T_OBS,
            t_pred: TRAJNET_T_PRED,
            frame_step: None,
        }
    }
}

/// The windows of a whole TrajNet++ file ([`trajnet_windows`]).
#[derive(Clone, Debug, PartialEq)]
pub struct TrajnetData {
    /// One window per scene, in file order, all marked [`Split::Test`].
    pub windows: Vec<TrajectoryWindow>,
    /// The file's annotated frames per second (the scenes' common `fps`).
    pub fps: f64,
    /// The distinct frame steps of the scenes, ascending.
    pub frame_steps: Vec<u64>,
    /// Observed frames per window.
    pub t_obs: usize,
    /// Predicted frames per window.
    pub t_pred: usize,
}

impl TrajnetData {
    /// Seconds between window frames: `1 / fps`.
    pub fn dt(&self) -> f64 {
        1.0 / self.fps
    }

    /// The evaluation spec of these windows: data set `trajnetpp`, split
    /// `all`, `xy` profile.
    pub fn spec(&self) -> EvalSpec {
        EvalSpec {
            evaluated: Evaluated::Trajnet,
            profile: Profile::Xy,
            t_obs: self.t_obs,
            t_pred: self.t_pred,
            dt: self.dt(),
        }
    }
}

/// Reads a TrajNet++ file and cuts its windows; see [`trajnet_windows`].
pub fn read_trajnet_windows(path: &Path, opts: &TrajnetOptions) -> Result<TrajnetData> {
    let (table, scenes) = read_trajnet(path)?;
    trajnet_windows(&table, &scenes, opts)
}

/// The windows of any TrajNet++ file ([`crate::io::tracks::parse_trajnet`]),
/// `xy` profile, one per scene:
/// - **Frame rate.** Each scene's `fps` (2.5 where a scene line has none);
///   all scenes must share one, else an error.
/// - **Frame step.** `opts.frame_step`, else the scene's own: the most
///   common difference between consecutive distinct frame numbers of the
///   tracks inside `s..=e` (1 for L-CAS, 10 for files that keep video
///   frame ids). The scene's frames are `s, s + step, ..., e`, so `e - s`
///   must be a multiple of the step.
/// - **Window.** The scene's last `t_obs + t_pred` frames (L-CAS's 21-frame
///   scenes: the last 20, as [`Dataset::Lcas`]), frame `f` at
///   `f / (step * fps)` seconds, so window frames are `1 / fps` apart
///   (for `lcas.ndjson` the very times of [`Dataset::Lcas`]). A scene with
///   fewer frames is an error.
/// - **Scoring.** As L-CAS: every agent with a row in an observed frame
///   feeds the input; the scene's primary pedestrian and every other agent
///   with a row in all window frames are scored. A primary pedestrian
///   missing from a window frame is an error (TrajNet++ scenes are built
///   around a primary present throughout).
///
/// Every scene problem is listed in one error (at most 20, then a count).
pub fn trajnet_windows(
    table: &TrackTable,
    scenes: &[TrajnetScene],
    opts: &TrajnetOptions,
) -> Result<TrajnetData> {
    let what = table.source.clone();
    if opts.t_obs == 0 || opts.t_pred == 0 {
        return Err(Error::invalid(
            what,
            format!(
                "windows need t_obs >= 1 and t_pred >= 1, got {} and {}",
                opts.t_obs, opts.t_pred
            ),
        ));
    }
    if opts.frame_step == Some(0) {
        return Err(Error::invalid(what, "the frame step must be at least 1"));
    }
    if scenes.is_empty() {
        return Err(Error::invalid(
            what,
            "no scene lines ({\"scene\": {\"id\", \"p\", \"s\", \"e\", ...}}): nothing to evaluate",
        ));
    }
    let fps_of = |s: &TrajnetScene| s.fps.unwrap_or(TRAJNET_FPS);
    let fps = fps_of(&scenes[0]);
    if let Some(other) = scenes.iter().find(|s| fps_of(s) != fps) {
        return Err(Error::invalid(
            what,
            format!(
                "scenes of different frame rates: scene {} at {fps} fps, scene {} at {} fps; \
                 evaluate one frame rate per file",
                scenes[0].id,
                other.id,
                fps_of(other)
            ),
        ));
    }
    let index = TrackIndex::new(table, TRAJNET_FPS)?;
    let n = opts.t_obs + opts.t_pred;
    let shape = WindowShape {
        t_obs: opts.t_obs,
        profile: Profile::Xy,
        min_scored: MIN_SCORED,
    };
    let mut problems: Vec<String> = Vec::new();
    let mut more = 0usize;
    let mut problem = |p: String| {
        if problems.len() < 20 {
            problems.push(p);
        } else {
            more += 1;
        }
    };
    let mut windows = Vec::with_capacity(scenes.len());
    let mut steps: Vec<u64> = Vec::new();
    for scene in scenes {
        let (s, e) = (scene.start, scene.end);
        let lo = index.frames.partition_point(|&f| f < s);
        let hi = index.frames.partition_point(|&f| f <= e);
        let Some(step) = opts
            .frame_step
            .or_else(|| most_common_step(index.frames[lo..hi].iter().copied()))
        else {
            problem(format!(
                "scene {}: fewer than two frames with tracks in {s}..={e}, no frame step",
                scene.id
            ));
            continue;
        };
        if (e - s) % step != 0 {
            problem(format!(
                "scene {}: frames {s}..={e} are not a whole number of steps of {step}",
                scene.id
            ));
            continue;
        }
        let count = (e - s) / step + 1;
        if count < n as u64 {
            problem(format!(
                "scene {} has {count} frames ({s}..={e} every {step}), fewer than the \
                 {n} of a window (t_obs {} + t_pred {})",
                scene.id, opts.t_obs, opts.t_pred
            ));
            continue;
        }
        let seq: Vec<u64> = (0..n as u64)
            .map(|i| e - (n as u64 - 1 - i) * step)
            .collect();
        if let Some(f) = seq
            .iter()
            .find(|&&f| index.row_at(scene.primary, f).is_none())
        {
            problem(format!(
                "scene {}: primary pedestrian {} has no row at frame {f}",
                scene.id, scene.primary
            ));
            continue;
        }
        let per_second = step as f64 * fps;
        let at = |f: u64| f as f64 / per_second;
        let key = format!("trajnetpp scene {}", scene.id);
        if let Some(w) = index.window(&shape, &seq, step, Split::Test, key, &at, per_second) {
            windows.push(w);
        }
        if let Err(i) = steps.binary_search(&step) {
            steps.insert(i, step);
        }
    }
    if more > 0 {
        problems.push(format!("... and {more} more problems"));
    }
    if !problems.is_empty() {
        return Err(Error::Invalid { what, problems });
    }
    Ok(TrajnetData {
        windows,
        fps,
        frame_steps: steps,
        t_obs: opts.t_obs,
        t_pred: opts.t_pred,
    })
}

/// The window tensors of [`export_windows`], row-major f32.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ExportedWindows {
    /// Windows W.
    pub windows: usize,
    /// Agent slots N_max.
    pub n_max: usize,
    /// Observed samples.
    pub t_obs: usize,
    /// Predicted samples.
    pub t_pred: usize,
    /// Features F.
    pub features: usize,
    /// `[W, N_max, T_obs, F]`, the window builder's features (caller's
    /// frame, not normalised), 0 where masked.
    pub window: Vec<f32>,
    /// `[W, N_max, T_obs]`, 1 where the slot's agent was observed.
    pub mask: Vec<f32>,
    /// `[W, N_max, T_pred, F]`, the slot agent's true features at each
    /// predicted sample, 0 where `future_mask` is 0.
    pub future: Vec<f32>,
    /// `[W, N_max, T_pred]`, 1 where the slot's agent has a row.
    pub future_mask: Vec<f32>,
    /// `[W, N_max]`, 1 for a scored agent's slot.
    pub scored: Vec<f32>,
    /// Agents that did not fit into `N_max` slots, over all windows.
    pub dropped_agents: usize,
    /// Of those, scored agents.
    pub dropped_scored: usize,
}

/// The tensors of `windows` with `n_max` slots (the slot order of `docs/contract.md#window`).
pub fn export_windows(
    p: &Protocol,
    windows: &[TrajectoryWindow],
    n_max: usize,
) -> Result<ExportedWindows> {
    window_tensors(p.profile, p.t_obs, p.t_pred, windows, n_max)
}

/// [`export_windows`] for any shape: `pose` features or `(x, y)`, `t_obs`
/// observed and `t_pred` predicted samples.
pub(crate) fn window_tensors(
    profile: Profile,
    t_obs: usize,
    t_pred: usize,
    windows: &[TrajectoryWindow],
    n_max: usize,
) -> Result<ExportedWindows> {
    let nf = profile.features();
    let builder = WindowBuilder::new(n_max, t_obs, profile)?;
    let w_count = windows.len();
    let mut out = ExportedWindows {
        windows: w_count,
        n_max,
        t_obs,
        t_pred,
        features: nf,
        window: Vec::with_capacity(w_count * n_max * t_obs * nf),
        mask: Vec::with_capacity(w_count * n_max * t_obs),
        future: vec![0.0; w_count * n_max * t_pred * nf],
        future_mask: vec![0.0; w_count * n_max * t_pred],
        scored: vec![0.0; w_count * n_max],
        ..ExportedWindows::default()
    };
    let mut built = Window::default();
    for (wi, w) in windows.iter().enumerate() {
        builder.build_into(&w.observed, w.observed_times(), &mut built)?;
        out.window.extend_from_slice(&built.data);
        out.mask.extend_from_slice(&built.mask);
        out.dropped_agents += built.dropped.len();
        for id in &built.dropped {
            if w.agents.iter().any(|a| a.track_id == *id && a.scored) {
                out.dropped_scored += 1;
            }
        }
        for (slot, id) in built.slots.iter().enumerate() {
            let Some(id) = id else { continue };
            let Ok(ai) = w.agents.binary_search_by_key(id, |a| a.track_id) else {
                continue;
            };
            let agent = &w.agents[ai];
            let base = wi * n_max + slot;
            out.scored[base] = if agent.scored { 1.0 } else { 0.0 };
            for (k, s) in agent.future.iter().enumerate().take(t_pred) {
                let Some(s) = s else { continue };
                let o = base * t_pred + k;
                out.future_mask[o] = 1.0;
                out.future[o * nf..(o + 1) * nf].copy_from_slice(&s.features(profile));
            }
        }
    }
    Ok(out)
}

/// Writes [`export_windows`] of `windows` (from `split`) to a safetensors
/// file: tensors `window`, `mask`, `future`, `future_mask`, `scored` and
/// the protocol in `__metadata__` (`dataset`, `split`, `profile`, `fps`,
/// `dt`, `t_obs`, `t_pred`, `n_max`, `features`, `min_scored`,
/// `split_rule`, `feature_rule`, `windows`, `dropped_agents`,
/// `dropped_scored`, `window_keys` as a JSON list). Zero windows is an
/// error (a safetensors tensor cannot be empty usefully).
pub fn write_export(
    path: &Path,
    dataset: Dataset,
    split: Split,
    windows: &[TrajectoryWindow],
    n_max: usize,
) -> Result<ExportedWindows> {
    if windows.is_empty() {
        return Err(Error::invalid(
            format!("{dataset} {split}"),
            "no windows to export",
        ));
    }
    let p = dataset.protocol();
    let e = export_windows(&p, windows, n_max)?;
    let about = WindowFileProtocol {
        dataset: dataset.name(),
        split,
        profile: p.profile,
        fps: p.fps,
        dt: p.dt,
        min_scored: p.min_scored,
        split_rule: p.split_rule,
        feature_rule: p.feature_rule,
    };
    write_window_file(path, &about, windows, &e, &[])?;
    Ok(e)
}

/// What a window file says of the protocol that cut its windows.
pub(crate) struct WindowFileProtocol<'a> {
    pub(crate) dataset: &'a str,
    pub(crate) split: Split,
    pub(crate) profile: Profile,
    pub(crate) fps: f64,
    pub(crate) dt: f64,
    pub(crate) min_scored: usize,
    pub(crate) split_rule: &'a str,
    pub(crate) feature_rule: &'a str,
}

/// The five tensors of `e` (exported from `windows`) as a safetensors file,
/// with the protocol, the export's counts, the window keys and `extra`
/// in `__metadata__`.
pub(crate) fn write_window_file(
    path: &Path,
    about: &WindowFileProtocol<'_>,
    windows: &[TrajectoryWindow],
    e: &ExportedWindows,
    extra: &[(&str, String)],
) -> Result<()> {
    let (w, n, to, tp, f) = (e.windows, e.n_max, e.t_obs, e.t_pred, e.features);
    let keys: Vec<&str> = windows.iter().map(|w| w.key.as_str()).collect();
    let meta: HashMap<String, String> = [
        ("format", "streetcross-windows-1".to_owned()),
        ("dataset", about.dataset.to_owned()),
        ("split", about.split.name().to_owned()),
        ("profile", about.profile.name().to_owned()),
        ("fps", format!("{}", about.fps)),
        ("dt", format!("{}", about.dt)),
        ("t_obs", to.to_string()),
        ("t_pred", tp.to_string()),
        ("n_max", n.to_string()),
        ("features", f.to_string()),
        ("min_scored", about.min_scored.to_string()),
        ("split_rule", about.split_rule.to_owned()),
        ("feature_rule", about.feature_rule.to_owned()),
        ("windows", w.to_string()),
        ("dropped_agents", e.dropped_agents.to_string()),
        ("dropped_scored", e.dropped_scored.to_string()),
        (
            "window_keys",
            serde_json::to_string(&keys).unwrap_or_default(),
        ),
    ]
    .into_iter()
    .chain(extra.iter().cloned())
    .map(|(k, v)| (k.to_owned(), v))
    .collect();
    write_tensors(
        path,
        &[
            ("window", &[w, n, to, f], &e.window),
            ("mask", &[w, n, to], &e.mask),
            ("future", &[w, n, tp, f], &e.future),
            ("future_mask", &[w, n, tp], &e.future_mask),
            ("scored", &[w, n], &e.scored),
        ],
        Some(&meta),
    )
}
