//! `streetcross eval-crossing`: a crossing method scored against the
//! ground-truth labels of [`streetcross::eval::crossing`], on the DUT
//! crossing benchmark or on a track file with a corridor given here. The
//! library labels and scores; this file reads options, prints the table
//! or JSON and draws the confusion picture.

use std::path::{Path, PathBuf};

use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use serde_json::json;

use super::args::Args;
use super::decide::read_tracks;
use super::error::{CliError, Result};
use super::eval::{shared_data_dir, split_option};
use super::plot::{draw_err, png_bytes, register_builtin_font, write_png};
use super::with_progress;
use streetcross::Isa;
use streetcross::crossing::LightState;
use streetcross::crossing::{CrossingPredictor, Safety};
use streetcross::eval::crossing::{
    Benchmark, Confusion, CrossingMethod, CrossingResult, CrossingRule, DEFAULT_CORRIDOR_WIDTH,
    DEFAULT_MARGIN, DEFAULT_SPEED, PredictThenRule, Truth, choose_sigma_k, confusion_by_kind,
    dut_benchmark, evaluate, evaluate_calls, track_benchmark,
};
use streetcross::eval::datasets::{Dataset, Split};
use streetcross::eval::scenarios::{
    ArcpDecision, ForestDecision, LightProbs, LightReader, Mismatch, NcpDecision, PerceivedLight,
    ScenarioSet,
};
use streetcross::eval::trajectory::Model;
use streetcross::nets::Network;
use streetcross::nets::attenet::Attenet;
use streetcross::nets::baselines::ConstantVelocity;
use streetcross::nets::forest::Forest;
use streetcross::nets::ia_tcnn::IaTcnn;
use streetcross::nets::ncp::Ncp;

/// The shipped DUT motion model, the default of `--model ia_tcnn`.
const SHIPPED_DUT_WEIGHTS: &str = "weights/dut/ia_tcnn.safetensors";

/// Size of the confusion picture, pixels.
const PICTURE: (u32, u32) = (720, 600);

/// The shipped simulator-trained agent-frame model (xy, 0.4 s, T_obs 8,
/// T_pred 12, N_max 80; the motion stream of the shipped crossing models),
/// the default of `--model ia_tcnn` on simulated intersections.
const SHIPPED_SCENARIOS_WEIGHTS: &str = "weights/crossing/ia_tcnn.safetensors";

/// The shipped traffic-light model: the light of `cv-rule` and `ia_tcnn`
/// on simulated intersections.
const SHIPPED_LIGHTS_WEIGHTS: &str = "weights/attenet/lights.safetensors";

/// The methods of `--model`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum MethodName {
    Truth,
    CvRule,
    IaTcnn,
    /// ARCP as the robot runs it (`--data` only): TLR+MP, TLR or MP by the
    /// file's modalities.
    Arcp,
    /// NCP(TLR+MP) (`--data` only): window, mask and photo.
    Ncp,
    /// The Random Forest (`--data` only): the tick's features.
    Forest,
}

impl MethodName {
    fn parse(name: &str) -> Result<MethodName> {
        match name {
            "truth" => Ok(MethodName::Truth),
            "cv-rule" => Ok(MethodName::CvRule),
            "ia_tcnn" => Ok(MethodName::IaTcnn),
            "arcp" => Ok(MethodName::Arcp),
            "ncp" => Ok(MethodName::Ncp),
            "forest" => Ok(MethodName::Forest),
            other => Err(CliError::Usage(format!(
                "--model {other:?}: expected truth, cv-rule, ia_tcnn, arcp, ncp or forest"
            ))),
        }
    }
}

/// `--sigma-k K` or `--sigma-k fit` (choose on DUT val).
#[derive(Clone, Copy, Debug, PartialEq)]
enum SigmaK {
    Given(f64),
    FitOnVal,
}

/// Where the ticks come from.
enum Source {
    Dut { data: Option<String>, split: Split },
    Tracks { path: String, corridor: [f64; 5] },
}

