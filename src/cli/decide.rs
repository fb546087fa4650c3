//! `streetcross decide` and `streetcross predict`: the crossing decision and
//! the trajectories, replayed from a track file.

use std::path::{Path, PathBuf};

use super::args::Args;
use super::error::{CliError, Result};
use serde_json::json;
use streetcross::Error;
use streetcross::crossing::{
    CrossingPredictor, Decision, Light, LightState, Mode, Safety, untrained,
};
use streetcross::io::image::{Rgb, decode_file};
use streetcross::io::tracks::{
    SOCIAL_GAN_FPS, TrackTable, parse_csv, parse_social_gan, read_csv, read_social_gan,
};
use streetcross::kernels::ThreadPool;
use streetcross::nets::Network;
use streetcross::nets::ia_tcnn::IaTcnn;
use streetcross::scene::window::WindowBuilder;

/// Reads a track file: `.csv` (t,track_id,class,x,y,v,yaw) or the ETH/UCY
/// Social-GAN text format (anything else); `-` reads standard input, as CSV
/// when its first line is the CSV header and as Social-GAN text otherwise.
pub fn read_tracks(path: &str) -> streetcross::Result<TrackTable> {
    if path == "-" {
        let mut text = String::new();
        std::io::Read::read_to_string(&mut std::io::stdin(), &mut text)
            .map_err(|e| streetcross::Error::io("<stdin>", e))?;
        let is_csv = text.trim_start().starts_with("t,");
        return if is_csv {
            parse_csv(&text, "<stdin>")
        } else {
            parse_social_gan(&text, "<stdin>", SOCIAL_GAN_FPS)
        };
    }
    let p = Path::new(path);
    if p.extension().is_some_and(|e| e.eq_ignore_ascii_case("csv")) {
        read_csv(p)
    } else {
        read_social_gan(p, SOCIAL_GAN_FPS)
    }
}

/// Camera frames of a replay: one image for every tick, or a directory of
/// frames named by their timestamp in seconds (`12.4.jpg`).
enum Camera {
    None,
    Still(Rgb),
    Frames(Vec<(f64, PathBuf)>),
}

impl Camera {
    fn open(image: Option<String>, frames: Option<String>) -> Result<Camera> {
        match (image, frames) {
            (Some(_), Some(_)) => Err(CliError::Usage("give --image or --frames, not both".into())),
            (Some(i), None) => Ok(Camera::Still(decode_file(Path::new(&i))?)),
            (None, Some(dir)) => {
                let read = std::fs::read_dir(&dir).map_err(|e| Error::io(&dir, e))?;
                let mut frames = Vec::new();
                for entry in read {
                    let path = entry.map_err(|e| Error::io(&dir, e))?.path();
                    let t = path
                        .file_stem()
                        .and_then(|s| s.to_str())
                        .and_then(|s| s.parse::<f64>().ok());
                    if let Some(t) = t.filter(|t| t.is_finite()) {
                        frames.push((t, path));
                    }
                }
                if frames.is_empty() {
                    return Err(Error::invalid(
                        dir,
                        "no frames named by their timestamp (e.g. 12.4.jpg)",
                    )
                    .into());
                }
                frames.sort_by(|a, b| a.0.total_cmp(&b.0));
                Ok(Camera::Frames(frames))
            }
            (None, None) => Ok(Camera::None),
        }
    }

    /// The frame to use at `t`: the newest at or before it. A frame that
    /// cannot be read counts as no image (the decision is then fail-safe).
    fn at(&self, t: f64, max_age: f64) -> (Option<Rgb>, Option<String>) {
        match self {
            Camera::None => (None, None),
            Camera::Still(img) => (Some(img.clone()), None),
            Camera::Frames(frames) => {
                let Some((ft, path)) = frames.iter().rev().find(|(ft, _)| *ft <= t) else {
                    return (None, None);
                };
                if t - ft > max_age {
                    return (None, None);
                }
                match decode_file(path) {
                    Ok(img) => (Some(img), None),
                    Err(e) => (None, Some(e.to_string())),
                }
            }
        }
    }
}

