//! The ETH/UCY evaluation protocol of Social GAN
//! (`docs/contract.md#evaluation-protocol`): a source of windows for the
//! trajectory evaluator ([`crate::eval::trajectory`]), which scores them.
//!
//! # Windows
//! Per file (one [`TrackTable`]), take the sorted distinct frame times;
//! every run of [`WINDOW_FRAMES`] (20) consecutive distinct frames, stride 1,
//! is a candidate window: [`T_OBS`] (8) observed frames, then [`T_PRED`]
//! (12) predicted ones. Frame ids are not required to be evenly spaced (the
//! files have gaps where nobody was annotated); the k-th predicted step is
//! compared with the k-th future distinct frame, as Social GAN does.
//! - An agent is *scored* if it has a row in all 20 frames.
//! - Every agent with a row in any of the 8 observed frames feeds the input.
//! - A window is kept only if at least `min_scored` agents are scored. The
//!   protocol, which every evaluation uses, is [`MIN_SCORED`] (2); a trainer
//!   may ask for fewer ([`windows_of`], [`load_scene`]): `min_scored` 0 keeps
//!   every window, each of which has an observed agent, since a frame is
//!   only there where some row is (`streetcross export-windows --dataset
//!   eth_ucy --min-scored 0`, [`write_export`]).
//!
//! On the shipped test files this gives the data README's reference counts:
//! eth 70, hotel 301, univ 947, zara1 602, zara2 921 windows.
//!
//! # Metrics
//! Per scored agent, with `d_k` the Euclidean distance between the
//! predicted mean and the truth at step k (1..=12): ADE = mean of `d_k`,
//! FDE = `d_12`, and the paper's squared-error variant `ade_sq` = mean of
//! `d_k^2` (m², the paper calls it a mean squared error; reported as an extra,
//! clearly labelled figure). A scene's figures are the means over all its
//! scored agents, pooled over windows and files.
//!
//! A scored agent that did not fit into the model's `N_max` slots cannot be
//! scored: it is counted in
//! [`TrajectoryResult::unscored_dropped`](crate::eval::trajectory::TrajectoryResult::unscored_dropped) and left out
//! of the means, never silently.
//!
//! Models that predict a distribution are also scored by `minADE_20`,
//! `minFDE_20`, NLL and calibration on the same agents ([`crate::eval::prob`]); a
//! scene's figures are again means over its scored agents (NLL and
//! calibration over agents and steps).
//!
//! # Time step
//! Every model works in *annotated-frame steps*. A file's frame step is the
//! most common difference between its consecutive distinct frame ids
//! ([`most_common_step`]; 10 in every shipped file), or the one the caller
//! gives ([`load_scene`], `--frame-step`). Times are then
//! `frame / step * FRAME_DT` seconds, [`FRAME_DT`] = 0.4 s being the
//! protocol's 2.5 annotated frames per second: with step 10 that is the
//! usual `frame / 25`. So a file whose ids step by 5 and the same file with
//! ids doubled give exactly the same windows, times and figures, for CV as
//! for IA-TCNN (which only sees the frame order).
//!
//! # Baselines
//! [`Model`] holds the baselines of record ([`crate::nets::baselines`]):
//! `cv`, `cv-k` (k chosen on the training split by ADE, [`fit_cv`]),
//! `cv-gauss` (sigma `a * step`, `a` fitted on the training split by
//! maximum likelihood, [`fit_cv`]) and `cv-s` (Schoeller et al. 2020). A
//! baseline gets as many slots as the window has agents, so it never drops
//! one. For a scene S the training split is `<dir>/S/train/` of the
//! Social-GAN layout (never the test files).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};
use crate::eval::data::Split;
use crate::eval::datasets::{
    ExportedWindows, WindowFileProtocol, window_tensors, write_window_file,
};
use crate::eval::trajectory::{
    self, AgentTruth, CvFit, EvalSpec, Evaluated, Model, State, TrajectoryResult, TrajectoryWindow,
};
use crate::io::tracks::{TrackTable, most_common_step, read_social_gan};
use crate::scene::Profile;

/// The five leave-one-scene-out test scenes, in the usual table order.
pub const SCENES: [&str; 5] = ["eth", "hotel", "univ", "zara1", "zara2"];

/// Observed frames per window.
pub const T_OBS: usize = 8;

/// Predicted (scored) frames per window.
pub const T_PRED: usize = 12;

/// Frames per window, observed and predicted.
pub const WINDOW_FRAMES: usize = T_OBS + T_PRED;