/// Runs `eval-crossing`.
pub fn eval_crossing(mut args: Args) -> Result<()> {
    let dataset = args.opt("dataset");
    let tracks = args.opt("tracks");
    let corridor = args.opt("corridor");
    let split = args.opt("split");
    let data = args.opt("data");
    let light = args.opt("light");
    let speed_given: Option<f64> = args.parsed_opt("speed")?;
    let margin_given: Option<f64> = args.parsed_opt("margin")?;
    let pedestrian_margin_given = args.opt("pedestrian-margin");
    let speed = speed_given.unwrap_or(DEFAULT_SPEED);
    let margin = margin_given.unwrap_or(DEFAULT_MARGIN);
    let pedestrian_margin = pedestrian_margin_option(pedestrian_margin_given.as_deref(), margin)?;
    let width: Option<f64> = args.parsed_opt("width")?;
    let method = MethodName::parse(&args.req("model")?)?;
    let weights = args.opt("weights");
    let sigma_k = args.opt("sigma-k");
    let as_json = args.switch("json");
    let confusion = args.opt("confusion");
    let by_kind = args.switch("by-kind");
    let motion_only = args.opt("motion-only");
    let attenet = args.opt("attenet");
    let allow_untrained = args.switch("allow-untrained");
    let threads = super::threads_option(&mut args)?;
    let isa = super::isa_option(&mut args)?;
    args.finish()?;
    if let Some(extra) = args.positionals().first() {
        return Err(CliError::Usage(format!("unexpected argument {extra:?}")));
    }
    if let (None, None, Some(data)) = (&dataset, &tracks, &data) {
        if speed_given.is_some()
            || margin_given.is_some()
            || pedestrian_margin_given.is_some()
            || width.is_some()
            || corridor.is_some()
        {
            return Err(CliError::Usage(
                "--speed, --margin, --pedestrian-margin, --width and --corridor are not for \
                 --data: a simulated data set's rule is in its dataset.json and each \
                 episode's corridor in its episode.json"
                    .into(),
            ));
        }
        return eval_scenarios(ScenarioOptions {
            data: PathBuf::from(data),
            split,
            method,
            weights,
            motion_only,
            attenet,
            light,
            sigma_k,
            as_json,
            confusion,
            by_kind,
            allow_untrained,
            threads,
            isa,
        });
    }
    // ARCP and the forest decide in the robot's frame: DUT's ticks are
    // moved into it (Benchmark::in_robot_frames); NCP needs a photo.
    let robot_frame_method = matches!(method, MethodName::Arcp | MethodName::Forest);
    match (method, dataset.as_deref()) {
        (MethodName::Ncp, _) => {
            return Err(CliError::Usage(
                "--model ncp is for a simulated data set (--data D): it needs the tick's photo"
                    .into(),
            ));
        }
        (MethodName::Arcp | MethodName::Forest, None) => {
            return Err(CliError::Usage(
                "--model arcp and forest are for a simulated data set (--data D) or --dataset dut"
                    .into(),
            ));
        }
        _ => {}
    }
    if by_kind || motion_only.is_some() || attenet.is_some() {
        return Err(CliError::Usage(
            "--by-kind, --motion-only and --attenet are for a simulated data set (--data D \
             without --dataset): DUT's crosswalk has no light and one kind"
                .into(),
        ));
    }
    if allow_untrained && !robot_frame_method {
        return Err(CliError::Usage(
            "--allow-untrained is for arcp and forest".into(),
        ));
    }
    let rule = CrossingRule::with_pedestrian_margin(speed, margin, pedestrian_margin)?;
    let source = match (dataset.as_deref(), tracks) {
        (Some(_), Some(_)) => {
            return Err(CliError::Usage(
                "give --dataset dut or --tracks FILE, not both".into(),
            ));
        }
        (None, None) => {
            return Err(CliError::Usage(
                "missing --data D (a simulated data set), --dataset dut or --tracks FILE \
                 --corridor x,y,heading_deg,length,width"
                    .into(),
            ));
        }
        (Some("dut"), None) => {
            if corridor.is_some() || light.is_some() {
                return Err(CliError::Usage(
                    "--corridor and --light are for --tracks; DUT's robots stand at the kerbs \
                     found from the data, and its crosswalk has no light"
                        .into(),
                ));
            }
            let split = split_option(
                split.as_deref().unwrap_or("test"),
                &[Split::Test, Split::Val, Split::Train],
            )?;
            Source::Dut { data, split }
        }
        (Some(other), None) => {
            return Err(CliError::Usage(format!(
                "--dataset {other:?}: the crossing benchmark is dut (or --tracks FILE)"
            )));
        }
        (None, Some(path)) => {
            if split.is_some() || data.is_some() || width.is_some() {
                return Err(CliError::Usage(
                    "--split, --data and --width are for --dataset dut; a track file is \
                     evaluated whole, its corridor width is in --corridor"
                        .into(),
                ));
            }
            let Some(c) = corridor else {
                return Err(CliError::Usage(
                    "--tracks needs --corridor x,y,heading_deg,length,width (the robot at the \
                     kerb in the file's frame, the crossing direction in degrees from +x, the \
                     road width and the corridor width, metres)"
                        .into(),
                ));
            };
            Source::Tracks {
                path,
                corridor: corridor_option(&c)?,
            }
        }
    };
    let light = light.as_deref().map(light_option).transpose()?;
    let sigma_k = match sigma_k.as_deref() {
        None => SigmaK::Given(0.0),
        Some("fit") => SigmaK::FitOnVal,
        Some(v) => match v.parse::<f64>() {
            Ok(k) if k.is_finite() && k >= 0.0 => SigmaK::Given(k),
            _ => {
                return Err(CliError::Usage(format!(
                    "--sigma-k {v:?}: expected a number >= 0 or fit"
                )));
            }
        },
    };
    if method == MethodName::Truth && (weights.is_some() || sigma_k != SigmaK::Given(0.0)) {
        return Err(CliError::Usage(
            "--weights and --sigma-k are for a prediction method (cv-rule, ia_tcnn)".into(),
        ));
    }
    if method == MethodName::CvRule && weights.is_some() {
        return Err(CliError::Usage(
            "--weights is for --model ia_tcnn, arcp and forest".into(),
        ));
    }
    if robot_frame_method && sigma_k != SigmaK::Given(0.0) {
        return Err(CliError::Usage(
            "--sigma-k is for a prediction method (cv-rule, ia_tcnn)".into(),
        ));
    }
    if sigma_k == SigmaK::FitOnVal && matches!(source, Source::Tracks { .. }) {
        return Err(CliError::Usage(
            "--sigma-k fit chooses k on DUT's val split; a track file has none: give --sigma-k K"
                .into(),
        ));
    }
    let net = match method {
        MethodName::IaTcnn => Some(load_ia_tcnn(weights.as_deref(), isa)?),
        _ => None,
    };
    let t_obs = net
        .as_ref()
        .map_or(Dataset::Dut.protocol().t_obs, |n| n.config().t_obs);
    let width = width.unwrap_or(DEFAULT_CORRIDOR_WIDTH);
    let dut_data = match &source {
        Source::Dut { data, .. } => Some(shared_data_dir(data.clone(), Dataset::Dut)?),
        Source::Tracks { .. } => None,
    };
    let bench = match &source {
        Source::Dut { split, .. } => {
            let data = dut_data.as_deref().expect("resolved above");
            if let Some(n) = &net
                && n.config().t_obs != Dataset::Dut.protocol().t_obs
            {
                return Err(CliError::Usage(format!(
                    "the model observes {} samples; the DUT ticks observe {}",
                    n.config().t_obs,
                    Dataset::Dut.protocol().t_obs
                )));
            }
            let world = dut_benchmark(data, *split, rule, width)?;
            if robot_frame_method {
                world.in_robot_frames()
            } else {
                world
            }
        }
        Source::Tracks { path, corridor } => {
            let table = read_tracks(path)?;
            let [x, y, heading_deg, length, width] = *corridor;
            let c = streetcross::eval::crossing::Corridor::new(
                x,
                y,
                heading_deg.to_radians(),
                length,
                width,
            )?;
            track_benchmark(&table, c, light, rule, t_obs)?
        }
    };
    let dataset_label = match &source {
        Source::Dut { split, .. } => format!("dut {split}"),
        Source::Tracks { path, .. } => file_name(path),
    };
    let b = bench.balance();
    eprintln!(
        "{dataset_label}: {} ticks ({} scenes, {:.3} s apart, {} observed samples), crossing \
         {:.2} s at {speed} m/s with margin {margin} m: {} safe, {} unsafe, {} unlabelled (the \
         crossing would end after the annotation)",
        bench.ticks.len(),
        bench.scenes.len(),
        bench.dt,
        bench.t_obs,
        bench
            .ticks
            .first()
            .map_or(0.0, |t| rule.crossing_time(&t.corridor)),
        b.safe,
        b.unsafe_,
        b.unlabelled
    );
    let t_pred = net
        .as_ref()
        .map_or(Dataset::Dut.protocol().t_pred, |n| n.config().t_pred);
    let cv = ConstantVelocity::new(t_pred, bench.dt as f32)?;
    let model = match &net {
        Some(n) => Model::IaTcnn(n),
        None => Model::Cv(cv),
    };
    let k = match (sigma_k, &source) {
        (SigmaK::Given(k), _) => k,
        (SigmaK::FitOnVal, Source::Dut { .. }) => {
            let data = dut_data.as_deref().expect("resolved above");
            let val = dut_benchmark(data, Split::Val, rule, width)?;
            let (k, tried) = choose_sigma_k(&val, model, threads)?;
            let list: Vec<String> = tried
                .iter()
                .map(|(k, r)| format!("{k}:{}", pct(r.confusion.accuracy())))
                .collect();
            eprintln!(
                "{dataset_label}: sigma k = {k} chosen on dut val by accuracy (k:accuracy% {})",
                list.join(" ")
            );
            k
        }
        (SigmaK::FitOnVal, Source::Tracks { .. }) => {
            return Err(CliError::Usage(
                "--sigma-k fit needs DUT's val split".into(),
            ));
        }
    };
    let mut arcp_method = match method {
        MethodName::Arcp => Some(ArcpDecision::new(load_arcp(
            weights.as_deref(),
            None,
            allow_untrained,
            threads,
        )?)),
        _ => None,
    };
    let forest = match method {
        MethodName::Forest => Some(load_forest(weights.as_deref(), isa)?),
        _ => None,
    };
    let mut forest_method = match &forest {
        Some(f) if f.features().light_classes != 0 => {
            return Err(CliError::Usage(format!(
                "{}: the forest reads {} light probabilities; DUT's crosswalk has no light, a \
                 DUT forest has 0 light classes (tools/train_crossing.py --dataset dut)",
                weights.as_deref().unwrap_or_default(),
                f.features().light_classes
            )));
        }
        // The forest's window is the export's: the layout of the shipped
        // DUT motion model (export-crossing --dataset dut's default).
        Some(f) => {
            let layout = load_ia_tcnn(None, isa)?.config().clone();
            let mut m = ForestDecision::new(f, layout, None);
            m.safety.allow_untrained = allow_untrained;
            Some(m)
        }
        None => None,
    };
    let mut chosen: Box<dyn CrossingMethod + '_> =
        match (method, &mut arcp_method, &mut forest_method) {
            (MethodName::Truth, ..) => Box::new(Truth),
            (MethodName::Arcp, Some(a), _) => Box::new(a),
            (MethodName::Forest, _, Some(f)) => Box::new(f),
            _ => Box::new(PredictThenRule {
                model,
                sigma_k: k,
                threads,
            }),
        };
    let mut result = with_progress(&dataset_label, "ticks", |progress| {
        evaluate(&bench, chosen.as_mut(), &mut |done, total| {
            progress(done, total)
        })
    })?;
    drop(chosen);
    result.benchmark = dataset_label;
    let refusals = arcp_method
        .map(|a| a.refusals)
        .or_else(|| forest_method.map(|f| f.refusals));
    if result.dropped_agents > 0 {
        eprintln!(
            "warning: {} agents (over all ticks) did not fit into the model's N_max slots and \
             were not predicted",
            result.dropped_agents
        );
    }
    for f in &result.false_safes {
        eprintln!(
            "false safe: {}: {}{}",
            f.key,
            f.conflict,
            if f.observed {
                ""
            } else {
                " (not in view at the tick)"
            }
        );
    }
    match &refusals {
        Some(refusals) => {
            let refused = report_refusals(refusals);
            if as_json {
                let mut doc = result_json(&result, &bench, k);
                doc["frame"] = json!("robot");
                add_refusals(&mut doc, refused, refusals);
                println!("{doc}");
            } else {
                print_result(&result, &bench, k, false);
                if refused > 0 {
                    println!("refused by the fail-safe checks: {refused} ticks (called unsafe)");
                }
            }
        }
        None => print_result(&result, &bench, k, as_json),
    }
    if let Some(path) = confusion {
        write_confusion(&path, &result)?;
    }
    Ok(())
}

