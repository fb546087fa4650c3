//! `streetcross plot-trajectories`: one window's observed paths, ground
//! truth, predicted means and 1-sigma ellipses, drawn to a PNG.
//!
//! The figure is [`WIDTH`] x [`HEIGHT`] pixels: the chart (equal aspect
//! ratio, metres on both axes) on the left and the legend in its own panel
//! on the right, so the legend never covers data. Text uses the DejaVu Sans
//! subset in `assets/fonts/`, compiled in: no system fonts are read.

use std::collections::BTreeMap;
use std::path::Path;

use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::element::DashedPathElement;
use plotters::prelude::*;
use plotters::style::register_font;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::args::Args;
use super::decide::read_tracks;
use super::error::{CliError, Result};
use streetcross::Error;
use streetcross::eval::eth_ucy::{self, FRAME_DT, SCENES, T_OBS, T_PRED};
use streetcross::eval::trajectory::{Model, TrajectoryWindow};
use streetcross::nets::Network;
use streetcross::nets::baselines::ConstantVelocity;
use streetcross::nets::ia_tcnn::{IaTcnn, Prediction};
use streetcross::scene::Profile;
use streetcross::scene::TimedDetection;
use streetcross::scene::window::Window;

/// Width of the PNG in pixels.
pub const WIDTH: u32 = 1200;

/// Height of the PNG in pixels.
pub const HEIGHT: u32 = 900;

/// A 1-sigma ellipse is drawn at every this many predicted steps (and at
/// the last one).
pub const ELLIPSE_EVERY: usize = 3;

/// The shipped copy of the five test scenes (as for `eval-trajectories`).
const DEFAULT_DATA: &str = "data/eth_ucy";

/// The font every text of the figure uses (and the other pictures').
pub(super) const FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans-subset.ttf");

/// Width of the legend panel on the right.
const LEGEND_W: u32 = 250;
/// Height of the title strip.
const TITLE_H: u32 = 44;
/// Margin around the chart, pixels.
const MARGIN: u32 = 16;
/// Room for the x tick labels and axis name.
const X_LABELS: u32 = 50;
/// Room for the y tick labels and axis name.
const Y_LABELS: u32 = 64;
/// How far past the paths the ellipses may widen the view, in spans.
const MAX_ELLIPSE_MARGIN: f64 = 0.5;
/// Points on an ellipse outline.
const ELLIPSE_POINTS: usize = 48;

const OBSERVED: RGBColor = RGBColor(40, 40, 40);
const TRUTH: RGBColor = RGBColor(0, 150, 70);
const PREDICTED: RGBColor = RGBColor(30, 90, 220);
const BASELINE: RGBColor = RGBColor(225, 110, 20);

/// The trajectory predictor a figure shows.
enum PlotModel {
    Cv,
    Net { net: Box<IaTcnn>, label: String },
}

impl PlotModel {
    fn label(&self) -> String {
        match self {
            PlotModel::Cv => "cv (constant velocity)".into(),
            PlotModel::Net { label, .. } => label.clone(),
        }
    }
}

/// One predicted agent: its last observed position, then per step the
/// mean, the sigmas and the correlation.
struct PredictedTrack {
    start: Option<(f64, f64)>,
    mean: Vec<(f64, f64)>,
    sigma: Vec<(f64, f64)>,
    rho: Vec<f64>,
}

/// Everything one figure shows, in metres.
struct Figure {
    title: String,
    obs_frames: usize,
    observed: Vec<Vec<(f64, f64)>>,
    truth: Vec<Vec<(f64, f64)>>,
    predicted: Vec<PredictedTrack>,
    /// `--with-cv`: the constant-velocity means of the same agents, from
    /// their last observed position.
    baseline: Vec<Vec<(f64, f64)>>,
    notes: Vec<String>,
}

