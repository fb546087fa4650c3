//! `streetcross export-windows`: the ETH/UCY, L-CAS, DUT or simulated
//! windows of one split as f32 tensors for a trainer
//! ([`streetcross::eval::eth_ucy::write_export`],
//! [`streetcross::eval::datasets::write_export`],
//! [`streetcross::eval::scenarios::write_scenario_export`]).

use std::path::{Path, PathBuf};

use super::args::Args;
use super::error::{CliError, Result};
use super::eval::{DEFAULT_DATA, SHARED_ETH_UCY, shared_data_dir, split_option};
use streetcross::Error;
use streetcross::eval::datasets::{self, Dataset, ExportedWindows, Split};
use streetcross::eval::eth_ucy::{self, MIN_SCORED, SCENES, T_OBS, T_PRED};
use streetcross::eval::scenarios::{self, ScenarioSet};

/// Runs `export-windows`.
pub fn export_windows(mut args: Args) -> Result<()> {
    let name = args.req("dataset")?;
    if name == "eth_ucy" {
        return export_eth_ucy(args);
    }
    let dataset = Dataset::from_name(&name);
    if dataset.is_none() && name != "scenarios" {
        return Err(CliError::Usage(format!(
            "--dataset {name:?}: expected eth_ucy, lcas, dut or scenarios"
        )));
    }
    // Options of the ETH/UCY export only: an error, not "unknown option".
    for only in ["scene", "min-scored"] {
        if args.opt(only).is_some() {
            return Err(CliError::Usage(format!(
                "--{only} is for --dataset eth_ucy; {name} has fixed train/val/test splits"
            )));
        }
    }
    let Some(dataset) = dataset else {
        return export_scenarios(args);
    };
    let split = split_option(&args.req("split")?, &Split::ALL)?;
    let out = args.req("out")?;
    let p = dataset.protocol();
    let n_max: usize = args.parsed("n-max", p.n_max)?;
    let data = args.opt("data");
    finish_options(&args, n_max)?;
    let data = shared_data_dir(data, dataset)?;
    let windows = datasets::dataset_windows(dataset, &data, split)?;
    let e = datasets::write_export(Path::new(&out), dataset, split, &windows, n_max)?;
    let (agents, scored) = slot_counts(&e);
    println!(
        "{out}: {dataset} {split}: {} windows, N_max {}, T_obs {}, T_pred {}, F {} \
         ({} profile, {:.4} fps); {agents} agent slots, {scored} scored",
        e.windows,
        e.n_max,
        e.t_obs,
        e.t_pred,
        e.features,
        p.profile.name(),
        p.fps
    );
    report_dropped(&e);
    Ok(())
}

/// `export-windows --dataset eth_ucy --scene S`: the windows of
/// `<data>/<scene>/<split>/`, cut with `--min-scored` (default the
/// protocol's [`MIN_SCORED`]).
fn export_eth_ucy(mut args: Args) -> Result<()> {
    let scene = args.opt("scene").ok_or_else(|| {
        CliError::Usage(format!(
            "--dataset eth_ucy needs --scene {} (the held-out scene whose \
             <scene>/<split>/ files are exported)",
            SCENES.join("|")
        ))
    })?;
    if !SCENES.contains(&scene.as_str()) {
        return Err(CliError::Usage(format!(
            "--scene {scene:?}: expected one of {}",
            SCENES.join(", ")
        )));
    }
    let split = split_option(&args.req("split")?, &Split::ALL)?;
    let out = args.req("out")?;
    let n_max: usize = args.parsed("n-max", ETH_UCY_N_MAX)?;
    let min_scored: usize = args.parsed("min-scored", MIN_SCORED)?;
    let data = args.opt("data");
    finish_options(&args, n_max)?;
    let dir = eth_ucy_data_dir(data, &scene, split)?;
    let scene_data = eth_ucy::load_scene(&dir, &scene, split.name(), None, min_scored)?;
    let e = eth_ucy::write_export(
        Path::new(&out),
        &scene,
        split,
        &scene_data,
        min_scored,
        n_max,
    )?;
    let (agents, scored) = slot_counts(&e);
    let step = scene_data.frame_step().map_or_else(
        || "frame steps differ by file".to_owned(),
        |s| format!("frame step {s}"),
    );
    let files = match scene_data.files.len() {
        1 => "1 file".to_owned(),
        n => format!("{n} files"),
    };
    println!(
        "{out}: eth_ucy {scene} {split} ({files} of {}, {step}): {} windows with at least \
         {min_scored} scored, N_max {}, T_obs {T_OBS}, T_pred {T_PRED}, F {} (xy profile, \
         {} fps); {agents} agent slots, {scored} scored",
        dir.join(&scene).join(split.name()).display(),
        e.windows,
        e.n_max,
        e.features,
        eth_ucy::ANNOTATED_FPS
    );
    report_dropped(&e);
    Ok(())
}