/// Fail-safe refusals by kind, with the first message of each
/// ([`ArcpDecision::refusals`]).
type Refusals = [(&'static str, usize, String)];

/// Prints the refusals on stderr; the number of refused ticks.
fn report_refusals(refusals: &Refusals) -> usize {
    let refused: usize = refusals.iter().map(|r| r.1).sum();
    if refused > 0 {
        eprintln!("{refused} ticks refused by the fail-safe checks (called unsafe):");
        for (kind, n, first) in refusals {
            eprintln!("  {n} {kind}: {first}");
        }
    }
    refused
}

/// The `refused` and `refusals` fields of `--json`.
fn add_refusals(doc: &mut serde_json::Value, refused: usize, refusals: &Refusals) {
    doc["refused"] = json!(refused);
    doc["refusals"] = json!(
        refusals
            .iter()
            .map(|(kind, n, first)| json!({"reason": kind, "ticks": n, "first": first}))
            .collect::<Vec<_>>()
    );
}

/// Loads an ARCP file (`--weights`, required) as the robot runs it, with
/// its motion-only fallback when given; `allow_untrained` lets untrained
/// weights decide (tests only, with a warning).
fn load_arcp(
    weights: Option<&str>,
    motion_only: Option<&str>,
    allow_untrained: bool,
    threads: usize,
) -> Result<CrossingPredictor> {
    let Some(w) = weights else {
        return Err(CliError::Usage(
            "--model arcp needs --weights W (an ARCP file)".into(),
        ));
    };
    let mut p = CrossingPredictor::load(w, threads)?;
    if let Some(m) = motion_only {
        p = p.with_motion_only(m)?;
    }
    let safety = Safety {
        allow_untrained,
        ..p.safety()
    };
    if allow_untrained && let Some(t) = p.untrained() {
        super::decide::warn_untrained(t);
    }
    Ok(p.with_safety(safety))
}

/// `--pedestrian-margin M|none`: the pedestrians' margin of the rule
/// (`None`: pedestrians are no conflict); not given, the rule's `margin`.
pub(super) fn pedestrian_margin_option(given: Option<&str>, margin: f64) -> Result<Option<f64>> {
    match given {
        None => Ok(Some(margin)),
        Some("none") => Ok(None),
        Some(v) => v.parse::<f64>().map(Some).map_err(|_| {
            CliError::Usage(format!(
                "--pedestrian-margin {v:?}: expected metres or none"
            ))
        }),
    }
}

/// `--corridor x,y,heading_deg,length,width`.
fn corridor_option(text: &str) -> Result<[f64; 5]> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    let values: Vec<f64> = parts.iter().filter_map(|p| p.parse().ok()).collect();
    match <[f64; 5]>::try_from(values) {
        Ok(v) if parts.len() == 5 && v.iter().all(|x| x.is_finite()) => Ok(v),
        _ => Err(CliError::Usage(format!(
            "--corridor {text:?}: expected five numbers x,y,heading_deg,length,width"
        ))),
    }
}

/// `--light green|red|yellow|off`.
fn light_option(name: &str) -> Result<LightState> {
    match LightState::from_class(0, name) {
        LightState::Other(_) => Err(CliError::Usage(format!(
            "--light {name:?}: expected green, red, yellow or off"
        ))),
        state => Ok(state),
    }
}

/// Loads IA-TCNN weights (`--weights`, else the shipped DUT model).
pub(super) fn load_ia_tcnn(weights: Option<&str>, isa: Isa) -> Result<IaTcnn> {
    load_ia_tcnn_or(weights, SHIPPED_DUT_WEIGHTS, isa)
}

/// A shipped file: `rel` below the working folder, else below the crate.
pub(super) fn shipped(rel: &str) -> PathBuf {
    let here = PathBuf::from(rel);
    if here.is_file() {
        here
    } else {
        Path::new(env!("CARGO_MANIFEST_DIR")).join(rel)
    }
}

/// Loads IA-TCNN weights (`weights`, else the shipped file `default`).
pub(super) fn load_ia_tcnn_or(weights: Option<&str>, default: &str, isa: Isa) -> Result<IaTcnn> {
    let path = weights.map_or_else(|| shipped(default), PathBuf::from);
    match Network::load(&path, isa)? {
        Network::IaTcnn(n) => Ok(n),
        Network::Attenet(_) | Network::Arcp(_) | Network::Ncp(_) | Network::Forest(_) => {
            Err(CliError::Usage(format!(
                "{} is not an IA-TCNN model: --model ia_tcnn takes ia_tcnn weights",
                path.display()
            )))
        }
    }
}

fn file_name(path: &str) -> String {
    Path::new(path)
        .file_name()
        .map_or(path.to_owned(), |f| f.to_string_lossy().into_owned())
}

/// A share as a percentage with one decimal, or `-`.
fn pct(v: Option<f64>) -> String {
    v.map_or_else(|| "-".into(), |v| format!("{:.1}", v * 100.0))
}

fn print_result(r: &CrossingResult, bench: &Benchmark, sigma_k: f64, as_json: bool) {
    if as_json {
        println!("{}", result_json(r, bench, sigma_k));
        return;
    }
    print_table(r);
}

/// The JSON object of `--json`.
fn result_json(r: &CrossingResult, bench: &Benchmark, sigma_k: f64) -> serde_json::Value {
    let c = &r.confusion;
    let b = &r.balance;
    {
        json!({
            "benchmark": r.benchmark,
            "method": r.method,
            "speed": bench.rule.speed,
            "margin": bench.rule.margin,
            "pedestrian_margin": bench.rule.pedestrian_margin,
            "dt": bench.dt,
            "t_obs": bench.t_obs,
            "sigma_k": sigma_k,
            "ticks": r.ticks,
            "labelled": c.total(),
            "safe": b.safe,
            "unsafe": b.unsafe_,
            "unlabelled": b.unlabelled,
            "true_safe": c.true_safe,
            "false_safe": c.false_safe,
            "true_unsafe": c.true_unsafe,
            "false_unsafe": c.false_unsafe,
            "precision": c.precision(),
            "recall": c.recall(),
            "accuracy": c.accuracy(),
            "false_safe_per_1000": c.false_safe_per_1000(),
            "dropped_agents": r.dropped_agents,
            "false_safe_ticks": r.false_safes.iter().map(|f| json!({
                "key": f.key,
                "conflict": f.conflict.to_string(),
                "observed": f.observed,
            })).collect::<Vec<_>>(),
        })
    }
}

/// The table row of a result, with its header.
fn print_table(r: &CrossingResult) {
    let c = &r.confusion;
    let b = &r.balance;
    println!(
        "{:<16} {:<14} {:>6} {:>5} {:>6} {:>5} {:>5} {:>5} {:>5} {:>6} {:>6} {:>6} {:>12}",
        "benchmark",
        "method",
        "ticks",
        "safe",
        "unsafe",
        "TS",
        "FS",
        "TU",
        "FU",
        "prec%",
        "rec%",
        "acc%",
        "false-safe/1k"
    );
    println!(
        "{:<16} {:<14} {:>6} {:>5} {:>6} {:>5} {:>5} {:>5} {:>5} {:>6} {:>6} {:>6} {:>12}",
        r.benchmark,
        r.method,
        c.total(),
        b.safe,
        b.unsafe_,
        c.true_safe,
        c.false_safe,
        c.true_unsafe,
        c.false_unsafe,
        pct(c.precision()),
        pct(c.recall()),
        pct(c.accuracy()),
        c.false_safe_per_1000()
            .map_or_else(|| "-".into(), |v| format!("{v:.0}"))
    );
}

/// Draws the 2 x 2 confusion matrix (labels across, calls down, as the
/// paper's figures) with counts and shares of each label, to a PNG.
fn write_confusion(path: &str, r: &CrossingResult) -> Result<()> {
    if !Path::new(path)
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("png"))
    {
        return Err(CliError::Usage(format!(
            "--confusion {path:?}: the picture is a PNG, name a .png file"
        )));
    }
    register_builtin_font()?;
    let (w, h) = PICTURE;
    let mut buf = vec![255u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(draw_err)?;
        let centre = |size: u32| {
            ("sans-serif", size)
                .into_font()
                .color(&BLACK)
                .pos(Pos::new(HPos::Center, VPos::Center))
        };
        let title = format!("{}: {}", r.benchmark, r.method);
        root.draw_text(&title, &centre(24), (w as i32 / 2, 28))
            .map_err(draw_err)?;
        let c = &r.confusion;
        let (x0, y0, cell) = (200i32, 110i32, 210i32);
        // Columns: label safe, label unsafe; rows: called safe, called unsafe.
        let cells = [
            [(c.true_safe, "true safe"), (c.false_safe, "FALSE SAFE")],
            [
                (c.false_unsafe, "false unsafe"),
                (c.true_unsafe, "true unsafe"),
            ],
        ];
        let column_totals = [c.true_safe + c.false_unsafe, c.false_safe + c.true_unsafe];
        for (row, cells) in cells.iter().enumerate() {
            for (col, &(n, name)) in cells.iter().enumerate() {
                let share = if column_totals[col] > 0 {
                    n as f64 / column_totals[col] as f64
                } else {
                    0.0
                };
                let right = row == col;
                let shade = (255.0 - 150.0 * share) as u8;
                let fill = if right {
                    RGBColor(shade, 255, shade)
                } else {
                    RGBColor(255, shade, shade)
                };
                let (cx, cy) = (x0 + col as i32 * cell, y0 + row as i32 * cell);
                root.draw(&Rectangle::new(
                    [(cx, cy), (cx + cell, cy + cell)],
                    fill.filled(),
                ))
                .map_err(draw_err)?;
                root.draw(&Rectangle::new(
                    [(cx, cy), (cx + cell, cy + cell)],
                    BLACK.stroke_width(2),
                ))
                .map_err(draw_err)?;
                let mid = (cx + cell / 2, cy + cell / 2);
                root.draw_text(&n.to_string(), &centre(40), (mid.0, mid.1 - 30))
                    .map_err(draw_err)?;
                root.draw_text(
                    &format!("{:.1}% of the column", share * 100.0),
                    &centre(17),
                    (mid.0, mid.1 + 15),
                )
                .map_err(draw_err)?;
                root.draw_text(name, &centre(17), (mid.0, mid.1 + 45))
                    .map_err(draw_err)?;
            }
        }
        for (col, name) in ["label: safe", "label: unsafe"].iter().enumerate() {
            root.draw_text(
                name,
                &centre(20),
                (x0 + col as i32 * cell + cell / 2, y0 - 22),
            )
            .map_err(draw_err)?;
        }
        for (row, name) in ["called safe", "called unsafe"].iter().enumerate() {
            root.draw_text(
                name,
                &centre(20),
                (x0 / 2, y0 + row as i32 * cell + cell / 2),
            )
            .map_err(draw_err)?;
        }
        let summary = format!(
            "precision {}%  recall {}%  accuracy {}%  false-safe {} per 1,000 unsafe",
            pct(c.precision()),
            pct(c.recall()),
            pct(c.accuracy()),
            c.false_safe_per_1000()
                .map_or_else(|| "-".into(), |v| format!("{v:.0}"))
        );
        root.draw_text(&summary, &centre(17), (w as i32 / 2, h as i32 - 25))
            .map_err(draw_err)?;
        root.present().map_err(draw_err)?;
    }
    write_png(Path::new(path), &png_bytes(&buf, w, h)?)
}