/// `streetcross plot-trajectories`.
pub fn plot_trajectories(mut args: Args) -> Result<()> {
    let weights = args.opt("weights");
    let model_name = args.opt("model");
    let scene = args.opt("scene");
    let window: Option<usize> = args
        .opt("window")
        .map(|s| {
            s.parse()
                .map_err(|_| CliError::Usage(format!("--window {s:?}: expected a window index")))
        })
        .transpose()?;
    let tracks = args.opt("tracks");
    let at: Option<f64> = args
        .opt("at")
        .map(|s| {
            s.parse::<f64>()
                .ok()
                .filter(|t| t.is_finite())
                .ok_or_else(|| CliError::Usage(format!("--at {s:?}: expected seconds")))
        })
        .transpose()?;
    let out = args.req("out")?;
    let with_cv = args.switch("with-cv");
    let data = args.opt("data").unwrap_or_else(|| DEFAULT_DATA.into());
    let threads = super::threads_option(&mut args)?;
    let isa = super::isa_option(&mut args)?;
    args.finish()?;
    if let Some(extra) = args.positionals().first() {
        return Err(CliError::Usage(format!("unexpected argument {extra:?}")));
    }
    let is_png = Path::new(&out)
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("png"));
    if !is_png {
        return Err(CliError::Usage(format!(
            "--out {out:?}: the plot is a PNG, name a .png file"
        )));
    }

    let model = match (weights, model_name) {
        (Some(_), Some(_)) => {
            return Err(CliError::Usage(
                "give --weights or --model, not both".into(),
            ));
        }
        (None, None) => return Err(CliError::Usage("missing --weights W or --model cv".into())),
        (None, Some(m)) if m == "cv" => PlotModel::Cv,
        (None, Some(m)) => {
            return Err(CliError::Usage(format!(
                "--model {m:?}: the only built-in model is cv"
            )));
        }
        (Some(w), None) => load_net(&w, isa)?,
    };

    let figure = match (scene, tracks) {
        (Some(_), Some(_)) => {
            return Err(CliError::Usage("give --scene or --tracks, not both".into()));
        }
        (None, None) => return Err(CliError::Usage("missing --scene S or --tracks T".into())),
        (Some(scene), None) => {
            if at.is_some() {
                return Err(CliError::Usage(
                    "--at goes with --tracks; with --scene, pick a window with --window".into(),
                ));
            }
            scene_figure(&scene, Path::new(&data), window, &model, with_cv, threads)?
        }
        (None, Some(tracks)) => {
            if window.is_some() {
                return Err(CliError::Usage(
                    "--window goes with --scene; with --tracks, pick the time with --at".into(),
                ));
            }
            tracks_figure(&tracks, at, &model, with_cv, threads)?
        }
    };
    write_png(Path::new(&out), &render(&figure)?)
}

/// Loads `path` as an IA-TCNN of the `xy` profile.
fn load_net(path: &str, isa: streetcross::Isa) -> Result<PlotModel> {
    let net = match Network::load(path, isa)? {
        Network::IaTcnn(n) => n,
        Network::Attenet(_) | Network::Arcp(_) | Network::Ncp(_) | Network::Forest(_) => {
            return Err(CliError::Usage(format!(
                "{path} is not an IA-TCNN model: plot-trajectories takes ia_tcnn weights (xy profile)"
            )));
        }
    };
    let c = net.config();
    if c.profile != Profile::Xy {
        return Err(CliError::Usage(format!(
            "{path} is an IA-TCNN of the {} profile: plot-trajectories takes the xy profile",
            c.profile.name()
        )));
    }
    let file = Path::new(path)
        .file_name()
        .map(|f| f.to_string_lossy().into_owned())
        .unwrap_or_else(|| path.to_owned());
    let label = format!("{} ({file})", c.variant.name());
    Ok(PlotModel::Net {
        net: Box::new(net),
        label,
    })
}