/// Agent slots of exported ETH/UCY windows by default (every agent of every
/// window of the shipped splits fits: at most 79).
const ETH_UCY_N_MAX: usize = 80;

/// The folder holding `<scene>/<split>/`: `--data DIR`; else
/// `../shared/data/eth_ucy` from the current folder or the source tree,
/// else the shipped `data/eth_ucy` (test files only).
fn eth_ucy_data_dir(given: Option<String>, scene: &str, split: Split) -> Result<PathBuf> {
    if let Some(dir) = given {
        return Ok(PathBuf::from(dir));
    }
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let candidates = [
        PathBuf::from(SHARED_ETH_UCY),
        root.join(SHARED_ETH_UCY),
        PathBuf::from(DEFAULT_DATA),
        root.join(DEFAULT_DATA),
    ];
    let has = |d: &Path| d.join(scene).join(split.name()).is_dir();
    candidates.into_iter().find(|d| has(d)).ok_or_else(|| {
        Error::invalid(
            format!("{scene}/{split}"),
            format!(
                "found neither in {SHARED_ETH_UCY} nor in {DEFAULT_DATA} (only the test files \
                 are shipped); give --data DIR, a folder with <scene>/{{train,val,test}}/ in \
                 the Social-GAN layout"
            ),
        )
        .into()
    })
}

/// `export-windows --dataset scenarios --data D`.
fn export_scenarios(mut args: Args) -> Result<()> {
    let split = split_option(&args.req("split")?, &Split::ALL)?;
    let out = args.req("out")?;
    let n_max: usize = args.parsed("n-max", scenarios::SCENARIOS_N_MAX)?;
    let Some(data) = args.opt("data") else {
        return Err(CliError::Usage(
            "--dataset scenarios needs --data D (the simulated data set's folder)".into(),
        ));
    };
    finish_options(&args, n_max)?;
    let set = ScenarioSet::open(&data, split)?;
    let windows = scenarios::scenario_windows(&set)?;
    let e = scenarios::write_scenario_export(Path::new(&out), &set, &windows, n_max)?;
    let (agents, scored) = slot_counts(&e);
    println!(
        "{out}: scenarios {split}: {} windows of {} episodes, N_max {}, T_obs {}, T_pred {}, \
         F {} (xy profile, {:.4} fps); {agents} agent slots, {scored} scored",
        e.windows,
        set.episodes.len(),
        e.n_max,
        e.t_obs,
        e.t_pred,
        e.features,
        1.0 / set.info.dt_tracks
    );
    report_dropped(&e);
    Ok(())
}

/// Ends an export's options: none unknown, no stray argument, at least one
/// agent slot.
fn finish_options(args: &Args, n_max: usize) -> Result<()> {
    args.finish()?;
    if let Some(extra) = args.positionals().first() {
        return Err(CliError::Usage(format!("unexpected argument {extra:?}")));
    }
    if n_max == 0 {
        return Err(CliError::Usage("--n-max must be at least 1".into()));
    }
    Ok(())
}

/// Slots holding an agent, and slots of scored agents, over all windows.
fn slot_counts(e: &ExportedWindows) -> (usize, usize) {
    let agents = e.mask.chunks(e.t_obs).filter(|m| m.contains(&1.0)).count();
    let scored = e.scored.iter().filter(|&&s| s == 1.0).count();
    (agents, scored)
}

/// Says how many agents did not fit into the slots (a warning), or that
/// none was dropped.
fn report_dropped(e: &ExportedWindows) {
    if e.dropped_agents > 0 {
        eprintln!(
            "warning: {} agents ({} of them scored) did not fit into {} slots and are not in the file",
            e.dropped_agents, e.dropped_scored, e.n_max
        );
    } else {
        println!("dropped agents: 0");
    }
}
