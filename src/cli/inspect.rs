//! `streetcross inspect`: what a weight file holds.

use std::path::Path;

use super::args::Args;
use super::error::{CliError, Result};
use serde_json::{Value, json};
use streetcross::Isa;
use streetcross::io::weights::WeightFile;
use streetcross::kernels::ThreadPool;
use streetcross::kernels::algorithm::{Conv1dAlgorithm, Conv3x3Algorithm};
use streetcross::kernels::calibrate::{LayerChoice, Selection};
use streetcross::nets::config::Frame;
use streetcross::nets::{Network, forest};

pub fn inspect(mut args: Args) -> Result<()> {
    let as_json = args.switch("json");
    let calibrate = args.switch("calibrate");
    let (threads, batch, agents, isa) = if calibrate {
        let threads = super::threads_option(&mut args)?;
        let batch: usize = args.parsed("batch", 1)?;
        let agents: Option<usize> = args.parsed_opt("agents")?;
        (threads, batch.max(1), agents, super::isa_option(&mut args)?)
    } else {
        (1, 1, None, Isa::Scalar)
    };
    args.finish()?;
    let [path] = args.positionals() else {
        return Err(CliError::Usage("inspect takes one weight file".into()));
    };
    let file = WeightFile::open(Path::new(path))?;
    // Building the network checks the config against the tensors.
    let mut net = Network::from_weights(&file, isa)?;
    let mut calibration = None;
    if calibrate {
        // Rebuilt with every conv algorithm timed on this CPU; an
        // agent-frame IA-TCNN at half its slots unless --agents says.
        let n_max = net.ia_tcnn().map_or(1, |t| t.config().n_max);
        let agents = agents.unwrap_or(n_max.div_ceil(2)).max(1);
        let pool = ThreadPool::new(threads)?;
        let selection = Selection::Measure {
            pool: &pool,
            batch,
            agents,
        };
        net = Network::from_weights_with(&file, isa, selection)?;
        calibration = Some((calibration_rows(&net), agents));
    }
    let macs = match &net {
        Network::IaTcnn(n) => n.macs_per_scene(),
        Network::Attenet(n) => (n.macs_per_image(), n.macs_per_image()),
        Network::Arcp(n) => {
            let t = n.tcnn().map_or((0, 0), |t| t.macs_per_scene());
            let a = n.attenet().map_or(0, |a| a.macs_per_image());
            (t.0 + a, t.1 + a)
        }
        Network::Ncp(n) => {
            let (t, a) = (n.tcnn().macs_per_scene(), n.attenet().macs_per_image());
            (t.0 + a, t.1 + a)
        }
        Network::Forest(_) => (0, 0),
    };
    let algorithms = net.ia_tcnn().map_or(Vec::new(), |t| t.conv_algorithms());
    // The IA-TCNN's frame, with its defaults filled in (a file may leave
    // them out).
    let tcnn = net.ia_tcnn().map(|t| t.config());
    let agent = tcnn.filter(|c| c.frame == Frame::Agent);
    let tensors: Vec<Value> = file
        .infos()
        .iter()
        .map(|t| json!({"name": t.name, "dtype": t.dtype, "shape": t.shape}))
        .collect();
    if as_json {
        let mut out = json!({
            "file": path,
            "network": net.name(),
            "config": Value::Object(file.config().clone()),
            "tensors": tensors,
            "parameters": file.parameter_count(),
            "bytes": file.file_bytes(),
            "macs_per_scene": macs.0,
            "macs_per_scene_dense": macs.1,
            "conv_algorithms": algorithms,
        });
        if let Some((rows, agents)) = &calibration {
            out["calibration"] = json!({
                "isa": isa.name(),
                "threads": threads,
                "batch": batch,
                "agents": agents,
                "layers": rows.iter().map(CalibrationRow::to_json).collect::<Vec<_>>(),
            });
        }
        if let Some(c) = tcnn {
            out["frame"] = c.frame.name().into();
        }
        match &net {
            Network::Ncp(n) => {
                out["classifier_inputs"] = n.input_len().into();
                out["hidden"] = n.config().hidden.into();
            }
            Network::Forest(f) => {
                out["trees"] = f.trees().into();
                out["nodes"] = f.nodes().into();
                out["leaves"] = f.leaves().into();
                out["depth"] = f.depth().into();
                out["features"] = f.feature_count().into();
                out["feature_names"] = forest::feature_names(f.features()).into();
            }
            _ => {}
        }
        if let Some(c) = agent {
            out["neighbours"] = c.neighbours.into();
            out["heading_min_step"] = f64::from(c.heading_min_step).into();
        }
        println!("{}", serde_json::to_string_pretty(&out).unwrap_or_default());
        return Ok(());
    }
    println!("{path}: {} network", net.name());
    println!("config:");
    for (k, v) in file.config() {
        println!("  {k:<16} {v}");
    }
    println!("tensors:");
    for t in file.infos() {
        println!("  {:<28} {:<5} {:?}", t.name, t.dtype, t.shape);
    }
    println!(
        "parameters: {} ({:.2} M), file size {:.2} MiB",
        file.parameter_count(),
        file.parameter_count() as f64 / 1e6,
        file.file_bytes() as f64 / (1024.0 * 1024.0)
    );
    if let Some(c) = agent {
        println!(
            "IA-TCNN frame: agent, one sequence per agent with a valid frame: itself and its {} nearest neighbours in its own frame (heading from its last step when >= {} m)",
            c.neighbours, c.heading_min_step
        );
    }
    if !algorithms.is_empty() && calibration.is_none() {
        println!("IA-TCNN conv layers run: {}", algorithms.join(", "));
    }
    if let Some((rows, agents)) = &calibration {
        let agent_frame = agent.is_some();
        print_calibration(rows, isa, threads, batch, agent_frame.then_some(*agents));
    }
    let per = if agent.is_some() { "agent" } else { "scene" };
    match &net {
        Network::Ncp(n) => println!(
            "NCP classifier: {} inputs (light probabilities, has_image, G) -> {} -> 2; multiply-adds per input: {} in the sub-networks",
            n.input_len(),
            n.config().hidden,
            macs.0
        ),
        Network::Forest(f) => {
            let c = f.features();
            println!(
                "random forest: {} trees, {} nodes ({} leaves), depth {}, threshold {}",
                f.trees(),
                f.nodes(),
                f.leaves(),
                f.depth(),
                f.config().threshold
            );
            println!(
                "features: {} ({} light probabilities, 3 per tick, {} objects x 13; horizon {} s, margin {} m)",
                f.feature_count(),
                c.light_classes,
                c.objects,
                c.horizon,
                c.margin
            );
        }
        Network::IaTcnn(_) => println!(
            "multiply-adds per {per}: {} computed, {} for a dense causal conv ({:.1}% fewer: padding taps and empty prediction frames skipped, Toom-Cook's block products)",
            macs.0,
            macs.1,
            100.0 * (1.0 - macs.0 as f64 / macs.1 as f64)
        ),
        Network::Attenet(_) | Network::Arcp(_) => println!(
            "multiply-adds per input: {} ({:.2} GFLOP; ARCP's fusion layers not counted)",
            macs.0,
            2.0 * macs.0 as f64 / 1e9
        ),
    }
    Ok(())
}