/// The figure of window `index` (default: the one with the most scored
/// agents, the earliest of ties) of the test set of `scene`.
fn scene_figure(
    scene: &str,
    data: &Path,
    index: Option<usize>,
    model: &PlotModel,
    with_cv: bool,
    threads: usize,
) -> Result<Figure> {
    if !SCENES.contains(&scene) {
        return Err(CliError::Usage(format!(
            "--scene {scene:?}: expected one of {}",
            SCENES.join(", ")
        )));
    }
    if let PlotModel::Net { net, .. } = model {
        let c = net.config();
        if c.t_obs != T_OBS || c.t_pred != T_PRED {
            return Err(CliError::Usage(format!(
                "the ETH/UCY windows need an IA-TCNN with t_obs {T_OBS} and t_pred {T_PRED}, \
                 this one has t_obs {} and t_pred {}",
                c.t_obs, c.t_pred
            )));
        }
    }
    let scene_data = eth_ucy::load_scene(data, scene, "test", None, eth_ucy::MIN_SCORED)?;
    // Frame ids back from the protocol's times (frame / step * 0.4 s).
    let per_second = scene_data
        .frame_step()
        .unwrap_or(eth_ucy::DEFAULT_FRAME_STEP) as f64
        * eth_ucy::ANNOTATED_FPS;
    let windows = scene_data.windows;
    if windows.is_empty() {
        return Err(Error::invalid(
            data.join(scene).join("test").display().to_string(),
            "no evaluation windows (20 frames with at least 2 agents in all of them)",
        )
        .into());
    }
    let index = match index {
        Some(i) if i < windows.len() => i,
        Some(i) => {
            return Err(CliError::Usage(format!(
                "--window {i}: scene {scene} has {} windows (0 to {})",
                windows.len(),
                windows.len() - 1
            )));
        }
        None => {
            let i = default_window(&windows);
            eprintln!(
                "{scene}: window {i} of {} (the one with the most scored agents, {}; pick another with --window)",
                windows.len(),
                windows[i].scored_count()
            );
            i
        }
    };
    let w = &windows[index];
    let (built, pred) = predict(model, &w.observed, w.observed_times(), FRAME_DT, threads)?;
    let observed = paths(&w.observed);
    let last_seen = |id: u64| observed.get(&id).and_then(|p| p.last().copied());
    // A scored agent has a row at every predicted frame.
    let truth = w
        .scored()
        .map(|a| {
            last_seen(a.track_id)
                .into_iter()
                .chain(
                    a.future
                        .iter()
                        .flatten()
                        .map(|s| (f64::from(s.x), f64::from(s.y))),
                )
                .collect()
        })
        .collect();
    let frame = |t: f64| (t * per_second).round() as i64;
    let title = format!(
        "{scene}, window {index} of {} (frames {}-{}), model {}",
        windows.len(),
        frame(w.frame_times[0]),
        frame(w.frame_times[w.frame_times.len() - 1]),
        model.label()
    );
    let mut notes = vec![
        format!("agents observed: {}", observed.len()),
        format!("agents scored: {}", w.scored_count()),
    ];
    notes.extend(prediction_notes(&built, &pred));
    let baseline = if with_cv {
        cv_lines(&w.observed, w.observed_times(), FRAME_DT, &observed)?
    } else {
        Vec::new()
    };
    Ok(Figure {
        title,
        obs_frames: w.observed_times().len(),
        predicted: tracks_of(&built, &pred, &observed),
        observed: observed.into_values().collect(),
        truth,
        baseline,
        notes,
    })
}

/// The constant-velocity means of every observed agent, each from its last
/// observed position (`--with-cv`).
fn cv_lines(
    detections: &[TimedDetection],
    frames: &[f64],
    dt: f32,
    observed: &BTreeMap<u64, Vec<(f64, f64)>>,
) -> Result<Vec<Vec<(f64, f64)>>> {
    let (built, pred) = predict(&PlotModel::Cv, detections, frames, dt, 1)?;
    Ok(tracks_of(&built, &pred, observed)
        .into_iter()
        .map(|t| t.start.into_iter().chain(t.mean).collect())
        .collect())
}

/// The window with the most scored agents; the earliest of ties.
fn default_window(windows: &[TrajectoryWindow]) -> usize {
    let mut best = 0;
    for (i, w) in windows.iter().enumerate() {
        if w.scored_count() > windows[best].scored_count() {
            best = i;
        }
    }
    best
}