pub fn decide(mut args: Args) -> Result<()> {
    let weights = args.req("weights")?;
    let tracks_path = args.req("tracks")?;
    let image = args.opt("image");
    let frames = args.opt("frames");
    let motion_only = args.opt("motion-only");
    let as_json = args.switch("json");
    let allow_untrained = args.switch("allow-untrained");
    let threads = super::threads_option(&mut args)?;
    args.finish()?;

    let table = read_tracks(&tracks_path)?;
    let camera = Camera::open(image, frames)?;
    let mut robot = CrossingPredictor::load(&weights, threads)?;
    if let Some(m) = motion_only {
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
    let max_detections = table.track_ids().len().max(1);
    let mut tracks = robot.tracker(max_detections)?;
    let mut frame = Vec::with_capacity(max_detections);
    let classes: Vec<String> = robot
        .model()
        .attenet()
        .map(|a| a.config().classes.clone())
        .unwrap_or_default();
    let mut d = Decision::default();
    let rows = &table.rows;
    let mut order: Vec<usize> = (0..rows.len()).collect();
    order.sort_by(|&a, &b| rows[a].t.total_cmp(&rows[b].t));
    let mut i = 0;
    while i < order.len() {
        let t = rows[order[i]].t;
        frame.clear();
        while i < order.len() && rows[order[i]].t == t {
            frame.push(rows[order[i]].detection);
            i += 1;
        }
        // A frame the tracker refuses is reported; the decision then sees
        // the window without it.
        let refused = tracks.push_frame(t, &frame).err();
        let (img, camera_error) = camera.at(t, 1.0);
        let window = tracks.window()?;
        robot.decide_into(img.as_ref(), None, window, t, &mut d);
        let out = Printed {
            refused: refused.as_ref(),
            camera: camera_error.as_deref(),
            classes: &classes,
        };
        print_decision(t, &d, &out, as_json);
    }
    Ok(())
}

/// The loud warning of every command that runs untrained weights.
pub fn warn_untrained(trained_on: &str) {
    eprintln!(
        "WARNING: UNTRAINED model (trained_on: {trained_on:?}): its outputs are not predictions"
    );
}

/// What a tick reports beside its decision.
struct Printed<'a> {
    refused: Option<&'a Error>,
    camera: Option<&'a str>,
    /// The image model's class names, for a light state of another name.
    classes: &'a [String],
}

/// The light's state by name: the model's own class name for a state
/// outside off/red/green/yellow.
fn light_name(l: &Light, classes: &[String]) -> String {
    match l.state {
        LightState::Other(i) => classes
            .get(i)
            .cloned()
            .unwrap_or_else(|| l.state.to_string()),
        s => s.to_string(),
    }
}

fn print_decision(t: f64, d: &Decision, out: &Printed, as_json: bool) {
    let Printed {
        refused,
        camera,
        classes,
    } = *out;
    let ms = |x: std::time::Duration| x.as_secs_f64() * 1e3;
    // 0 when no model ran (or its output was not finite), as before.
    let p_cross = d.p_cross().unwrap_or(0.0);
    if as_json {
        let doc = json!({
            "t": t,
            "cross": d.cross(),
            "verdict": if d.cross() { "Cross" } else { "DontCross" },
            "p_cross": p_cross,
            "mode": format!("{:?}", d.mode),
            "reason": d.verdict.to_string(),
            "light": d.light.as_ref().map(|l| json!({
                "state": light_name(l, classes),
                "class": l.class,
                "probs": l.probs,
            })),
            "dropped_agents": d.dropped_agents,
            "refused_frame": refused.map(|e| e.to_string()),
            "camera_error": camera,
            "timings_ms": {
                "preprocess": ms(d.timings.preprocess),
                "motion": ms(d.timings.motion),
                "image": ms(d.timings.image),
                "fusion": ms(d.timings.fusion),
                "total": ms(d.timings.total),
            },
        });
        println!("{doc}");
        return;
    }
    let verdict = if d.cross() {
        "CROSS      "
    } else {
        "DON'T CROSS"
    };
    let light = d
        .light
        .as_ref()
        .map(|l| format!("  light {}", light_name(l, classes)))
        .unwrap_or_default();
    let mode = if d.mode == Mode::MotionOnly {
        "  [motion only]"
    } else {
        ""
    };
    println!(
        "t={t:>8.2}  {verdict}  p_cross {:.3}{light}{mode}  dropped {}  {:.1} ms  ({})",
        p_cross,
        d.dropped_agents.len(),
        ms(d.timings.total),
        d.verdict
    );
    if let Some(e) = refused {
        println!("           frame refused: {e}");
    }
    if let Some(e) = camera {
        println!("           camera frame unreadable: {e}");
    }
}

