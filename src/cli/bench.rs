//! `streetcross bench`: times the engine's forward pass on random inputs of
//! the right shape, workspace reused, for the side-by-side comparison
//! (`tools/compare_runtimes.py`) and quick checks.

use std::time::Instant;

use super::args::Args;
use super::error::{CliError, Result};
use serde_json::json;
use streetcross::Error;
use streetcross::io::image::{MAX_DIMENSION, Rgb};
use streetcross::io::weights::WeightFile;
use streetcross::kernels::ThreadPool;
use streetcross::kernels::calibrate::Selection;
use streetcross::nets::arcp::ArcpInputs;
use streetcross::nets::config::Frame;
use streetcross::nets::{Network, random_weights};

pub fn bench(mut args: Args) -> Result<()> {
    let network = args.req("network")?;
    let weights = args.opt("weights");
    let config = args.opt("config");
    let batch: usize = args.parsed("batch", 1)?;
    let iters: usize = args.parsed("iters", 100)?;
    let warmup: usize = args.parsed("warmup", 5)?;
    let valid: Option<usize> = args.parsed_opt("valid")?;
    let frame = args
        .opt("preprocess")
        .map(|v| parse_frame(&v))
        .transpose()?;
    let as_json = args.switch("json");
    let calibrate = args.switch("calibrate");
    let threads = super::threads_option(&mut args)?;
    let isa = super::isa_option(&mut args)?;
    args.finish()?;
    if batch == 0 || iters == 0 {
        return Err(CliError::Usage(
            "--batch and --iters must be at least 1".into(),
        ));
    }
    let file = match (weights, config) {
        (Some(w), None) => WeightFile::open(w.as_ref())?,
        (None, Some(c)) => {
            let text = std::fs::read_to_string(&c).map_err(|e| Error::io(&c, e))?;
            let obj = match serde_json::from_str(&text) {
                Ok(serde_json::Value::Object(o)) => o,
                _ => return Err(Error::invalid(c, "not a JSON object").into()),
            };
            random_weights(&obj, 1)?
        }
        _ => {
            return Err(CliError::Usage(
                "give --weights W or --config C.json".into(),
            ));
        }
    };
    let pool = ThreadPool::new(threads)?;
    let mut net = Network::from_weights(&file, isa)?;
    if calibrate {
        // Each conv layer's algorithm timed at this call's threads and
        // batch: an agent-frame IA-TCNN runs one sequence per valid agent.
        let tcnn = net.ia_tcnn().map(|t| t.config());
        let agent = tcnn.is_some_and(|c| c.frame == Frame::Agent);
        let agents = match (agent, valid) {
            (true, Some(v)) => v.max(1),
            (true, None) => tcnn.map_or(1, |c| c.n_max),
            (false, _) => 1,
        };
        let selection = Selection::Measure {
            pool: &pool,
            batch,
            agents,
        };
        net = Network::from_weights_with(&file, isa, selection)?;
    }
    if net.name() != network {
        return Err(CliError::Usage(format!(
            "--network {network}, but the weights hold {}",
            net.name()
        )));
    }
    if matches!(net, Network::Ncp(_) | Network::Forest(_)) {
        return Err(CliError::Usage(format!(
            "bench times ia_tcnn, attenet and arcp networks, not {}",
            net.name()
        )));
    }
    if frame.is_some() && !matches!(net, Network::Attenet(_)) {
        return Err(CliError::Usage("--preprocess is for AtteNet".into()));
    }
    let mut rng = 0x2545_F491_4F6C_DD1Du64;
    let mut random = |n: usize, scale: f32| -> Vec<f32> {
        (0..n)
            .map(|_| {
                rng ^= rng << 13;
                rng ^= rng >> 7;
                rng ^= rng << 17;
                scale * ((rng >> 40) as f32 / (1u64 << 23) as f32 - 1.0)
            })
            .collect()
    };
    // Every slot observed in every frame (the most work a scene-frame
    // window can be), or with --valid the first N slots of each window and
    // the others empty (in the agent frame the work grows with the agents).
    let n_max = match &net {
        Network::IaTcnn(n) => Some(n.config().n_max),
        Network::Arcp(n) => n.tcnn().map(|t| t.config().n_max),
        Network::Attenet(_) | Network::Ncp(_) | Network::Forest(_) => None,
    };
    let valid = match (valid, n_max) {
        (None, _) => n_max.unwrap_or(0),
        (Some(v), Some(n)) if v <= n => v,
        (Some(v), Some(n)) => {
            return Err(CliError::Usage(format!(
                "--valid {v}: the network has {n} slots"
            )));
        }
        (Some(_), None) => {
            return Err(CliError::Usage(
                "--valid is for networks with an IA-TCNN".into(),
            ));
        }
    };
    let mask_of = |len: usize, t_obs: usize, n_max: usize| -> Vec<f32> {
        (0..len)
            .map(|i| {
                if (i / t_obs) % n_max < valid {
                    1.0
                } else {
                    0.0
                }
            })
            .collect()
    };
    let mut times = Vec::with_capacity(iters);
    let mut time = |f: &mut dyn FnMut() -> streetcross::Result<()>| -> Result<()> {
        for _ in 0..warmup {
            f()?;
        }
        for _ in 0..iters {
            let started = Instant::now();
            f()?;
            times.push(started.elapsed().as_secs_f64() * 1e3);
        }
        Ok(())
    };
    match &net {
        Network::IaTcnn(n) => {
            let window = random(n.window_len(batch), 5.0);
            let mask = mask_of(n.mask_len(batch), n.config().t_obs, n.config().n_max);
            let mut ws = n.workspace(batch);
            time(&mut || n.forward(&pool, &window, &mask, &mut ws).map(|_| ()))?;
        }
        Network::Attenet(n) => {
            let s = n.config().size;
            let mut image = random(batch * s * s * 3, 2.0);
            let mut ws = n.workspace(batch);
            match frame {
                // Each call preprocesses one camera image per batch element
                // (the config's fit), then runs the network.
                Some((width, height)) => {
                    let pixels = random(width * height * 3, 1.0);
                    let rgb = Rgb {
                        width,
                        height,
                        data: pixels.iter().map(|v| (v + 1.0) * 127.5).collect(),
                    };
                    let pre = n.config().preprocess();
                    let mut scratch = Vec::new();
                    time(&mut || {
                        for input in image.chunks_exact_mut(s * s * 3) {
                            pre.apply(&rgb, input, &mut scratch)?;
                        }
                        n.forward(&pool, &image, &mut ws).map(|_| ())
                    })?;
                }
                None => time(&mut || n.forward(&pool, &image, &mut ws).map(|_| ()))?,
            }
        }
        Network::Arcp(n) => {
            let (window, mask) = match n.tcnn() {
                Some(t) => (
                    random(t.window_len(batch), 5.0),
                    mask_of(t.mask_len(batch), t.config().t_obs, t.config().n_max),
                ),
                None => (Vec::new(), Vec::new()),
            };
            let image = n
                .attenet()
                .map(|a| random(batch * a.config().size * a.config().size * 3, 2.0));
            let mut ws = n.workspace(batch);
            time(&mut || {
                let inputs = ArcpInputs {
                    window: n.tcnn().map(|_| window.as_slice()),
                    mask: n.tcnn().map(|_| mask.as_slice()),
                    image: image.as_deref(),
                };
                n.forward(&pool, inputs, &mut ws).map(|_| ())
            })?;
        }
        // Refused above.
        Network::Ncp(_) | Network::Forest(_) => {}
    }
    times.sort_by(f64::total_cmp);
    let at = |q: f64| times[((times.len() - 1) as f64 * q).round() as usize];
    let (median, p90) = (at(0.5), at(0.9));
    if as_json {
        let mut doc = json!({"network": net.name(), "batch": batch, "threads": threads, "isa": isa.name(),
                         "iters": iters, "median_ms": median, "p90_ms": p90,
                         "calibrated": calibrate, "conv_algorithms": conv_algorithms(&net)});
        if n_max.is_some() {
            doc["valid_slots"] = valid.into();
        }
        if let Some((w, h)) = frame {
            doc["preprocess"] = format!("{w}x{h}").into();
        }
        println!("{doc}");
    } else {
        let slots = match n_max {
            Some(n) => format!(", {valid} of {n} slots observed"),
            None => String::new(),
        };
        let pre = match (frame, &net) {
            (Some((w, h)), Network::Attenet(n)) => {
                format!(", preprocessing {w}x{h} ({})", n.config().fit.name())
            }
            _ => String::new(),
        };
        println!(
            "{}: batch {batch}{slots}{pre}, {threads} thread(s), {isa} path, {iters} calls: median {median:.3} ms, p90 {p90:.3} ms",
            net.name()
        );
    }
    Ok(())
}

/// `--preprocess WxH`: a camera image size, each side in 1..=MAX_DIMENSION.
fn parse_frame(text: &str) -> Result<(usize, usize)> {
    let size = text
        .split_once(['x', 'X'])
        .and_then(|(w, h)| Some((w.trim().parse().ok()?, h.trim().parse().ok()?)))
        .filter(|&(w, h): &(usize, usize)| {
            (1..=MAX_DIMENSION as usize).contains(&w) && (1..=MAX_DIMENSION as usize).contains(&h)
        });
    size.ok_or_else(|| {
        CliError::Usage(format!(
            "--preprocess {text:?}: expected WIDTHxHEIGHT in pixels, each 1..={MAX_DIMENSION} (e.g. 40x91)"
        ))
    })
}

/// The algorithm of every conv layer chosen at load, in order: IA-TCNN's
/// causal convs, then AtteNet's 3x3 convs.
fn conv_algorithms(net: &Network) -> Vec<&'static str> {
    let mut names = net.ia_tcnn().map_or(Vec::new(), |t| t.conv_algorithms());
    if let Some(a) = net.attenet() {
        names.extend(a.conv3x3_choices().iter().map(|(_, c)| c.chosen.name()));
    }
    names
}