/// The protocol's fewest scored agents of a kept window: every evaluation
/// cuts its windows with it.
pub const MIN_SCORED: usize = 2;

/// Seconds between annotated frames (2.5 fps).
pub const FRAME_DT: f32 = 0.4;

/// Annotated frames per second of the protocol: one frame step is
/// [`FRAME_DT`].
pub const ANNOTATED_FPS: f64 = 2.5;

/// The frame step assumed for a file with fewer than two distinct frames
/// (it has no window anyway): the Social-GAN files' 10.
pub const DEFAULT_FRAME_STEP: u64 = 10;

/// The protocol's windows of scene (or any name) `scene`: `xy` profile,
/// [`T_OBS`] observed and [`T_PRED`] predicted frames [`FRAME_DT`] apart.
pub fn spec(scene: &str) -> EvalSpec {
    EvalSpec {
        evaluated: Evaluated::Scene(scene.to_owned()),
        profile: Profile::Xy,
        t_obs: T_OBS,
        t_pred: T_PRED,
        dt: f64::from(FRAME_DT),
    }
}

/// The windows of one file ([module docs](self)) with at least
/// `min_scored` scored agents (0: all of them), in frame order, all of
/// `split`: the evaluation windows with [`MIN_SCORED`].
/// Keys: `<file name> frame index <i>`, `i` the index of the window's first
/// frame among the file's distinct frames. Agents have positions only (`v`
/// and `yaw` 0).
pub fn windows_of(table: &TrackTable, split: Split, min_scored: usize) -> Vec<TrajectoryWindow> {
    let times = table.times();
    if times.len() < WINDOW_FRAMES {
        return Vec::new();
    }
    let mut by_frame: Vec<Vec<usize>> = vec![Vec::new(); times.len()];
    for (i, r) in table.rows.iter().enumerate() {
        if let Ok(f) = times.binary_search_by(|t| t.total_cmp(&r.t)) {
            by_frame[f].push(i);
        }
    }
    let rows = &table.rows;
    let file = Path::new(&table.source).file_name().map_or_else(
        || table.source.clone(),
        |f| f.to_string_lossy().into_owned(),
    );
    let mut out = Vec::new();
    // Per track: (frames with a row so far, last frame counted).
    let mut seen: HashMap<u64, (usize, usize)> = HashMap::new();
    for start in 0..=times.len() - WINDOW_FRAMES {
        seen.clear();
        for (f, frame) in by_frame.iter().enumerate().skip(start).take(WINDOW_FRAMES) {
            for &i in frame {
                let e = seen
                    .entry(rows[i].detection.track_id)
                    .or_insert((0, usize::MAX));
                if e.1 != f {
                    *e = (e.0 + 1, f);
                }
            }
        }
        let scored = seen.values().filter(|(n, _)| *n == WINDOW_FRAMES).count();
        if scored < min_scored {
            continue;
        }
        let mut obs: Vec<usize> = by_frame[start..start + T_OBS].concat();
        obs.sort_unstable();
        // Every agent of the observed frames, by id, with its first class.
        let mut ids: Vec<(u64, usize)> = obs
            .iter()
            .map(|&i| (rows[i].detection.track_id, i))
            .collect();
        ids.sort_unstable();
        ids.dedup_by_key(|e| e.0);
        let agents = ids
            .into_iter()
            .map(|(id, first)| AgentTruth {
                track_id: id,
                class: rows[first].detection.class,
                scored: seen.get(&id).is_some_and(|(n, _)| *n == WINDOW_FRAMES),
                future: (start + T_OBS..start + WINDOW_FRAMES)
                    .map(|f| {
                        by_frame[f]
                            .iter()
                            .map(|&i| &rows[i])
                            .find(|r| r.detection.track_id == id)
                            .map(|r| State {
                                x: r.detection.x,
                                y: r.detection.y,
                                v: 0.0,
                                yaw: 0.0,
                            })
                    })
                    .collect(),
            })
            .collect();
        out.push(TrajectoryWindow {
            split,
            key: format!("{file} frame index {start}"),
            t_obs: T_OBS,
            frame_times: times[start..start + WINDOW_FRAMES].to_vec(),
            observed: obs.iter().map(|&i| rows[i]).collect(),
            agents,
        });
    }
    out
}

/// The evaluation windows of one test file: [`windows_of`] with
/// [`Split::Test`] and [`MIN_SCORED`].
pub fn windows(table: &TrackTable) -> Vec<TrajectoryWindow> {
    windows_of(table, Split::Test, MIN_SCORED)
}

