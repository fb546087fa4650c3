//! `streetcross compare` and the check behind `run --check`.

use std::collections::BTreeMap;
use std::path::Path;

use super::args::Args;
use super::error::{CliError, Result};
use streetcross::Error;
use streetcross::io::tensor::Tensor;
use streetcross::io::tensor_file::read_tensors;

/// The fp32 golden tolerance (`docs/contract.md#golden-files-and-tolerance`).
pub const DEFAULT_TOL: f32 = 1e-4;

pub fn compare(mut args: Args) -> Result<()> {
    let tol = args.parsed("tol", DEFAULT_TOL)?;
    args.finish()?;
    let [got, want] = args.positionals() else {
        return Err(CliError::Usage("compare takes two files: GOT WANT".into()));
    };
    let got_t = read_tensors(Path::new(got))?;
    let want_t = read_tensors(Path::new(want))?;
    let names: Vec<&str> = want_t.keys().map(String::as_str).collect();
    check(&got_t, &want_t, &names, tol, want)
}

/// Compares `names` of `got` against `want`, prints one line per tensor, and
/// fails if any is missing, differs in shape, or is outside the tolerance.
pub fn check(
    got: &BTreeMap<String, Tensor>,
    want: &BTreeMap<String, Tensor>,
    names: &[&str],
    tol: f32,
    want_source: &str,
) -> Result<()> {
    let mut problems = Vec::new();
    println!(
        "{:<16} {:>16} {:>12} {:>10}",
        "tensor", "shape", "max |diff|", "vs tol"
    );
    for &name in names {
        let Some(w) = want.get(name) else {
            problems.push(format!("{want_source} has no tensor {name}"));
            continue;
        };
        let Some(g) = got.get(name) else {
            problems.push(format!("output has no tensor {name}"));
            continue;
        };
        if g.shape != w.shape {
            problems.push(format!(
                "{name}: shape {:?}, reference {:?}",
                g.shape, w.shape
            ));
            continue;
        }
        let (mut max_abs, mut max_ratio) = (0.0f32, 0.0f32);
        for (&a, &b) in g.data.iter().zip(&w.data) {
            let d = (a - b).abs();
            let ratio = if d.is_nan() {
                f32::INFINITY
            } else {
                d / (tol * b.abs().max(1.0))
            };
            max_abs = max_abs.max(d);
            max_ratio = max_ratio.max(ratio);
        }
        let verdict = if max_ratio <= 1.0 { "ok" } else { "FAIL" };
        println!(
            "{name:<16} {:>16} {max_abs:>12.3e} {:>9.3}x {verdict}",
            format!("{:?}", g.shape),
            max_ratio
        );
        if max_ratio > 1.0 {
            problems.push(format!(
                "{name}: max |diff| {max_abs:.3e} is {max_ratio:.2}x the tolerance {tol:e}"
            ));
        }
    }
    if problems.is_empty() {
        println!("all {} tensors within tolerance {tol:e}", names.len());
        Ok(())
    } else {
        Err(Error::Invalid {
            what: "comparison".into(),
            problems,
        }
        .into())
    }
}