/// The options of `eval-crossing --data D`.
struct ScenarioOptions {
    data: PathBuf,
    split: Option<String>,
    method: MethodName,
    weights: Option<String>,
    motion_only: Option<String>,
    attenet: Option<String>,
    light: Option<String>,
    sigma_k: Option<String>,
    as_json: bool,
    confusion: Option<String>,
    by_kind: bool,
    allow_untrained: bool,
    threads: usize,
    isa: Isa,
}

/// Where `cv-rule` and `ia_tcnn` take the light from on simulated data.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum LightSource {
    /// AtteNet on the tick's photo (`CV+TLR`, `docs/contract.md#baselines`).
    Attenet,
    /// The simulator's true state.
    Truth,
}

/// Loads AtteNet weights (`--attenet`, else the shipped light model).
pub(super) fn load_attenet(weights: Option<&str>, isa: Isa) -> Result<Attenet> {
    let path = weights.map_or_else(|| shipped(SHIPPED_LIGHTS_WEIGHTS), PathBuf::from);
    match Network::load(&path, isa)? {
        Network::Attenet(n) => Ok(n),
        other => Err(CliError::Usage(format!(
            "{} is a {} model, not an AtteNet light model",
            path.display(),
            other.name()
        ))),
    }
}

/// Loads NCP weights (`--weights`, required).
fn load_ncp(weights: Option<&str>, isa: Isa) -> Result<Box<Ncp>> {
    let Some(path) = weights else {
        return Err(CliError::Usage(
            "--model ncp needs --weights W (an NCP file)".into(),
        ));
    };
    match Network::load(path, isa)? {
        Network::Ncp(n) => Ok(n),
        other => Err(CliError::Usage(format!(
            "{path} is a {} model, not an NCP: --model ncp takes ncp weights",
            other.name()
        ))),
    }
}

