//! `streetcross run`: a network on named tensors, per SPEC section 4.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;
use std::time::Instant;

use super::args::Args;
use super::compare;
use streetcross::io::tensor_file::{read_tensors, write_tensors};
use streetcross::io::weights::Tensor;
use streetcross::kernels::ThreadPool;
use streetcross::nets::Network;
use streetcross::nets::attenet::Attenet;
use streetcross::nets::ia_tcnn::IaTcnn;
use streetcross::{Error, Result};

/// An output tensor: name, shape, values.
type Output = (&'static str, Vec<usize>, Vec<f32>);

pub fn run(mut args: Args) -> Result<()> {
    let weights = args.req("weights")?;
    let input = args.req("input")?;
    let output = args.req("output")?;
    let threads = super::threads_option(&mut args)?;
    let isa = super::isa_option(&mut args)?;
    let check = args.opt("check");
    let tol = args.parsed("tol", compare::DEFAULT_TOL)?;
    args.finish()?;

    let net = Network::load(&weights, isa)?;
    let inputs = read_tensors(Path::new(&input))?;
    let pool = ThreadPool::new(threads)?;
    let started = Instant::now();
    let (batch, outputs, read) = match &net {
        Network::IaTcnn(n) => run_ia_tcnn(n, &pool, &inputs, &input)?,
        Network::Attenet(n) => run_attenet(n, &pool, &inputs, &input)?,
    };
    let elapsed = started.elapsed();
    let ignored: Vec<&str> = inputs
        .keys()
        .map(String::as_str)
        .filter(|k| !read.contains(k))
        .collect();
    if !ignored.is_empty() {
        eprintln!(
            "note: ignoring input tensors the network does not read: {}",
            ignored.join(", ")
        );
    }

    let list: Vec<(&str, &[usize], &[f32])> = outputs
        .iter()
        .map(|(n, s, d)| (*n, s.as_slice(), d.as_slice()))
        .collect();
    let metadata = HashMap::from([
        ("network".to_string(), net.name().to_string()),
        ("weights".to_string(), weights.clone()),
        ("isa".to_string(), isa.name().to_string()),
    ]);
    if let Some(dir) = Path::new(&output)
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
    {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    }
    write_tensors(Path::new(&output), &list, Some(&metadata))?;
    println!(
        "{}: batch {batch}, {} path, {threads} thread(s), forward {:.3} ms (first call, includes warm-up) -> {output}",
        net.name(),
        isa,
        elapsed.as_secs_f64() * 1e3
    );

    if let Some(reference) = check {
        let want = read_tensors(Path::new(&reference))?;
        let got: BTreeMap<String, Tensor> = outputs
            .into_iter()
            .map(|(n, shape, data)| (n.to_string(), Tensor { shape, data }))
            .collect();
        let names: Vec<&str> = got.keys().map(String::as_str).collect();
        compare::check(&got, &want, &names, tol, &reference)?;
    }
    Ok(())
}

/// The named input `name`, which must have exactly `shape`.
fn input<'a>(
    inputs: &'a BTreeMap<String, Tensor>,
    source: &str,
    name: &str,
    shape: &[usize],
) -> Result<&'a Tensor> {
    let t = inputs
        .get(name)
        .ok_or_else(|| Error::invalid(source, format!("missing input tensor {name} {shape:?}")))?;
    if t.shape != shape {
        return Err(Error::invalid(
            source,
            format!(
                "input {name} has shape {:?}, the network wants {shape:?}",
                t.shape
            ),
        ));
    }
    Ok(t)
}

fn run_ia_tcnn(
    net: &IaTcnn,
    pool: &ThreadPool,
    inputs: &BTreeMap<String, Tensor>,
    source: &str,
) -> Result<(usize, Vec<Output>, Vec<&'static str>)> {
    let c = net.config();
    let batch = inputs
        .get("window")
        .and_then(|w| w.shape.first().copied())
        .filter(|&b| b > 0)
        .ok_or_else(|| {
            Error::invalid(
                source,
                format!(
                    "needs window [B, {}, {}, {}] with B >= 1",
                    c.n_max,
                    c.t_obs,
                    c.features()
                ),
            )
        })?;
    let window = input(
        inputs,
        source,
        "window",
        &[batch, c.n_max, c.t_obs, c.features()],
    )?;
    let mask = input(inputs, source, "mask", &[batch, c.n_max, c.t_obs])?;
    let mut ws = net.workspace(batch);
    let p = net.forward(pool, &window.data, &mask.data, &mut ws)?;
    let per_step = vec![batch, c.n_max, c.t_pred];
    let with = |last: usize| {
        let mut s = per_step.clone();
        s.push(last);
        s
    };
    let mut out = vec![
        ("mean", with(p.mean_dims), p.mean.clone()),
        ("sigma", with(p.mean_dims), p.sigma.clone()),
        ("rho", per_step.clone(), p.rho.clone()),
        ("p_valid", per_step.clone(), p.p_valid.clone()),
    ];
    if !p.quat.is_empty() {
        out.push(("quat", with(2), p.quat.clone()));
    }
    Ok((batch, out, vec!["window", "mask"]))
}

fn run_attenet(
    net: &Attenet,
    pool: &ThreadPool,
    inputs: &BTreeMap<String, Tensor>,
    source: &str,
) -> Result<(usize, Vec<Output>, Vec<&'static str>)> {
    let size = net.config().size;
    let batch = inputs
        .get("image")
        .and_then(|w| w.shape.first().copied())
        .filter(|&b| b > 0)
        .ok_or_else(|| {
            Error::invalid(
                source,
                format!("needs image [B, {size}, {size}, 3] with B >= 1"),
            )
        })?;
    let image = input(inputs, source, "image", &[batch, size, size, 3])?;
    let mut ws = net.workspace(batch);
    let out = net.forward(pool, &image.data, &mut ws)?;
    let classes = out.classes.len();
    let (h, w, c) = out.features_shape;
    Ok((
        batch,
        vec![
            ("logits", vec![batch, classes], out.logits.clone()),
            ("probs", vec![batch, classes], out.probs.clone()),
            ("features", vec![batch, h, w, c], out.features.clone()),
        ],
        vec!["image"],
    ))
}