/// The figure of the prediction from the last observed frames of `tracks`
/// at or before `at` (default: the last frame). No ground truth.
fn tracks_figure(
    tracks: &str,
    at: Option<f64>,
    model: &PlotModel,
    with_cv: bool,
    threads: usize,
) -> Result<Figure> {
    let table = read_tracks(tracks)?;
    let t_obs = match model {
        PlotModel::Cv => T_OBS,
        PlotModel::Net { net, .. } => net.config().t_obs,
    };
    let frames = &table.frames_up_to(at, t_obs)?;
    let (first, now) = (frames[0], frames[frames.len() - 1]);
    let dt = (now - first) / (frames.len() - 1) as f64;
    let detections: Vec<TimedDetection> = table
        .rows
        .iter()
        .copied()
        .filter(|d| d.t >= first && d.t <= now)
        .collect();
    let (built, pred) = predict(model, &detections, frames, dt as f32, threads)?;
    let observed = paths(&detections);
    let name = Path::new(tracks)
        .file_name()
        .map(|f| f.to_string_lossy().into_owned())
        .unwrap_or_else(|| tracks.to_owned());
    let title = format!("{name} at t = {now:.2} s, model {}", model.label());
    let mut notes = vec![
        format!("agents observed: {}", observed.len()),
        format!("frames observed: {}", frames.len()),
        "no ground truth (--tracks)".to_owned(),
    ];
    notes.extend(prediction_notes(&built, &pred));
    let baseline = if with_cv {
        cv_lines(&detections, frames, dt as f32, &observed)?
    } else {
        Vec::new()
    };
    Ok(Figure {
        title,
        obs_frames: frames.len(),
        predicted: tracks_of(&built, &pred, &observed),
        observed: observed.into_values().collect(),
        truth: Vec::new(),
        baseline,
        notes,
    })
}

/// Runs `model` on the detections of `frames` (ascending, distinct)
/// through the evaluator's predictor: the window it saw and its prediction
/// (batch 1). A network that observes more frames than there are gets the
/// latest ones, extrapolated as the robot's window would be.
fn predict(
    model: &PlotModel,
    detections: &[TimedDetection],
    frames: &[f64],
    dt: f32,
    threads: usize,
) -> Result<(Window, Prediction)> {
    let model = match model {
        PlotModel::Cv => Model::Cv(ConstantVelocity::new(T_PRED, dt)?),
        PlotModel::Net { net, .. } => Model::IaTcnn(net),
    };
    let mut predictor = model.predictor(Profile::Xy, threads, 1)?;
    let builder = predictor.builder(detections, frames.len())?;
    let built = if frames.len() == builder.t_obs {
        builder.build(detections, frames)?
    } else {
        builder.build_latest(detections)?
    };
    let pred = predictor.predict(std::slice::from_ref(&built))?.clone();
    Ok((built, pred))
}

/// Every agent's observed positions in time order, by track id.
fn paths(detections: &[TimedDetection]) -> BTreeMap<u64, Vec<(f64, f64)>> {
    let mut rows: Vec<&TimedDetection> = detections.iter().collect();
    rows.sort_by(|a, b| {
        (a.detection.track_id.cmp(&b.detection.track_id)).then(a.t.total_cmp(&b.t))
    });
    let mut out: BTreeMap<u64, Vec<(f64, f64)>> = BTreeMap::new();
    for TimedDetection { detection: d, .. } in rows {
        out.entry(d.track_id)
            .or_default()
            .push((f64::from(d.x), f64::from(d.y)));
    }
    out
}

/// The predicted track of every filled slot of `built`.
fn tracks_of(
    built: &Window,
    pred: &Prediction,
    observed: &BTreeMap<u64, Vec<(f64, f64)>>,
) -> Vec<PredictedTrack> {
    let dims = pred.mean_dims;
    let mut out = Vec::new();
    for (slot, id) in built.slots.iter().enumerate() {
        let Some(id) = id else { continue };
        let mut track = PredictedTrack {
            start: observed.get(id).and_then(|p| p.last().copied()),
            mean: Vec::with_capacity(pred.t_pred),
            sigma: Vec::with_capacity(pred.t_pred),
            rho: Vec::with_capacity(pred.t_pred),
        };
        for k in 0..pred.t_pred {
            let o = slot * pred.t_pred + k;
            let (m, s) = (&pred.mean[o * dims..], &pred.sigma[o * dims..]);
            track.mean.push((f64::from(m[0]), f64::from(m[1])));
            track.sigma.push((f64::from(s[0]), f64::from(s[1])));
            track.rho.push(f64::from(pred.rho[o]));
        }
        out.push(track);
    }
    out
}

/// Legend-panel lines about the prediction; dropped agents also on stderr.
fn prediction_notes(built: &Window, pred: &Prediction) -> Vec<String> {
    let predicted = built.slots.iter().flatten().count();
    let mut notes = vec![
        format!("agents predicted: {predicted}"),
        format!("steps predicted: {}", pred.t_pred),
    ];
    if !built.dropped.is_empty() {
        eprintln!(
            "note: {} agents did not fit in {} slots and are not predicted: {:?}",
            built.dropped.len(),
            built.n_max,
            built.dropped
        );
        notes.push(format!("not predicted (N_max): {}", built.dropped.len()));
    }
    notes
}