/// The test files of `scene`: every regular file in `<data_dir>/<scene>/test/`
/// whose name does not start with `.`, sorted by name.
pub fn test_files(data_dir: &Path, scene: &str) -> Result<Vec<PathBuf>> {
    split_files(data_dir, scene, "test")
}

/// The files of one part (`train`, `val` or `test`) of `scene`: every
/// regular file in `<data_dir>/<scene>/<part>/` whose name does not start
/// with `.`, sorted by name. A missing or empty folder is an error naming it.
pub fn split_files(data_dir: &Path, scene: &str, part: &str) -> Result<Vec<PathBuf>> {
    let dir = data_dir.join(scene).join(part);
    let read = std::fs::read_dir(&dir).map_err(|e| Error::io(&dir, e))?;
    let mut files = Vec::new();
    for entry in read {
        let entry = entry.map_err(|e| Error::io(&dir, e))?;
        let path = entry.path();
        let hidden = entry.file_name().to_string_lossy().starts_with('.');
        if !hidden && path.is_file() {
            files.push(path);
        }
    }
    if files.is_empty() {
        return Err(Error::invalid(
            dir.display().to_string(),
            format!("no {part} files in this folder"),
        ));
    }
    files.sort();
    Ok(files)
}

/// Reads one Social-GAN file on the protocol's clock: `t = frame / step *
/// FRAME_DT` with `step` = `frame_step` if given, else the file's most
/// common difference between consecutive distinct frame ids
/// ([`DEFAULT_FRAME_STEP`] with fewer than two frames). Returns the table
/// and the step used.
pub fn read_scene_file(path: &Path, frame_step: Option<u64>) -> Result<(TrackTable, u64)> {
    if frame_step == Some(0) {
        return Err(Error::invalid(
            path.display().to_string(),
            "the frame step must be at least 1",
        ));
    }
    // One frame per second: t is the frame id itself, exactly.
    let mut table = read_social_gan(path, 1.0)?;
    let step = frame_step
        .or_else(|| most_common_step(table.rows.iter().map(|r| r.t as u64)))
        .unwrap_or(DEFAULT_FRAME_STEP);
    // frame / (step * 2.5): for step 10 exactly the frame / 25 of the
    // Social-GAN reader, and the same number for ids scaled with the step.
    let per_second = step as f64 * ANNOTATED_FPS;
    for r in &mut table.rows {
        r.t /= per_second;
    }
    Ok((table, step))
}

/// The windows of one part of a scene, with the frame step of each file.
#[derive(Clone, Debug, PartialEq)]
pub struct SceneData {
    /// [`windows_of`] every file, file by file (with the `min_scored` of
    /// [`load_scene`]).
    pub windows: Vec<TrajectoryWindow>,
    /// Every file read, with the frame step used for it.
    pub files: Vec<(PathBuf, u64)>,
}

impl SceneData {
    /// The frame step of the files when they all share one.
    pub fn frame_step(&self) -> Option<u64> {
        let first = self.files.first()?.1;
        self.files.iter().all(|f| f.1 == first).then_some(first)
    }
}

/// Reads `<data_dir>/<scene>/<part>/` ([`split_files`]) file by file with
/// [`read_scene_file`] and cuts [`windows_of`] each with `min_scored`
/// ([`MIN_SCORED`] for an evaluation; split `train`, `val` or `test` by
/// `part`; any other part is marked test).
pub fn load_scene(
    data_dir: &Path,
    scene: &str,
    part: &str,
    frame_step: Option<u64>,
    min_scored: usize,
) -> Result<SceneData> {
    let split = Split::from_name(part).unwrap_or(Split::Test);
    let mut out = SceneData {
        windows: Vec::new(),
        files: Vec::new(),
    };
    for path in split_files(data_dir, scene, part)? {
        let (table, step) = read_scene_file(&path, frame_step)?;
        out.windows.extend(windows_of(&table, split, min_scored));
        out.files.push((path, step));
    }
    Ok(out)
}

/// The evaluation windows of a scene's test set: [`windows`] of every
/// [`test_files`] file, file by file, each on its own frame step.
pub fn scene_windows(data_dir: &Path, scene: &str) -> Result<Vec<TrajectoryWindow>> {
    Ok(load_scene(data_dir, scene, "test", None, MIN_SCORED)?.windows)
}

