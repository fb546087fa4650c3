//! `streetcross eval-trajectories`: the ETH/UCY table (Social-GAN protocol)
//! for an IA-TCNN model or the constant-velocity baseline.

use std::io::{IsTerminal, Write};
use std::path::Path;

use super::args::Args;
use serde_json::json;
use streetcross::eval::{self, FRAME_DT, Model, SCENES, SceneResult, T_PRED};
use streetcross::nets::Network;
use streetcross::nets::baselines::ConstantVelocity;
use streetcross::{Error, Result};

/// The shipped copy of the five test scenes.
const DEFAULT_DATA: &str = "data/eth_ucy";

pub fn eval_trajectories(mut args: Args) -> Result<()> {
    let scene = args.req("scene")?;
    let weights = args.opt("weights");
    let model_name = args.opt("model");
    let data = args.opt("data").unwrap_or_else(|| DEFAULT_DATA.into());
    let as_json = args.switch("json");
    let threads = super::threads_option(&mut args)?;
    let isa = super::isa_option(&mut args)?;
    args.finish()?;
    if let Some(extra) = args.positionals().first() {
        return Err(Error::Usage(format!("unexpected argument {extra:?}")));
    }

    let scenes: Vec<&str> = match scene.as_str() {
        "all" => SCENES.to_vec(),
        s if SCENES.contains(&s) => vec![s],
        other => {
            return Err(Error::Usage(format!(
                "--scene {other:?}: expected one of {}, or all",
                SCENES.join(", ")
            )));
        }
    };
    let net;
    let model = match (weights, model_name) {
        (Some(_), Some(_)) => {
            return Err(Error::Usage("give --weights or --model, not both".into()));
        }
        (None, None) => return Err(Error::Usage("missing --weights W or --model cv".into())),
        (None, Some(m)) if m == "cv" => Model::Cv(ConstantVelocity::new(T_PRED, FRAME_DT)?),
        (None, Some(m)) => {
            return Err(Error::Usage(format!(
                "--model {m:?}: the only built-in model is cv"
            )));
        }
        (Some(w), None) => {
            net = match Network::load(&w, isa)? {
                Network::IaTcnn(n) => n,
                Network::Attenet(_) | Network::Arcp(_) => {
                    return Err(Error::Usage(format!(
                        "{w} is not an IA-TCNN model: eval-trajectories takes ia_tcnn weights"
                    )));
                }
            };
            Model::IaTcnn(&net)
        }
    };

    let data = Path::new(&data);
    let show_progress = std::io::stderr().is_terminal();
    let mut results = Vec::new();
    if !as_json {
        println!(
            "{:<8} {:<12} {:>8} {:>8} {:>8} {:>8} {:>8}",
            "scene", "model", "windows", "agents", "ADE", "FDE", "ADE_sq"
        );
    }
    for scene in scenes {
        let progress = |done: usize, total: usize| {
            if show_progress {
                eprint!("\r{scene}: {done}/{total} windows");
                let _ = std::io::stderr().flush();
            }
        };
        let result = eval::evaluate(scene, data, model, threads, progress);
        if show_progress {
            eprint!("\r\x1b[K");
        }
        let r = result?;
        if r.unscored_dropped > 0 {
            eprintln!(
                "warning: {scene}: {} scored agents did not fit into N_max slots and are left out",
                r.unscored_dropped
            );
        }
        print_row(&r, as_json);
        results.push(r);
    }
    if results.len() > 1
        && let Some(avg) = eval::average(&results)
    {
        print_row(&avg, as_json);
    }
    Ok(())
}

fn print_row(r: &SceneResult, as_json: bool) {
    if as_json {
        let doc = json!({
            "scene": r.scene,
            "model": r.model,
            "windows": r.windows,
            "agents": r.agents,
            "ade": r.ade,
            "fde": r.fde,
            "ade_sq": r.ade_sq,
            "unscored_dropped": r.unscored_dropped,
        });
        println!("{doc}");
    } else {
        println!(
            "{:<8} {:<12} {:>8} {:>8} {:>8.3} {:>8.3} {:>8.3}",
            r.scene, r.model, r.windows, r.agents, r.ade, r.fde, r.ade_sq
        );
    }
}