/// The 1-sigma ellipse of `N(mean, [[sx², ρ sx sy], [ρ sx sy, sy²]])`: the
/// unit circle through the covariance's Cholesky factor.
pub(super) fn ellipse(mean: (f64, f64), sigma: (f64, f64), rho: f64) -> Vec<(f64, f64)> {
    let rho = if rho.is_finite() {
        rho.clamp(-1.0, 1.0)
    } else {
        0.0
    };
    let off = (1.0 - rho * rho).max(0.0).sqrt();
    (0..ELLIPSE_POINTS)
        .map(|i| {
            let a = std::f64::consts::TAU * i as f64 / ELLIPSE_POINTS as f64;
            let (s, c) = a.sin_cos();
            (mean.0 + sigma.0 * c, mean.1 + sigma.1 * (rho * c + off * s))
        })
        .collect()
}

/// `poly` (convex) clipped to the rectangle `x0..x1, y0..y1`
/// (Sutherland-Hodgman): the plotters chart does not clip what it draws.
fn clip(poly: Vec<(f64, f64)>, (x0, x1): (f64, f64), (y0, y1): (f64, f64)) -> Vec<(f64, f64)> {
    // Each edge: inside test and the crossing point of a segment.
    type Inside = fn((f64, f64), f64) -> bool;
    let edges: [(Inside, f64, bool); 4] = [
        (|p, v| p.0 >= v, x0, true),
        (|p, v| p.0 <= v, x1, true),
        (|p, v| p.1 >= v, y0, false),
        (|p, v| p.1 <= v, y1, false),
    ];
    let mut out = poly;
    for (inside, v, on_x) in edges {
        let input = std::mem::take(&mut out);
        let Some(&last) = input.last() else { break };
        let mut prev = last;
        for p in input {
            let cross = |a: (f64, f64), b: (f64, f64)| {
                if on_x {
                    let t = (v - a.0) / (b.0 - a.0);
                    (v, a.1 + t * (b.1 - a.1))
                } else {
                    let t = (v - a.1) / (b.1 - a.1);
                    (a.0 + t * (b.0 - a.0), v)
                }
            };
            match (inside(p, v), inside(prev, v)) {
                (true, true) => out.push(p),
                (true, false) => {
                    out.push(cross(prev, p));
                    out.push(p);
                }
                (false, true) => out.push(cross(prev, p)),
                (false, false) => {}
            }
            prev = p;
        }
    }
    out
}

/// The predicted steps that get an ellipse (0-based).
fn ellipse_steps(t_pred: usize) -> impl Iterator<Item = usize> {
    (0..t_pred).filter(move |k| (k + 1) % ELLIPSE_EVERY == 0 || k + 1 == t_pred)
}

/// Whether a step's ellipse can be drawn.
fn drawable(mean: (f64, f64), sigma: (f64, f64)) -> bool {
    mean.0.is_finite() && mean.1.is_finite() && sigma.0.is_finite() && sigma.1.is_finite()
}

/// The data's bounding box `(x0, x1, y0, y1)`: paths and means, widened
/// for the ellipses by at most [`MAX_ELLIPSE_MARGIN`] times the larger span
/// (at least 4 m), so that an untrained model's huge sigmas cannot shrink
/// the trajectories to a dot (such ellipses are clipped at the frame).
fn bounds(fig: &Figure) -> (f64, f64, f64, f64) {
    fn add(b: &mut (f64, f64, f64, f64), (x, y): (f64, f64)) {
        if x.is_finite() && y.is_finite() {
            *b = (b.0.min(x), b.1.max(x), b.2.min(y), b.3.max(y));
        }
    }
    let empty = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    let mut core = empty;
    for p in fig.observed.iter().chain(&fig.truth).flatten() {
        add(&mut core, *p);
    }
    for t in &fig.predicted {
        t.mean.iter().for_each(|p| add(&mut core, *p));
    }
    fig.baseline
        .iter()
        .flatten()
        .for_each(|p| add(&mut core, *p));
    if !core.0.is_finite() {
        return (-1.0, 1.0, -1.0, 1.0);
    }
    let mut wide = core;
    for t in &fig.predicted {
        for k in ellipse_steps(t.mean.len()) {
            let (m, s) = (t.mean[k], t.sigma[k]);
            if drawable(m, s) {
                add(&mut wide, (m.0 - s.0.abs(), m.1 - s.1.abs()));
                add(&mut wide, (m.0 + s.0.abs(), m.1 + s.1.abs()));
            }
        }
    }
    let pad = ((core.1 - core.0).max(core.3 - core.2) * MAX_ELLIPSE_MARGIN).max(4.0);
    (
        wide.0.max(core.0 - pad),
        wide.1.min(core.1 + pad),
        wide.2.max(core.2 - pad),
        wide.3.min(core.3 + pad),
    )
}