/// Evaluates `model` on the test set of `scene` under `data_dir`
/// (`<data_dir>/<scene>/test/*`, each file on its own frame step).
/// `threads` runs IA-TCNN (the baselines are single-threaded);
/// `progress(done, total)` is called with the number of windows done after
/// every batch.
pub fn evaluate(
    scene: &str,
    data_dir: &Path,
    model: Model<'_>,
    threads: usize,
    progress: impl FnMut(usize, usize),
) -> Result<TrajectoryResult> {
    let data = load_scene(data_dir, scene, "test", None, MIN_SCORED)?;
    if data.windows.is_empty() {
        return Err(Error::invalid(
            data_dir.join(scene).join("test").display().to_string(),
            "no evaluation windows (20 frames with at least 2 agents in all of them)",
        ));
    }
    let mut r = evaluate_windows(scene, &data.windows, model, threads, progress)?;
    r.frame_step = data.frame_step();
    Ok(r)
}

/// [`evaluate`] on given windows (at least one); `scene` only names the
/// result. A baseline must predict [`T_PRED`] steps [`FRAME_DT`] apart; a
/// network must be of the `xy` profile with [`T_OBS`] and [`T_PRED`].
pub fn evaluate_windows(
    scene: &str,
    windows: &[TrajectoryWindow],
    model: Model<'_>,
    threads: usize,
    progress: impl FnMut(usize, usize),
) -> Result<TrajectoryResult> {
    trajectory::evaluate(&spec(scene), windows, model, threads, progress)
}

/// Fits `cv-k` and `cv-gauss` ([`CvFit`]) on ETH/UCY windows (a scene's
/// training split: [`load_scene`] with part `train` and [`MIN_SCORED`]), with the protocol's
/// CV ([`T_PRED`] steps, [`FRAME_DT`]).
pub fn fit_cv(windows: &[TrajectoryWindow], what: &str) -> Result<CvFit> {
    trajectory::fit_cv(windows, T_PRED, f64::from(FRAME_DT), what)
}

/// The split rule of exported ETH/UCY windows, in words (written to the
/// file by [`write_export`]).
pub const SPLIT_RULE: &str = "Social-GAN leave-one-scene-out layout: the files of \
    <scene>/<split>/, sorted by name, file by file; per file every run of 20 consecutive \
    distinct frame ids, stride 1 (8 observed, 12 predicted); a window is kept with at least \
    min_scored agents present in all 20 frames (the evaluation protocol: min_scored 2; 0 keeps \
    every window)";

/// The feature rule of exported ETH/UCY windows, in words.
pub const FEATURE_RULE: &str = "x, y in metres as in the file; time = frame id / frame step \
    * 0.4 s, the frame step being each file's most common difference between consecutive \
    distinct frame ids";

/// Writes the windows of `data` (part `split` of `scene`, cut by
/// [`load_scene`] with `min_scored`) to a safetensors file in the layout of
/// [`write_export`](crate::eval::datasets::write_export): the same tensors,
/// `dataset` `eth_ucy`, profile `xy`, 2.5 fps, [`T_OBS`] and [`T_PRED`],
/// [`SPLIT_RULE`], [`FEATURE_RULE`], plus `scene`, `files` (the files read,
/// relative to the data folder, as a JSON list) and `frame_steps` (each
/// file's frame step, a JSON list in the same order). Zero windows is an
/// error.
pub fn write_export(
    path: &Path,
    scene: &str,
    split: Split,
    data: &SceneData,
    min_scored: usize,
    n_max: usize,
) -> Result<ExportedWindows> {
    if data.windows.is_empty() {
        return Err(Error::invalid(
            format!("eth_ucy {scene} {split}"),
            format!("no windows to export (min_scored {min_scored})"),
        ));
    }
    let e = window_tensors(Profile::Xy, T_OBS, T_PRED, &data.windows, n_max)?;
    let about = WindowFileProtocol {
        dataset: "eth_ucy",
        split,
        profile: Profile::Xy,
        fps: ANNOTATED_FPS,
        dt: 1.0 / ANNOTATED_FPS,
        min_scored,
        split_rule: SPLIT_RULE,
        feature_rule: FEATURE_RULE,
    };
    let files: Vec<String> = data
        .files
        .iter()
        .map(|(p, _)| {
            let name = p.file_name().map_or_else(
                || p.display().to_string(),
                |f| f.to_string_lossy().into_owned(),
            );
            format!("{scene}/{}/{name}", split.name())
        })
        .collect();
    let steps: Vec<u64> = data.files.iter().map(|f| f.1).collect();
    let extra = [
        ("scene", scene.to_owned()),
        ("files", serde_json::to_string(&files).unwrap_or_default()),
        (
            "frame_steps",
            serde_json::to_string(&steps).unwrap_or_default(),
        ),
    ];
    write_window_file(path, &about, &data.windows, &e, &extra)?;
    Ok(e)
}