/// One conv layer's algorithm choice as `inspect --calibrate` shows it.
struct CalibrationRow {
    layer: String,
    by_rule: &'static str,
    chosen: &'static str,
    /// `(algorithm, median µs)`, every candidate timed.
    timings: Vec<(&'static str, f64)>,
}

impl CalibrationRow {
    fn new<A: Copy + PartialEq>(
        layer: String,
        c: &LayerChoice<A>,
        name: fn(A) -> &'static str,
    ) -> Self {
        CalibrationRow {
            layer,
            by_rule: name(c.by_rule),
            chosen: name(c.chosen),
            timings: c
                .timings
                .iter()
                .map(|t| (name(t.algorithm), t.median_us))
                .collect(),
        }
    }

    fn to_json(&self) -> Value {
        let timings: serde_json::Map<String, Value> = self
            .timings
            .iter()
            .map(|&(a, us)| (a.to_string(), json!(us)))
            .collect();
        json!({
            "layer": self.layer,
            "by_rule": self.by_rule,
            "chosen": self.chosen,
            "median_us": timings,
        })
    }
}

/// Every conv layer whose algorithm is chosen at load: IA-TCNN's causal
/// convs and AtteNet's 3x3 convs, of the network or its sub-networks.
fn calibration_rows(net: &Network) -> Vec<CalibrationRow> {
    let mut rows = Vec::new();
    if let Some(t) = net.ia_tcnn() {
        for (i, c) in t.conv_choices().iter().enumerate() {
            rows.push(CalibrationRow::new(
                format!("ia_tcnn conv {i}"),
                c,
                Conv1dAlgorithm::name,
            ));
        }
    }
    if let Some(a) = net.attenet() {
        for (unit, c) in a.conv3x3_choices() {
            rows.push(CalibrationRow::new(
                format!("attenet {unit}.conv2"),
                c,
                Conv3x3Algorithm::name,
            ));
        }
    }
    rows
}

fn print_calibration(
    rows: &[CalibrationRow],
    isa: Isa,
    threads: usize,
    batch: usize,
    agents: Option<usize>,
) {
    let agents = agents.map_or(String::new(), |a| format!(", {a} agents a window"));
    println!(
        "conv algorithms timed on this CPU ({} path, {threads} thread(s), batch {batch}{agents}; median µs of 9 calls; the rule's pick is kept unless another is 5% faster):",
        isa.name()
    );
    if rows.is_empty() {
        println!("  (no conv layer with a choice)");
    }
    for r in rows {
        let times: Vec<String> = r
            .timings
            .iter()
            .map(|(a, us)| format!("{a} {us:.1}"))
            .collect();
        let note = if r.chosen == r.by_rule {
            "= rule"
        } else {
            "rule: "
        };
        let rule = if r.chosen == r.by_rule { "" } else { r.by_rule };
        println!(
            "  {:<28} {:<14} ({note}{rule})  {}",
            r.layer,
            r.chosen,
            times.join(", ")
        );
    }
}