/// `(x0..x1, y0..y1)` covering `b` with 5% padding, widened so that one
/// metre is as long on both axes of a `w x h` pixel plotting area.
fn equal_aspect(b: (f64, f64, f64, f64), w: u32, h: u32) -> ((f64, f64), (f64, f64)) {
    let (w, h) = (f64::from(w.max(1)), f64::from(h.max(1)));
    let span_x = (b.1 - b.0).max(1.0) * 1.1;
    let span_y = (b.3 - b.2).max(1.0) * 1.1;
    let per_pixel = (span_x / w).max(span_y / h);
    let (cx, cy) = ((b.0 + b.1) / 2.0, (b.2 + b.3) / 2.0);
    let (hx, hy) = (per_pixel * w / 2.0, per_pixel * h / 2.0);
    ((cx - hx, cx + hx), (cy - hy, cy + hy))
}

/// A drawing error as the engine's error.
pub(super) fn draw_err(e: impl std::fmt::Display) -> Error {
    Error::invalid("plot", e.to_string())
}

/// Makes the built-in font plotters' "sans-serif" (every picture uses it).
pub(super) fn register_builtin_font() -> Result<()> {
    register_font("sans-serif", FontStyle::Normal, FONT)
        .map_err(|_| Error::invalid("plot", "the built-in font cannot be read"))?;
    Ok(())
}

/// Writes a PNG to `out`, creating missing folders, and says so on stderr.
pub(super) fn write_png(out: &Path, png: &[u8]) -> Result<()> {
    super::create_parent_dir(out)?;
    std::fs::write(out, png).map_err(|e| Error::io(out, e))?;
    eprintln!("wrote {}", out.display());
    Ok(())
}

/// Draws `fig` and encodes it as PNG.
fn render(fig: &Figure) -> Result<Vec<u8>> {
    register_builtin_font()?;
    let mut buf = vec![255u8; (WIDTH * HEIGHT * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (WIDTH, HEIGHT)).into_drawing_area();
        root.fill(&WHITE).map_err(draw_err)?;
        let (title, body) = root.split_vertically(TITLE_H);
        let style = ("sans-serif", 22)
            .into_font()
            .color(&BLACK)
            .pos(Pos::new(HPos::Center, VPos::Center));
        title
            .draw_text(&fig.title, &style, (WIDTH as i32 / 2, TITLE_H as i32 / 2))
            .map_err(draw_err)?;
        let (chart_area, legend_area) = body.split_horizontally(WIDTH - LEGEND_W);
        draw_chart(&chart_area, fig)?;
        draw_legend(&legend_area, fig)?;
        root.present().map_err(draw_err)?;
    }
    png_bytes(&buf, WIDTH, HEIGHT)
}

/// An RGB8 pixel buffer of `width` x `height` encoded as PNG.
pub(super) fn png_bytes(rgb: &[u8], width: u32, height: u32) -> Result<Vec<u8>> {
    let mut png = Vec::new();
    image::ImageEncoder::write_image(
        image::codecs::png::PngEncoder::new(&mut png),
        rgb,
        width,
        height,
        image::ExtendedColorType::Rgb8,
    )
    .map_err(|e| Error::invalid("plot", format!("PNG encoding failed: {e}")))?;
    Ok(png)
}

