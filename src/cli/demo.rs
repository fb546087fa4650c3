//! `streetcross demo`: the robot at a simulated crossing, tick by tick.
//!
//! Plays one shipped episode (`data/scenarios/`, `docs/scenarios.md`) the
//! way a robot loop runs: every tracker frame is pushed into the streaming
//! window ([`TrackerWindow`]), and at every decision tick the camera's photo
//! of the light and the window go through [`CrossingPredictor::decide`]
//! with the shipped models (ARCP(TLR+MP), and ARCP(MP) where the crossing
//! has no light). Each tick prints the light reading, P(cross), the
//! decision with its reason, the truth (the labelling rule on the
//! simulator's ground truth) and the time per stage; the picture shows the
//! scene at one tick (observed tracks, predicted means with 1-sigma
//! ellipses, the corridor, the light) above the decision timeline against
//! the truth.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Duration;

use plotters::coord::Shift;
use plotters::element::DashedPathElement;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::args::Args;
use super::decide::warn_untrained;
use super::error::{CliError, Result};
use super::plot::{draw_err, ellipse, png_bytes, register_builtin_font, write_png};
use streetcross::Error;
use streetcross::crossing::{CrossingPredictor, Decision, Mode, Safety};
use streetcross::eval::datasets::Split;
use streetcross::eval::scenarios::{Episode, ScenarioSet, SimLabel, SimLight, read_info};
use streetcross::io::image::{Rgb, decode_file};
use streetcross::scene::{AgentClass, Detection, TimedDetection};

/// The shipped simulated test split.
const DEFAULT_DATA: &str = "data/scenarios";
/// The episode the README's first command plays: a signalised crossing
/// with both safe and unsafe intervals.
const DEFAULT_EPISODE: &str = "test-00-e0";
/// The shipped crossing model and its motion-only fallback.
const DEFAULT_WEIGHTS: &str = "weights/crossing/arcp.safetensors";
const DEFAULT_MOTION_ONLY: &str = "weights/crossing/arcp_mp.safetensors";
const DEFAULT_OUT: &str = "out/demo.png";

const WIDTH: u32 = 1400;
const HEIGHT: u32 = 1100;
const TITLE_H: u32 = 50;
const TIMELINE_H: u32 = 330;
/// Metres of road shown up and down the street from the crossing.
const VIEW_ALONG: f64 = 35.0;
/// Metres of sidewalk shown on each side of the road.
const VIEW_ACROSS: f64 = 10.0;
/// A 1-sigma ellipse every this many predicted steps.
const ELLIPSE_EVERY: usize = 3;

const ROAD: RGBColor = RGBColor(215, 215, 215);
const SAFE: RGBColor = RGBColor(40, 160, 70);
const UNSAFE: RGBColor = RGBColor(210, 50, 40);
const UNLABELLED: RGBColor = RGBColor(180, 180, 180);
const PREDICTED: RGBColor = RGBColor(30, 90, 220);
const YELLOW: RGBColor = RGBColor(230, 170, 0);

/// One decision tick as the robot saw and decided it.
struct Played {
    t: f64,
    light: SimLight,
    label: SimLabel,
    conflict: String,
    decision: Decision,
}

