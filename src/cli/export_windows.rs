//! `streetcross export-windows`: the L-CAS, DUT or simulated windows of one
//! split as f32 tensors for a trainer
//! ([`streetcross::eval::datasets::write_export`],
//! [`streetcross::eval::scenarios::write_scenario_export`]).

use std::path::Path;

use super::args::Args;
use super::error::{CliError, Result};
use super::eval::{dataset_option, shared_data_dir, split_option};
use streetcross::eval::datasets::{self, Split};
use streetcross::eval::scenarios::{self, ScenarioSet};

/// Runs `export-windows`.
pub fn export_windows(mut args: Args) -> Result<()> {
    let name = args.req("dataset")?;
    if name == "scenarios" {
        return export_scenarios(args);
    }
    let dataset = dataset_option(&name)?;
    let split = split_option(&args.req("split")?, &Split::ALL)?;
    let out = args.req("out")?;
    let p = dataset.protocol();
    let n_max: usize = args.parsed("n-max", p.n_max)?;
    let data = args.opt("data");
    args.finish()?;
    if let Some(extra) = args.positionals().first() {
        return Err(CliError::Usage(format!("unexpected argument {extra:?}")));
    }
    if n_max == 0 {
        return Err(CliError::Usage("--n-max must be at least 1".into()));
    }
    let data = shared_data_dir(data, dataset)?;
    let windows = datasets::dataset_windows(dataset, &data, split)?;
    let e = datasets::write_export(Path::new(&out), dataset, split, &windows, n_max)?;
    let agents: usize = e.mask.chunks(e.t_obs).filter(|m| m.contains(&1.0)).count();
    let scored = e.scored.iter().filter(|&&s| s == 1.0).count();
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
    if e.dropped_agents > 0 {
        eprintln!(
            "warning: {} agents ({} of them scored) did not fit into {} slots and are not in the file",
            e.dropped_agents, e.dropped_scored, e.n_max
        );
    } else {
        println!("dropped agents: 0");
    }
    Ok(())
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
    args.finish()?;
    if let Some(extra) = args.positionals().first() {
        return Err(CliError::Usage(format!("unexpected argument {extra:?}")));
    }
    if n_max == 0 {
        return Err(CliError::Usage("--n-max must be at least 1".into()));
    }
    let set = ScenarioSet::open(&data, split)?;
    let windows = scenarios::scenario_windows(&set)?;
    let e = scenarios::write_scenario_export(Path::new(&out), &set, &windows, n_max)?;
    let agents: usize = e.mask.chunks(e.t_obs).filter(|m| m.contains(&1.0)).count();
    let scored = e.scored.iter().filter(|&&s| s == 1.0).count();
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
    if e.dropped_agents > 0 {
        eprintln!(
            "warning: {} agents ({} of them scored) did not fit into {} slots and are not in the file",
            e.dropped_agents, e.dropped_scored, e.n_max
        );
    } else {
        println!("dropped agents: 0");
    }
    Ok(())
}