/// The chart: axes in metres at equal scale, ellipses, then the paths.
fn draw_chart<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, fig: &Figure) -> Result<()> {
    let mut builder = ChartBuilder::on(area);
    builder
        .margin(MARGIN)
        .x_label_area_size(X_LABELS)
        .y_label_area_size(Y_LABELS);
    // The plotting area's size in pixels fixes the ranges' aspect ratio.
    let (w, h) = builder
        .build_cartesian_2d(0.0..1.0f64, 0.0..1.0f64)
        .map_err(draw_err)?
        .plotting_area()
        .dim_in_pixel();
    let ((x0, x1), (y0, y1)) = equal_aspect(bounds(fig), w, h);
    let mut chart = builder
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .x_desc("x (m)")
        .y_desc("y (m)")
        .label_style(("sans-serif", 15))
        .axis_desc_style(("sans-serif", 17))
        .max_light_lines(1)
        .light_line_style(RGBColor(242, 242, 242))
        .bold_line_style(RGBColor(210, 210, 210))
        .draw()
        .map_err(draw_err)?;

    for t in &fig.predicted {
        for k in ellipse_steps(t.mean.len()) {
            let (m, s) = (t.mean[k], t.sigma[k]);
            if !drawable(m, s) {
                continue;
            }
            let outline = clip(ellipse(m, s, t.rho[k]), (x0, x1), (y0, y1));
            if outline.len() < 3 {
                continue;
            }
            chart
                .draw_series([Polygon::new(outline.clone(), PREDICTED.mix(0.10).filled())])
                .map_err(draw_err)?;
            let mut closed = outline;
            closed.push(closed[0]);
            chart
                .draw_series([PathElement::new(
                    closed,
                    PREDICTED.mix(0.55).stroke_width(1),
                )])
                .map_err(draw_err)?;
        }
    }
    for path in &fig.observed {
        draw_path(&mut chart, path, OBSERVED, 2)?;
    }
    for path in &fig.truth {
        draw_path(&mut chart, path, TRUTH, 2)?;
    }
    for line in &fig.baseline {
        chart
            .draw_series(DashedLineSeries::new(
                line.iter()
                    .copied()
                    .filter(|p| p.0.is_finite() && p.1.is_finite()),
                3,
                3,
                BASELINE.stroke_width(2),
            ))
            .map_err(draw_err)?;
    }
    for t in &fig.predicted {
        let line: Vec<(f64, f64)> = t.start.into_iter().chain(t.mean.iter().copied()).collect();
        let line: Vec<(f64, f64)> = line
            .into_iter()
            .filter(|p| p.0.is_finite() && p.1.is_finite())
            .collect();
        chart
            .draw_series(DashedLineSeries::new(
                line.clone(),
                7,
                4,
                PREDICTED.stroke_width(2),
            ))
            .map_err(draw_err)?;
        chart
            .draw_series(
                line.iter()
                    .skip(usize::from(t.start.is_some()))
                    .map(|&p| Circle::new(p, 2, PREDICTED.filled())),
            )
            .map_err(draw_err)?;
    }
    // The current position of every observed agent, on top.
    chart
        .draw_series(
            fig.observed
                .iter()
                .filter_map(|p| p.last())
                .map(|&p| Circle::new(p, 4, OBSERVED.filled())),
        )
        .map_err(draw_err)?;
    Ok(())
}

/// A solid path with a dot at every point.
fn draw_path<DB: DrawingBackend>(
    chart: &mut ChartContext<'_, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
    path: &[(f64, f64)],
    color: RGBColor,
    width: u32,
) -> Result<()> {
    chart
        .draw_series(LineSeries::new(
            path.iter().copied(),
            color.stroke_width(width),
        ))
        .map_err(draw_err)?;
    chart
        .draw_series(path.iter().map(|&p| Circle::new(p, 2, color.filled())))
        .map_err(draw_err)?;
    Ok(())
}