/// `streetcross demo`.
pub fn demo(mut args: Args) -> Result<()> {
    let data = PathBuf::from(args.opt("data").unwrap_or_else(|| DEFAULT_DATA.into()));
    let episode_id = args
        .opt("episode")
        .unwrap_or_else(|| DEFAULT_EPISODE.into());
    let weights = args
        .opt("weights")
        .unwrap_or_else(|| DEFAULT_WEIGHTS.into());
    let motion_only = args.opt("motion-only");
    let no_motion_only = args.switch("no-motion-only");
    let out = args.opt("out").unwrap_or_else(|| DEFAULT_OUT.into());
    let at: Option<f64> = args.parsed_opt("at")?;
    let quiet = args.switch("quiet");
    let allow_untrained = args.switch("allow-untrained");
    let threads = super::threads_option(&mut args)?;
    args.finish()?;
    if let Some(extra) = args.positionals().first() {
        return Err(CliError::Usage(format!("unexpected argument {extra:?}")));
    }

    let set = open_episode(&data, &episode_id)?;
    let episode = set
        .episodes
        .iter()
        .find(|e| e.id == episode_id)
        .expect("open_episode returns the split that lists it");
    let mut robot = CrossingPredictor::load(&weights, threads)?;
    let fallback = match (motion_only, no_motion_only) {
        (Some(_), true) => {
            return Err(CliError::Usage(
                "give --motion-only or --no-motion-only, not both".into(),
            ));
        }
        (Some(m), false) => Some(m),
        (None, false) if robot.model().config().modalities.image => {
            Some(DEFAULT_MOTION_ONLY.to_owned())
        }
        (None, _) => None,
    };
    if let Some(m) = &fallback {
        robot = robot.with_motion_only(m)?;
    }
    if let Some(t) = robot.untrained() {
        warn_untrained(t);
        if allow_untrained {
            robot.set_safety(Safety {
                allow_untrained: true,
                ..robot.safety()
            });
        }
    }
    println!(
        "episode {} ({}, {} crossing, road {:.2} m, {} ticks) with {}{}",
        episode.id,
        set.root.display(),
        episode.kind.name(),
        episode.corridor.length,
        episode.ticks.len(),
        weights,
        fallback
            .as_deref()
            .map(|m| format!(" (no light: {m})"))
            .unwrap_or_default()
    );
    let played = play(&set.root, episode, &mut robot, quiet)?;
    print_summary(&played);

    let snapshot = snapshot_index(&played, at)?;
    let png = render(episode, &played, snapshot, &robot)?;
    println!("scene picture at t = {:.1} s", played[snapshot].t);
    write_png(Path::new(&out), &png)?;
    Ok(())
}

/// The data set's split that lists `id`, read.
fn open_episode(data: &Path, id: &str) -> Result<ScenarioSet> {
    let info = read_info(data)?;
    let split = Split::ALL
        .into_iter()
        .zip(&info.episodes)
        .find(|(_, ids)| ids.iter().any(|e| e == id))
        .map(|(split, _)| split)
        .ok_or_else(|| {
            Error::invalid(
                data.join("dataset.json").display().to_string(),
                format!("no episode {id:?} in any split"),
            )
        })?;
    Ok(ScenarioSet::open(data, split)?)
}

