//! `streetcross classify`: traffic-light state of camera images.

use std::path::Path;

use super::args::Args;
use super::error::{CliError, Result};
use serde_json::{Map, Value, json};
use streetcross::Error;
use streetcross::io::image::{Roi, decode_file};
use streetcross::kernels::ThreadPool;
use streetcross::nets::attenet::Attenet;

pub fn classify(mut args: Args) -> Result<()> {
    let weights = args.req("weights")?;
    let as_json = args.switch("json");
    let region = args.opt("roi").map(|v| parse_roi(&v)).transpose()?;
    let threads = super::threads_option(&mut args)?;
    let isa = super::isa_option(&mut args)?;
    args.finish()?;
    let images = args.positionals();
    if images.is_empty() {
        return Err(CliError::Usage("classify needs at least one image".into()));
    }
    let net = Attenet::load(&weights, isa)?;
    let c = net.config();
    if streetcross::crossing::untrained(&c.trained_on) {
        super::decide::warn_untrained(&c.trained_on);
    }
    let pre = c.preprocess();
    let pool = ThreadPool::new(threads)?;
    let mut ws = net.workspace(1);
    let mut input = vec![0.0; c.size * c.size * 3];
    let mut scratch = Vec::new();
    let mut results = Vec::with_capacity(images.len());
    let mut failed = 0usize;
    for path in images {
        // One bad image is reported and the rest still run.
        let outcome = decode_file(Path::new(path))
            .and_then(|img| match region {
                Some(r) => pre.apply_region(&img, r, &mut input, &mut scratch),
                None => pre.apply(&img, &mut input, &mut scratch),
            })
            .and_then(|()| net.forward(&pool, &input, &mut ws).cloned());
        match outcome {
            Ok(out) => {
                let best = out.best(0);
                let probs: Map<String, Value> = out
                    .classes
                    .iter()
                    .zip(&out.probs)
                    .map(|(name, &p)| (name.clone(), json!(p)))
                    .collect();
                if !as_json {
                    let listed: Vec<String> = out
                        .classes
                        .iter()
                        .zip(&out.probs)
                        .map(|(name, p)| format!("{name} {p:.3}"))
                        .collect();
                    println!("{path}: {} ({})", out.classes[best], listed.join(", "));
                }
                results.push(json!({"image": path, "state": out.classes[best], "probs": probs}));
            }
            Err(e) => {
                failed += 1;
                if !as_json {
                    println!("{path}: error: {e}");
                }
                results.push(json!({"image": path, "error": e.to_string()}));
            }
        }
    }
    if as_json {
        let mut doc = json!({"weights": weights, "classes": c.classes, "results": results});
        if let Some(r) = region {
            doc["roi"] = json!({"x": r.x, "y": r.y, "width": r.width, "height": r.height});
        }
        println!("{}", serde_json::to_string_pretty(&doc).unwrap_or_default());
    }
    if failed > 0 {
        return Err(Error::invalid(
            "classify",
            format!(
                "{failed} of {} images could not be classified",
                images.len()
            ),
        )
        .into());
    }
    Ok(())
}

/// `--roi x,y,w,h`: four integers, the region not empty. Whether it fits an
/// image is checked per image.
fn parse_roi(text: &str) -> Result<Roi> {
    let bad = |why: &str| {
        CliError::Usage(format!(
            "--roi {text:?}: {why}; expected x,y,width,height in pixels (e.g. 120,40,32,80)"
        ))
    };
    let numbers: Vec<usize> = text
        .split(',')
        .map(|t| t.trim().parse::<usize>())
        .collect::<std::result::Result<_, _>>()
        .map_err(|_| bad("not four integers >= 0"))?;
    let [x, y, width, height] = numbers[..] else {
        return Err(bad("not four integers >= 0"));
    };
    if width == 0 || height == 0 {
        return Err(bad("the region is empty"));
    }
    Ok(Roi {
        x,
        y,
        width,
        height,
    })
}