/// The legend panel: one sample per kind of mark, then the notes.
fn draw_legend<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, fig: &Figure) -> Result<()> {
    let left = Pos::new(HPos::Left, VPos::Center);
    let text = ("sans-serif", 16).into_font().color(&BLACK).pos(left);
    let small = ("sans-serif", 14)
        .into_font()
        .color(&RGBColor(70, 70, 70))
        .pos(left);
    let (x, line_end, text_x) = (10, 50, 60);
    let mut y = 40;
    let head = ("sans-serif", 18).into_font().color(&BLACK).pos(left);
    area.draw_text("Legend", &head, (x, y - 12))
        .map_err(draw_err)?;
    y += 24;
    let entry = |y: i32, label: &str| area.draw_text(label, &text, (text_x, y));
    // Observed.
    area.draw(&PathElement::new(
        vec![(x, y), (line_end, y)],
        OBSERVED.stroke_width(2),
    ))
    .map_err(draw_err)?;
    area.draw(&Circle::new((line_end, y), 4, OBSERVED.filled()))
        .map_err(draw_err)?;
    entry(y, &format!("observed ({} frames)", fig.obs_frames)).map_err(draw_err)?;
    y += 28;
    if !fig.truth.is_empty() {
        area.draw(&PathElement::new(
            vec![(x, y), (line_end, y)],
            TRUTH.stroke_width(2),
        ))
        .map_err(draw_err)?;
        entry(y, "ground truth (scored)").map_err(draw_err)?;
        y += 28;
    }
    // Predicted mean.
    area.draw(&DashedPathElement::new(
        vec![(x, y), (line_end, y)],
        7,
        4,
        PREDICTED.stroke_width(2),
    ))
    .map_err(draw_err)?;
    entry(y, "predicted mean").map_err(draw_err)?;
    y += 30;
    if !fig.baseline.is_empty() {
        area.draw(&DashedPathElement::new(
            vec![(x, y), (line_end, y)],
            3,
            3,
            BASELINE.stroke_width(2),
        ))
        .map_err(draw_err)?;
        entry(y, "constant velocity (mean)").map_err(draw_err)?;
        y += 30;
    }
    // Ellipse.
    let sample: Vec<(i32, i32)> = ellipse((30.0, f64::from(y)), (18.0, 9.0), 0.0)
        .into_iter()
        .map(|(a, b)| (a.round() as i32, b.round() as i32))
        .collect();
    area.draw(&Polygon::new(sample.clone(), PREDICTED.mix(0.10).filled()))
        .map_err(draw_err)?;
    let mut closed = sample;
    closed.push(closed[0]);
    area.draw(&PathElement::new(
        closed,
        PREDICTED.mix(0.55).stroke_width(1),
    ))
    .map_err(draw_err)?;
    entry(y, "1-sigma ellipse").map_err(draw_err)?;
    y += 18;
    let t_pred = fig.predicted.first().map_or(T_PRED, |t| t.mean.len());
    let steps: Vec<String> = ellipse_steps(t_pred).map(|k| (k + 1).to_string()).collect();
    let every = format!("at steps {}", steps.join(", "));
    area.draw_text(&every, &small, (text_x, y))
        .map_err(draw_err)?;
    y += 40;
    for note in &fig.notes {
        area.draw_text(note, &small, (x, y)).map_err(draw_err)?;
        y += 20;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ellipse_is_the_one_sigma_contour() {
        // Every point p satisfies (p - m)^T Sigma^-1 (p - m) = 1.
        let (m, s, rho) = ((1.0, -2.0), (0.5, 2.0), 0.6);
        for (x, y) in ellipse(m, s, rho) {
            let (u, v) = ((x - m.0) / s.0, (y - m.1) / s.1);
            let q = (u * u - 2.0 * rho * u * v + v * v) / (1.0 - rho * rho);
            assert!((q - 1.0).abs() < 1e-9, "{q}");
        }
    }

    #[test]
    fn clipping_keeps_the_inside() {
        let square = vec![(-2.0, -2.0), (2.0, -2.0), (2.0, 2.0), (-2.0, 2.0)];
        let got = clip(square, (-1.0, 1.0), (0.0, 3.0));
        assert!(
            got.iter()
                .all(|p| (-1.0..=1.0).contains(&p.0) && (0.0..=3.0).contains(&p.1))
        );
        assert_eq!(got.len(), 4);
        assert!(
            clip(
                vec![(5.0, 5.0), (6.0, 5.0), (6.0, 6.0)],
                (0.0, 1.0),
                (0.0, 1.0)
            )
            .is_empty()
        );
    }

    #[test]
    fn equal_aspect_has_one_scale() {
        let ((x0, x1), (y0, y1)) = equal_aspect((0.0, 10.0, 0.0, 2.0), 800, 600);
        assert!(((x1 - x0) / 800.0 - (y1 - y0) / 600.0).abs() < 1e-12);
        assert!(x0 < 0.0 && x1 > 10.0 && y0 < 0.0 && y1 > 2.0);
    }

    #[test]
    fn ellipses_every_third_step_and_the_last() {
        assert_eq!(ellipse_steps(12).collect::<Vec<_>>(), [2, 5, 8, 11]);
        assert_eq!(ellipse_steps(4).collect::<Vec<_>>(), [2, 3]);
    }
}