/// Pushes every tracker frame and decides at every tick, as a robot loop.
fn play(
    root: &Path,
    episode: &Episode,
    robot: &mut CrossingPredictor,
    quiet: bool,
) -> Result<Vec<Played>> {
    let rows = &episode.tracks.rows;
    let mut frames: Vec<(f64, Vec<Detection>)> = Vec::new();
    let mut order: Vec<usize> = (0..rows.len()).collect();
    order.sort_by(|&a, &b| rows[a].t.total_cmp(&rows[b].t));
    for i in order {
        let (r, d) = (&rows[i], rows[i].detection);
        match frames.last_mut() {
            Some((t, f)) if *t == r.t => f.push(d),
            _ => frames.push((r.t, vec![d])),
        }
    }
    let most = frames.iter().map(|f| f.1.len()).max().unwrap_or(1).max(1);
    let mut tracker = robot.tracker(most)?;
    let mut photos: HashMap<PathBuf, Rgb> = HashMap::new();
    let mut played = Vec::with_capacity(episode.ticks.len());
    let mut frame = 0;
    for tick in &episode.ticks {
        // Every tracker frame up to the tick, then the decision.
        while frame < frames.len() && frames[frame].0 <= tick.t + 1e-9 {
            // A refused frame leaves the window without it; the decision
            // then says what is wrong with what is left.
            let _ = tracker.push_frame(frames[frame].0, &frames[frame].1);
            frame += 1;
        }
        let image = match &tick.image {
            Some(rel) => {
                let path = root.join(rel);
                if !photos.contains_key(&path) {
                    photos.insert(path.clone(), decode_file(&path)?);
                }
                photos.get(&path)
            }
            None => None,
        };
        let window = tracker.window()?;
        let decision = robot.decide(image, None, window, tick.t);
        let p = Played {
            t: tick.t,
            light: tick.light,
            label: tick.label,
            conflict: tick.conflict.clone(),
            decision,
        };
        if !quiet {
            print_tick(&p, robot);
        }
        played.push(p);
    }
    Ok(played)
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

fn light_text(d: &Decision, robot: &CrossingPredictor) -> String {
    match &d.light {
        Some(l) => {
            let names = robot
                .model()
                .attenet()
                .map(|a| a.config().classes.clone())
                .unwrap_or_default();
            let name = names.get(l.class).cloned().unwrap_or(l.state.to_string());
            format!("{name} {:.2}", l.probs.get(l.class).copied().unwrap_or(0.0))
        }
        None => "-".into(),
    }
}

fn print_tick(p: &Played, robot: &CrossingPredictor) {
    let d = &p.decision;
    let verdict = if d.cross() {
        "CROSS      "
    } else {
        "DON'T CROSS"
    };
    let p_cross = d
        .p_cross()
        .map(|p| format!("{p:.3}"))
        .unwrap_or_else(|| "  -  ".into());
    let why = if d.cross() {
        String::new()
    } else {
        format!(" ({})", d.verdict)
    };
    let truth = match p.label {
        SimLabel::Safe => "safe".to_owned(),
        SimLabel::Unsafe => format!("unsafe: {}", p.conflict),
        SimLabel::Unlabelled => "unlabelled".to_owned(),
    };
    let mode = if d.mode == Mode::MotionOnly {
        " [motion only]"
    } else {
        ""
    };
    let tm = &d.timings;
    println!(
        "t {:6.1} s  light {:<6} seen {:<12} P(cross) {p_cross}  {verdict}{mode}{why}  | truth {truth}  | \
         ms: pre {:.2} light {:.2} motion {:.2} fusion {:.2} total {:.2}",
        p.t,
        p.light.name(),
        light_text(d, robot),
        ms(tm.preprocess),
        ms(tm.image),
        ms(tm.motion),
        ms(tm.fusion),
        ms(tm.total),
    );
}

fn percentile(mut v: Vec<f64>, q: f64) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

fn print_summary(played: &[Played]) {
    let labelled: Vec<&Played> = played
        .iter()
        .filter(|p| p.label != SimLabel::Unlabelled)
        .collect();
    let count = |f: &dyn Fn(&Played) -> bool| labelled.iter().filter(|p| f(p)).count();
    let ts = count(&|p| p.decision.cross() && p.label == SimLabel::Safe);
    let fs = count(&|p| p.decision.cross() && p.label == SimLabel::Unsafe);
    let tu = count(&|p| !p.decision.cross() && p.label == SimLabel::Unsafe);
    let fu = count(&|p| !p.decision.cross() && p.label == SimLabel::Safe);
    let n = labelled.len().max(1);
    println!(
        "{} ticks, {} labelled: accuracy {:.1} % (true safe {ts}, false safe {fs}, true unsafe {tu}, \
         false unsafe {fu}); Cross called at {} ticks",
        played.len(),
        labelled.len(),
        100.0 * (ts + tu) as f64 / n as f64,
        played.iter().filter(|p| p.decision.cross()).count()
    );
    let stage = |f: &dyn Fn(&Decision) -> Duration| -> (f64, f64) {
        let v: Vec<f64> = played.iter().map(|p| ms(f(&p.decision))).collect();
        (percentile(v.clone(), 0.5), percentile(v, 1.0))
    };
    let rows: [(&str, (f64, f64)); 5] = [
        ("preprocess", stage(&|d| d.timings.preprocess)),
        ("light (AtteNet)", stage(&|d| d.timings.image)),
        ("motion (IA-TCNN)", stage(&|d| d.timings.motion)),
        ("fusion", stage(&|d| d.timings.fusion)),
        ("whole decision", stage(&|d| d.timings.total)),
    ];
    let text: Vec<String> = rows
        .iter()
        .map(|(name, (p50, max))| format!("{name} {p50:.2} / {max:.2}"))
        .collect();
    println!("latency ms, median / max: {}", text.join(", "));
}

/// The tick the scene picture shows: `--at`, else the first Cross, else
/// the first tick whose truth is unsafe for a reason other than the light.
fn snapshot_index(played: &[Played], at: Option<f64>) -> Result<usize> {
    if played.is_empty() {
        return Err(Error::invalid("demo", "the episode has no decision tick").into());
    }
    if let Some(at) = at {
        let (i, _) = played
            .iter()
            .enumerate()
            .min_by(|a, b| (a.1.t - at).abs().total_cmp(&(b.1.t - at).abs()))
            .expect("not empty");
        return Ok(i);
    }
    let first_cross = played.iter().position(|p| p.decision.cross());
    let first_traffic = played
        .iter()
        .position(|p| p.label == SimLabel::Unsafe && !p.conflict.starts_with("light"));
    Ok(first_cross.or(first_traffic).unwrap_or(played.len() / 2))
}

fn label_color(l: SimLabel) -> RGBColor {
    match l {
        SimLabel::Safe => SAFE,
        SimLabel::Unsafe => UNSAFE,
        SimLabel::Unlabelled => UNLABELLED,
    }
}

fn light_color(l: SimLight) -> RGBColor {
    match l {
        SimLight::Green => SAFE,
        SimLight::Red => UNSAFE,
        SimLight::Yellow => YELLOW,
        SimLight::None => UNLABELLED,
    }
}

fn class_color(class: AgentClass) -> RGBColor {
    match class {
        AgentClass::Pedestrian => RGBColor(120, 60, 160),
        AgentClass::Cyclist => RGBColor(0, 140, 140),
        AgentClass::Car => RGBColor(40, 40, 40),
        AgentClass::Other => RGBColor(140, 100, 40),
    }
}

fn render(
    episode: &Episode,
    played: &[Played],
    snapshot: usize,
    robot: &CrossingPredictor,
) -> Result<Vec<u8>> {
    register_builtin_font()?;
    let mut buf = vec![255u8; (WIDTH * HEIGHT * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (WIDTH, HEIGHT)).into_drawing_area();
        root.fill(&WHITE).map_err(draw_err)?;
        let (title, body) = root.split_vertically(TITLE_H);
        let (scene, timeline) = body.split_vertically(HEIGHT - TITLE_H - TIMELINE_H);
        let p = &played[snapshot];
        let verdict = if p.decision.cross() {
            format!("CROSS (P {:.2})", p.decision.p_cross().unwrap_or(0.0))
        } else {
            format!("DON'T CROSS ({})", p.decision.verdict)
        };
        let text = format!(
            "{} ({} crossing), t = {:.1} s: {verdict}; truth {}",
            episode.id,
            episode.kind.name(),
            p.t,
            p.label.name()
        );
        let style = ("sans-serif", 20)
            .into_font()
            .color(&BLACK)
            .pos(Pos::new(HPos::Center, VPos::Center));
        title
            .draw_text(&text, &style, (WIDTH as i32 / 2, TITLE_H as i32 / 2))
            .map_err(draw_err)?;
        draw_scene(&scene, episode, p, robot)?;
        draw_timeline(&timeline, played, snapshot, robot)?;
        root.present().map_err(draw_err)?;
    }
    png_bytes(&buf, WIDTH, HEIGHT)
}

/// The road seen from above at one tick: x across the road (the robot
/// crosses along +x), y along it.
fn draw_scene<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    episode: &Episode,
    p: &Played,
    robot: &CrossingPredictor,
) -> Result<()> {
    let c = &episode.corridor;
    let len = c.length;
    // Road along the chart's horizontal axis: chart x = world y, chart y = world x.
    let (x0, x1) = (-VIEW_ALONG, VIEW_ALONG);
    let (y0, y1) = (-VIEW_ACROSS, len + VIEW_ACROSS);
    let mut chart = ChartBuilder::on(area)
        .margin(14)
        .x_label_area_size(40)
        .y_label_area_size(56)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc("along the road, m")
        .y_desc("across the road (robot crosses upwards), m")
        .draw()
        .map_err(draw_err)?;
    let plot = |x: f64, y: f64| (y, x); // world (x, y) -> chart (x, y)
    chart
        .draw_series(std::iter::once(Rectangle::new(
            [(x0, 0.0), (x1, len)],
            ROAD.filled(),
        )))
        .map_err(draw_err)?;
    let half = c.width / 2.0;
    let corridor = vec![
        plot(0.0, -half),
        plot(len, -half),
        plot(len, half),
        plot(0.0, half),
        plot(0.0, -half),
    ];
    chart
        .draw_series(std::iter::once(PathElement::new(
            corridor,
            ShapeStyle::from(&PREDICTED).stroke_width(2),
        )))
        .map_err(draw_err)?;
    let grow = 1.5;
    let grown = vec![
        plot(-grow, -half - grow),
        plot(len + grow, -half - grow),
        plot(len + grow, half + grow),
        plot(-grow, half + grow),
        plot(-grow, -half - grow),
    ];
    chart
        .draw_series(std::iter::once(DashedPathElement::new(
            grown,
            6,
            4,
            ShapeStyle::from(&PREDICTED.mix(0.6)),
        )))
        .map_err(draw_err)?;

    // Predicted means and ellipses of every slot the network saw.
    if let Some(pred) = &p.decision.trajectories {
        let (n, steps, dims) = (pred.n_max, pred.t_pred, pred.mean_dims);
        for slot in 0..n {
            let at = |k: usize| slot * steps + k;
            if pred.p_valid[at(0)] < 0.5 {
                continue;
            }
            let mean: Vec<(f64, f64)> = (0..steps)
                .take_while(|&k| pred.p_valid[at(k)] >= 0.5)
                .map(|k| {
                    let i = at(k) * dims;
                    plot(pred.mean[i] as f64, pred.mean[i + 1] as f64)
                })
                .collect();
            for k in (ELLIPSE_EVERY - 1..mean.len()).step_by(ELLIPSE_EVERY) {
                let i = at(k);
                let (mx, my) = (pred.mean[i * dims] as f64, pred.mean[i * dims + 1] as f64);
                let (sx, sy) = (pred.sigma[i * 2] as f64, pred.sigma[i * 2 + 1] as f64);
                // Swap axes for the chart: (y, x) with the same correlation.
                let outline: Vec<(f64, f64)> = ellipse((my, mx), (sy, sx), pred.rho[i] as f64)
                    .into_iter()
                    .filter(|&(x, y)| (x0..=x1).contains(&x) && (y0..=y1).contains(&y))
                    .collect();
                if outline.len() > 2 {
                    chart
                        .draw_series(std::iter::once(Polygon::new(outline, PREDICTED.mix(0.12))))
                        .map_err(draw_err)?;
                }
            }
            let inside: Vec<(f64, f64)> = mean
                .into_iter()
                .filter(|&(x, y)| (x0..=x1).contains(&x) && (y0..=y1).contains(&y))
                .collect();
            chart
                .draw_series(std::iter::once(PathElement::new(
                    inside,
                    ShapeStyle::from(&PREDICTED).stroke_width(2),
                )))
                .map_err(draw_err)?;
        }
    }

    // What the tracker saw over the window: each agent's observed path,
    // its newest position as a dot, coloured by class.
    let rows = &episode.tracks.rows;
    let window_start = p.t - 7.0 * 0.4 - 1e-6;
    let mut paths: HashMap<u64, (AgentClass, Vec<(f64, f64)>)> = HashMap::new();
    let mut sorted: Vec<&_> = rows
        .iter()
        .filter(|r| r.t >= window_start && r.t <= p.t + 1e-6)
        .collect();
    sorted.sort_by(|a, b| a.t.total_cmp(&b.t));
    for TimedDetection { detection: r, .. } in sorted {
        paths
            .entry(r.track_id)
            .or_insert_with(|| (r.class, Vec::new()))
            .1
            .push(plot(r.x as f64, r.y as f64));
    }
    let mut ids: Vec<&u64> = paths.keys().collect();
    ids.sort();
    for id in ids {
        let (class, pts) = &paths[id];
        let color = class_color(*class);
        let pts: Vec<(f64, f64)> = pts
            .iter()
            .copied()
            .filter(|&(x, y)| (x0..=x1).contains(&x) && (y0..=y1).contains(&y))
            .collect();
        if let Some(&last) = pts.last() {
            chart
                .draw_series(std::iter::once(PathElement::new(pts.clone(), color)))
                .map_err(draw_err)?;
            chart
                .draw_series(std::iter::once(Circle::new(last, 4, color.filled())))
                .map_err(draw_err)?;
        }
    }
    // The robot at the kerb and the light it reads.
    chart
        .draw_series(std::iter::once(TriangleMarker::new(
            plot(0.0, 0.0),
            9,
            RGBColor(255, 120, 0).filled(),
        )))
        .map_err(draw_err)?;
    let seen = light_text(&p.decision, robot);
    let light = format!(
        "light: true {}, AtteNet {}",
        p.light.name(),
        if seen == "-" { "not run" } else { &seen }
    );
    chart
        .draw_series(std::iter::once(Circle::new(
            (x0 + 2.0, len + VIEW_ACROSS - 2.0),
            10,
            light_color(p.light).filled(),
        )))
        .map_err(draw_err)?;
    chart
        .draw_series(std::iter::once(Text::new(
            light,
            (x0 + 4.0, len + VIEW_ACROSS - 1.2),
            ("sans-serif", 16).into_font(),
        )))
        .map_err(draw_err)?;
    let legend = "robot (triangle); corridor (blue) and its 1.5 m margin (dashed); \
                  observed: cars black, pedestrians purple, cyclists teal; predicted means and 1-sigma ellipses blue";
    chart
        .draw_series(std::iter::once(Text::new(
            legend,
            (x0 + 1.0, y0 + 1.5),
            ("sans-serif", 13).into_font(),
        )))
        .map_err(draw_err)?;
    Ok(())
}