/// Loads a forest file (`--weights`, required).
fn load_forest(weights: Option<&str>, isa: Isa) -> Result<Forest> {
    let Some(path) = weights else {
        return Err(CliError::Usage(
            "--model forest needs --weights W (a forest file)".into(),
        ));
    };
    match Network::load(path, isa)? {
        Network::Forest(f) => Ok(f),
        other => Err(CliError::Usage(format!(
            "{path} is a {} model, not a forest: --model forest takes forest weights",
            other.name()
        ))),
    }
}

/// `eval-crossing --data D`: a method on a simulated split.
fn eval_scenarios(o: ScenarioOptions) -> Result<()> {
    let split = split_option(
        o.split.as_deref().unwrap_or("test"),
        &[Split::Test, Split::Val, Split::Train],
    )?;
    let predicts = matches!(o.method, MethodName::CvRule | MethodName::IaTcnn);
    let light = match (o.light.as_deref(), predicts) {
        (None, _) => LightSource::Attenet,
        (Some("attenet"), true) => LightSource::Attenet,
        (Some("truth"), true) => LightSource::Truth,
        (Some(other), true) => {
            return Err(CliError::Usage(format!(
                "--light {other:?}: with --data, expected attenet (the photo, default) or truth"
            )));
        }
        (Some(_), false) => {
            return Err(CliError::Usage(
                "--light is for cv-rule and ia_tcnn: truth reads the true light, arcp, ncp and \
                 forest the photo"
                    .into(),
            ));
        }
    };
    let sigma_k = match o.sigma_k.as_deref() {
        None => SigmaK::Given(0.0),
        Some(_) if !predicts => {
            return Err(CliError::Usage(
                "--sigma-k is for a prediction method (cv-rule, ia_tcnn)".into(),
            ));
        }
        Some("fit") => SigmaK::FitOnVal,
        Some(v) => match v.parse::<f64>() {
            Ok(k) if k.is_finite() && k >= 0.0 => SigmaK::Given(k),
            _ => {
                return Err(CliError::Usage(format!(
                    "--sigma-k {v:?}: expected a number >= 0 or fit"
                )));
            }
        },
    };
    let checks = [
        (
            o.weights.is_some(),
            matches!(
                o.method,
                MethodName::IaTcnn | MethodName::Arcp | MethodName::Ncp | MethodName::Forest
            ),
            "--weights is for ia_tcnn, arcp, ncp and forest",
        ),
        (
            o.motion_only.is_some(),
            o.method == MethodName::Arcp,
            "--motion-only is for arcp",
        ),
        (
            o.allow_untrained,
            matches!(
                o.method,
                MethodName::Arcp | MethodName::Ncp | MethodName::Forest
            ),
            "--allow-untrained is for arcp, ncp and forest",
        ),
        (
            o.attenet.is_some(),
            (predicts && light == LightSource::Attenet) || o.method == MethodName::Forest,
            "--attenet is the light model of cv-rule, ia_tcnn and forest (not with --light \
             truth)",
        ),
    ];
    for (given, allowed, message) in checks {
        if given && !allowed {
            return Err(CliError::Usage(message.into()));
        }
    }
    let set = ScenarioSet::open(&o.data, split)?;
    let net = match o.method {
        MethodName::IaTcnn => Some(load_ia_tcnn_or(
            o.weights.as_deref(),
            SHIPPED_SCENARIOS_WEIGHTS,
            o.isa,
        )?),
        _ => None,
    };
    let arcp = match o.method {
        MethodName::Arcp => Some(load_arcp(
            o.weights.as_deref(),
            o.motion_only.as_deref(),
            o.allow_untrained,
            o.threads,
        )?),
        _ => None,
    };
    let ncp = match o.method {
        MethodName::Ncp => Some(load_ncp(o.weights.as_deref(), o.isa)?),
        _ => None,
    };
    let forest = match o.method {
        MethodName::Forest => Some(load_forest(o.weights.as_deref(), o.isa)?),
        _ => None,
    };
    // The forest's window is the export's: the layout of the shipped
    // scenarios motion model.
    let forest_tcnn = match o.method {
        MethodName::Forest => Some(
            load_ia_tcnn_or(None, SHIPPED_SCENARIOS_WEIGHTS, o.isa)?
                .config()
                .clone(),
        ),
        _ => None,
    };
    let t_obs = match (&net, &arcp, &ncp, &forest_tcnn) {
        (Some(n), _, _, _) => n.config().t_obs,
        (_, Some(p), _, _) => p
            .model()
            .tcnn()
            .map_or(set.info.t_obs, |t| t.config().t_obs),
        (_, _, Some(n), _) => n.config().tcnn.t_obs,
        (_, _, _, Some(c)) => c.t_obs,
        _ => set.info.t_obs,
    };
    let bench = set.benchmark(t_obs)?;
    let label = format!("scenarios {split}");
    report_mismatches(&label, &set.label_mismatches(&bench), bench.ticks.len());
    let b = bench.balance();
    eprintln!(
        "{label}: {} ticks ({} episodes, {:.3} s apart, {} observed frames), rule of \
         dataset.json (speed {} m/s, margin {} m): {} safe, {} unsafe, {} unlabelled",
        bench.ticks.len(),
        bench.scenes.len(),
        bench.dt,
        bench.t_obs,
        bench.rule.speed,
        bench.rule.margin,
        b.safe,
        b.unsafe_,
        b.unlabelled
    );
    let t_pred = net
        .as_ref()
        .map_or(streetcross::eval::scenarios::SCENARIOS_T_PRED, |n| {
            n.config().t_pred
        });
    let cv = ConstantVelocity::new(t_pred, bench.dt as f32)?;
    let model = match &net {
        Some(n) => Model::IaTcnn(n),
        None => Model::Cv(cv),
    };
    let k = match sigma_k {
        SigmaK::Given(k) => k,
        SigmaK::FitOnVal => {
            let val = ScenarioSet::open(&o.data, Split::Val)?.benchmark(t_obs)?;
            let (k, tried) = choose_sigma_k(&val, model, o.threads)?;
            let list: Vec<String> = tried
                .iter()
                .map(|(k, r)| format!("{k}:{}", pct(r.confusion.accuracy())))
                .collect();
            eprintln!(
                "{label}: sigma k = {k} chosen on the val split by accuracy, true light \
                 (k:accuracy% {})",
                list.join(" ")
            );
            k
        }
    };
    let attenet = match (predicts || o.method == MethodName::Forest, light) {
        (true, LightSource::Attenet) => Some(load_attenet(o.attenet.as_deref(), o.isa)?),
        _ => None,
    };
    let rule = PredictThenRule {
        model,
        sigma_k: k,
        threads: o.threads,
    };
    let mut arcp_method = arcp.map(ArcpDecision::new);
    let mut ncp_method = ncp
        .as_ref()
        .map(|n| NcpDecision::new(n, o.threads))
        .transpose()?;
    let mut forest_method = match (&forest, &forest_tcnn, &attenet) {
        (Some(f), Some(c), Some(lights)) => Some(ForestDecision::new(
            f,
            c.clone(),
            Some(LightProbs::new(lights, o.threads)?),
        )),
        _ => None,
    };
    for safety in [
        ncp_method.as_mut().map(|m| &mut m.safety),
        forest_method.as_mut().map(|m| &mut m.safety),
    ]
    .into_iter()
    .flatten()
    {
        safety.allow_untrained = o.allow_untrained;
    }
    let mut chosen: Box<dyn CrossingMethod + '_> = match (
        o.method,
        &attenet,
        &mut arcp_method,
        &mut ncp_method,
        &mut forest_method,
    ) {
        (MethodName::Truth, ..) => Box::new(Truth),
        (MethodName::Arcp, _, Some(a), _, _) => Box::new(a),
        (MethodName::Ncp, _, _, Some(n), _) => Box::new(n),
        (MethodName::Forest, _, _, _, Some(f)) => Box::new(f),
        (_, Some(net), ..) => Box::new(PerceivedLight {
            inner: rule,
            reader: LightReader::new(net, o.threads)?,
        }),
        _ => Box::new(rule),
    };
    let (mut result, calls) = with_progress(&label, "ticks", |progress| {
        evaluate_calls(&bench, chosen.as_mut(), &mut |done, total| {
            progress(done, total)
        })
    })?;
    drop(chosen);
    result.benchmark = label;
    if result.dropped_agents > 0 {
        eprintln!(
            "warning: {} agents (over all ticks) did not fit into the model's N_max slots and \
             were not predicted",
            result.dropped_agents
        );
    }
    let refusals = arcp_method
        .map(|a| a.refusals)
        .or_else(|| ncp_method.map(|n| n.refusals))
        .or_else(|| forest_method.map(|f| f.refusals))
        .unwrap_or_default();
    let refused = report_refusals(&refusals);
    for f in &result.false_safes {
        eprintln!(
            "false safe: {}: {}{}",
            f.key,
            f.conflict,
            if f.observed {
                ""
            } else {
                " (not in view at the tick)"
            }
        );
    }
    let kinds = if o.by_kind {
        confusion_by_kind(&bench, &calls)
    } else {
        Vec::new()
    };
    if o.as_json {
        let mut doc = result_json(&result, &bench, k);
        doc["data"] = json!(o.data.display().to_string());
        doc["light"] = json!(match (o.method, light) {
            (MethodName::Arcp | MethodName::Ncp, _) => "photo",
            (MethodName::Forest, _) => "attenet",
            (MethodName::Truth, _) | (_, LightSource::Truth) => "truth",
            (_, LightSource::Attenet) => "attenet",
        });
        add_refusals(&mut doc, refused, &refusals);
        if o.by_kind {
            doc["by_kind"] = json!(
                kinds
                    .iter()
                    .map(|(kind, c)| confusion_json(kind, c))
                    .collect::<Vec<_>>()
            );
        }
        println!("{doc}");
    } else {
        print_result(&result, &bench, k, false);
        if refused > 0 {
            println!("refused by the fail-safe checks: {refused} ticks (called unsafe)");
        }
        if o.by_kind {
            println!(
                "{:<16} {:>6} {:>5} {:>5} {:>5} {:>5} {:>6} {:>6} {:>6} {:>12}",
                "kind", "ticks", "TS", "FS", "TU", "FU", "prec%", "rec%", "acc%", "false-safe/1k"
            );
            for (kind, c) in &kinds {
                println!(
                    "{:<16} {:>6} {:>5} {:>5} {:>5} {:>5} {:>6} {:>6} {:>6} {:>12}",
                    kind,
                    c.total(),
                    c.true_safe,
                    c.false_safe,
                    c.true_unsafe,
                    c.false_unsafe,
                    pct(c.precision()),
                    pct(c.recall()),
                    pct(c.accuracy()),
                    c.false_safe_per_1000()
                        .map_or_else(|| "-".into(), |v| format!("{v:.0}"))
                );
            }
        }
    }
    if let Some(path) = o.confusion {
        write_confusion(&path, &result)?;
    }
    Ok(())
}

/// Prints the ticks whose engine label differs from the simulator's (all
/// of them, each with both conflicts): the engine's label is the one
/// scored, and a difference means one side's rule is wrong.
fn report_mismatches(label: &str, mismatches: &[Mismatch], ticks: usize) {
    if mismatches.is_empty() {
        return;
    }
    eprintln!(
        "warning: {label}: the engine's label differs from the simulator's on {} of {ticks} \
         ticks (the engine's is scored):",
        mismatches.len()
    );
    for m in mismatches {
        eprintln!("  {m}");
    }
}

fn confusion_json(kind: &str, c: &Confusion) -> serde_json::Value {
    json!({
        "kind": kind,
        "labelled": c.total(),
        "true_safe": c.true_safe,
        "false_safe": c.false_safe,
        "true_unsafe": c.true_unsafe,
        "false_unsafe": c.false_unsafe,
        "precision": c.precision(),
        "recall": c.recall(),
        "accuracy": c.accuracy(),
        "false_safe_per_1000": c.false_safe_per_1000(),
    })
}