pub fn predict(mut args: Args) -> Result<()> {
    let weights = args.req("weights")?;
    let tracks_path = args.req("tracks")?;
    let at: Option<f64> = args
        .opt("at")
        .map(|s| s.parse())
        .transpose()
        .map_err(|_| CliError::Usage("--at takes seconds".into()))?;
    let as_json = args.switch("json");
    let threads = super::threads_option(&mut args)?;
    let isa = super::isa_option(&mut args)?;
    args.finish()?;

    let table = read_tracks(&tracks_path)?;
    let net = match Network::load(&weights, isa)? {
        Network::IaTcnn(n) => n,
        Network::Arcp(a) => {
            return Err(CliError::Usage(format!(
                "{weights} is an arcp model: predict takes IA-TCNN weights (the motion stream alone){}",
                if a.tcnn().is_some() {
                    ""
                } else {
                    ", and this one has none"
                }
            )));
        }
        other @ (Network::Attenet(_) | Network::Ncp(_) | Network::Forest(_)) => {
            return Err(CliError::Usage(format!(
                "{weights} is an {} model, not ia_tcnn",
                other.name()
            )));
        }
    };
    if untrained(&net.config().trained_on) {
        warn_untrained(&net.config().trained_on);
    }
    predict_with(&net, &table, at, as_json, threads)
}

fn predict_with(
    net: &IaTcnn,
    table: &TrackTable,
    at: Option<f64>,
    as_json: bool,
    threads: usize,
) -> Result<()> {
    let c = net.config();
    let frames = &table.frames_up_to(at, c.t_obs)?;
    let builder = WindowBuilder::new(c.n_max, c.t_obs, c.profile)?;
    let window = if frames.len() == c.t_obs {
        builder.build(&table.rows, frames)?
    } else {
        let d: Vec<_> = table
            .rows
            .iter()
            .copied()
            .filter(|d| d.t <= frames[frames.len() - 1])
            .collect();
        builder.build_latest(&d)?
    };
    let pool = ThreadPool::new(threads)?;
    let mut ws = net.workspace(1);
    let p = net.forward(&pool, &window.data, &window.mask, &mut ws)?;
    let now = *frames.last().unwrap_or(&0.0);
    let dt = (frames[frames.len() - 1] - frames[0]) / (frames.len() - 1) as f64;
    let dims = p.mean_dims;
    let mut tracks = Vec::new();
    if !as_json {
        println!(
            "track_id,step,t,x,y{},sigma_x,sigma_y,rho,p_valid",
            if dims == 3 { ",v" } else { "" }
        );
    }
    for (slot, id) in window.slots.iter().enumerate() {
        let Some(id) = id else { continue };
        let mut steps = Vec::new();
        for k in 0..c.t_pred {
            let o = slot * c.t_pred + k;
            let m = &p.mean[o * dims..(o + 1) * dims];
            let s = &p.sigma[o * dims..(o + 1) * dims];
            let t = now + dt * (k + 1) as f64;
            if as_json {
                steps.push(json!({"t": t, "mean": m, "sigma": s, "rho": p.rho[o], "p_valid": p.p_valid[o]}));
            } else {
                let v = if dims == 3 {
                    format!(",{}", m[2])
                } else {
                    String::new()
                };
                println!(
                    "{id},{},{t:.3},{},{}{v},{},{},{},{}",
                    k + 1,
                    m[0],
                    m[1],
                    s[0],
                    s[1],
                    p.rho[o],
                    p.p_valid[o]
                );
            }
        }
        tracks.push(json!({"track_id": id, "steps": steps}));
    }
    if as_json {
        let doc =
            json!({"t_now": now, "dt": dt, "tracks": tracks, "dropped_agents": window.dropped});
        println!("{}", serde_json::to_string_pretty(&doc).unwrap_or_default());
    } else if !window.dropped.is_empty() {
        eprintln!(
            "note: {} agents did not fit in {} slots: {:?}",
            window.dropped.len(),
            c.n_max,
            window.dropped
        );
    }
    Ok(())
}