/// P(cross) over the episode, the threshold, and three bands: the light,
/// the truth and the decision.
fn draw_timeline<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    played: &[Played],
    snapshot: usize,
    robot: &CrossingPredictor,
) -> Result<()> {
    let t0 = played.first().map_or(0.0, |p| p.t);
    let t1 = played.last().map_or(1.0, |p| p.t).max(t0 + 1.0);
    let dt = 0.4;
    let mut chart = ChartBuilder::on(area)
        .margin(14)
        .x_label_area_size(40)
        .y_label_area_size(56)
        .build_cartesian_2d(t0..t1 + dt, -0.95..1.05)
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc("time, s")
        .y_desc("P(cross)")
        .y_labels(6)
        .y_label_formatter(&|v| {
            if *v >= 0.0 {
                format!("{v:.1}")
            } else {
                String::new()
            }
        })
        .draw()
        .map_err(draw_err)?;
    let band = |y: f64, color: &dyn Fn(&Played) -> RGBColor| {
        played
            .iter()
            .map(|p| Rectangle::new([(p.t, y), (p.t + dt, y + 0.22)], color(p).filled()))
            .collect::<Vec<_>>()
    };
    chart
        .draw_series(band(-0.3, &|p| light_color(p.light)))
        .map_err(draw_err)?;
    chart
        .draw_series(band(-0.57, &|p| label_color(p.label)))
        .map_err(draw_err)?;
    chart
        .draw_series(band(-0.84, &|p| {
            if p.decision.cross() { SAFE } else { UNSAFE }
        }))
        .map_err(draw_err)?;
    for (y, name) in [(-0.19, "light"), (-0.46, "truth"), (-0.73, "decision")] {
        chart
            .draw_series(std::iter::once(Text::new(
                name,
                (t0 + 0.2, y + 0.08),
                ("sans-serif", 13).into_font().color(&WHITE),
            )))
            .map_err(draw_err)?;
    }
    let threshold = robot.model().config().threshold as f64;
    chart
        .draw_series(std::iter::once(DashedPathElement::new(
            vec![(t0, threshold), (t1 + dt, threshold)],
            6,
            4,
            ShapeStyle::from(&BLACK.mix(0.6)),
        )))
        .map_err(draw_err)?;
    let line: Vec<(f64, f64)> = played
        .iter()
        .filter_map(|p| p.decision.p_cross().map(|v| (p.t + dt / 2.0, v as f64)))
        .collect();
    chart
        .draw_series(std::iter::once(PathElement::new(
            line,
            ShapeStyle::from(&PREDICTED).stroke_width(2),
        )))
        .map_err(draw_err)?;
    let s = played[snapshot].t + dt / 2.0;
    chart
        .draw_series(std::iter::once(DashedPathElement::new(
            vec![(s, -0.95), (s, 1.05)],
            4,
            4,
            ShapeStyle::from(&RGBColor(255, 120, 0)),
        )))
        .map_err(draw_err)?;
    Ok(())
}
