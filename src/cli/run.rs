//! `streetcross run`: a network on named tensors (`docs/contract.md#the-run-command`).

use std::collections::{BTreeMap, HashMap};
use std::path::Path;
use std::time::Instant;

use super::args::Args;
use super::compare;
use super::error::Result;
use streetcross::Error;
use streetcross::io::tensor::Tensor;
use streetcross::io::tensor_file::{read_tensors, write_tensors};
use streetcross::kernels::ThreadPool;
use streetcross::nets::Network;
use streetcross::nets::arcp::{Arcp, ArcpInputs};
use streetcross::nets::attenet::{Attenet, LightState};
use streetcross::nets::forest::Forest;
use streetcross::nets::ia_tcnn::{IaTcnn, Prediction};
use streetcross::nets::ncp::Ncp;

/// An output tensor: name, shape, values.
type Output = (String, Vec<usize>, Vec<f32>);

/// What a network run gives: batch size, outputs, the inputs it read.
type Ran = (usize, Vec<Output>, Vec<&'static str>);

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
        Network::Arcp(n) => run_arcp(n, &pool, &inputs, &input)?,
        Network::Ncp(n) => run_ncp(n, &pool, &inputs, &input)?,
        Network::Forest(f) => run_forest(f, &inputs, &input)?,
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
        .map(|(n, s, d)| (n.as_str(), s.as_slice(), d.as_slice()))
        .collect();
    let metadata = HashMap::from([
        ("network".to_string(), net.name().to_string()),
        ("weights".to_string(), weights.clone()),
        ("isa".to_string(), isa.name().to_string()),
    ]);
    super::create_parent_dir(Path::new(&output))?;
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
            .map(|(n, shape, data)| (n, Tensor { shape, data }))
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
        )
        .into());
    }
    Ok(t)
}

/// The batch size: the first dimension of input `name`.
fn batch_of(
    inputs: &BTreeMap<String, Tensor>,
    source: &str,
    name: &str,
    rest: &[usize],
) -> Result<usize> {
    inputs
        .get(name)
        .and_then(|t| t.shape.first().copied())
        .filter(|&b| b > 0)
        .ok_or_else(|| {
            Error::invalid(source, format!("needs {name} [B, {rest:?}] with B >= 1")).into()
        })
}

/// The motion stream's input tensors, `window` and `mask`.
fn motion_inputs<'a>(
    net: &IaTcnn,
    inputs: &'a BTreeMap<String, Tensor>,
    source: &str,
    batch: usize,
) -> Result<(&'a Tensor, &'a Tensor)> {
    let c = net.config();
    let window = input(
        inputs,
        source,
        "window",
        &[batch, c.n_max, c.t_obs, c.features()],
    )?;
    let mask = input(inputs, source, "mask", &[batch, c.n_max, c.t_obs])?;
    Ok((window, mask))
}

/// IA-TCNN's outputs as named tensors, names prefixed with `prefix`.
fn prediction_outputs(p: &Prediction, prefix: &str) -> Vec<Output> {
    let per_step = vec![p.batch, p.n_max, p.t_pred];
    let with = |last: usize| [per_step.as_slice(), &[last]].concat();
    let mut out = vec![
        (format!("{prefix}mean"), with(p.mean_dims), p.mean.clone()),
        (format!("{prefix}sigma"), with(p.mean_dims), p.sigma.clone()),
        (format!("{prefix}rho"), per_step.clone(), p.rho.clone()),
        (
            format!("{prefix}p_valid"),
            per_step.clone(),
            p.p_valid.clone(),
        ),
    ];
    if !p.quat.is_empty() {
        out.push((format!("{prefix}quat"), with(2), p.quat.clone()));
    }
    out
}

/// AtteNet's outputs as named tensors, names prefixed with `prefix`.
fn light_outputs(l: &LightState, prefix: &str) -> Vec<Output> {
    let classes = l.classes.len();
    let (h, w, c) = l.features_shape;
    vec![
        (
            format!("{prefix}logits"),
            vec![l.batch, classes],
            l.logits.clone(),
        ),
        (
            format!("{prefix}probs"),
            vec![l.batch, classes],
            l.probs.clone(),
        ),
        (
            format!("{prefix}features"),
            vec![l.batch, h, w, c],
            l.features.clone(),
        ),
    ]
}

fn run_ia_tcnn(
    net: &IaTcnn,
    pool: &ThreadPool,
    inputs: &BTreeMap<String, Tensor>,
    source: &str,
) -> Result<Ran> {
    let c = net.config();
    let batch = batch_of(inputs, source, "window", &[c.n_max, c.t_obs, c.features()])?;
    let (window, mask) = motion_inputs(net, inputs, source, batch)?;
    let mut ws = net.workspace(batch);
    let p = net.forward(pool, &window.data, &mask.data, &mut ws)?;
    Ok((batch, prediction_outputs(p, ""), vec!["window", "mask"]))
}

fn run_attenet(
    net: &Attenet,
    pool: &ThreadPool,
    inputs: &BTreeMap<String, Tensor>,
    source: &str,
) -> Result<Ran> {
    let size = net.config().size;
    let batch = batch_of(inputs, source, "image", &[size, size, 3])?;
    let image = input(inputs, source, "image", &[batch, size, size, 3])?;
    let mut ws = net.workspace(batch);
    let out = net.forward(pool, &image.data, &mut ws)?;
    Ok((batch, light_outputs(out, ""), vec!["image"]))
}

fn run_arcp(
    net: &Arcp,
    pool: &ThreadPool,
    inputs: &BTreeMap<String, Tensor>,
    source: &str,
) -> Result<Ran> {
    let batch = match (net.tcnn(), net.attenet()) {
        (Some(t), _) => {
            let c = t.config();
            batch_of(inputs, source, "window", &[c.n_max, c.t_obs, c.features()])?
        }
        (None, Some(a)) => batch_of(
            inputs,
            source,
            "image",
            &[a.config().size, a.config().size, 3],
        )?,
        (None, None) => return Err(Error::invalid(source, "arcp without streams").into()),
    };
    let mut read = Vec::new();
    let mut args = ArcpInputs::default();
    if let Some(t) = net.tcnn() {
        let (window, mask) = motion_inputs(t, inputs, source, batch)?;
        args.window = Some(&window.data);
        args.mask = Some(&mask.data);
        read.extend(["window", "mask"]);
    }
    if let Some(a) = net.attenet() {
        let size = a.config().size;
        args.image = Some(&input(inputs, source, "image", &[batch, size, size, 3])?.data);
        read.push("image");
    }
    let mut ws = net.workspace(batch);
    let out = net.forward(pool, args, &mut ws)?;
    let mut tensors = vec![
        ("p_cross".to_string(), vec![batch], out.p_cross.to_vec()),
        ("logits".to_string(), vec![batch, 2], out.logits.to_vec()),
        ("probs".to_string(), vec![batch, 2], out.probs.to_vec()),
    ];
    if let Some(p) = out.trajectories {
        tensors.extend(prediction_outputs(p, "tcnn."));
    }
    if let Some(l) = out.light {
        tensors.extend(light_outputs(l, "attenet."));
    }
    Ok((batch, tensors, read))
}

/// NCP: `window`, `mask` and, when the camera has one, `image`.
fn run_ncp(
    net: &Ncp,
    pool: &ThreadPool,
    inputs: &BTreeMap<String, Tensor>,
    source: &str,
) -> Result<Ran> {
    let c = net.tcnn().config();
    let batch = batch_of(inputs, source, "window", &[c.n_max, c.t_obs, c.features()])?;
    let (window, mask) = motion_inputs(net.tcnn(), inputs, source, batch)?;
    let mut read = vec!["window", "mask"];
    let size = net.attenet().config().size;
    let image = if inputs.contains_key("image") {
        read.push("image");
        Some(&input(inputs, source, "image", &[batch, size, size, 3])?.data)
    } else {
        None
    };
    let mut ws = net.workspace(batch);
    let out = net.forward(
        pool,
        &window.data,
        &mask.data,
        image.map(Vec::as_slice),
        &mut ws,
    )?;
    let mut tensors = vec![
        ("p_cross".to_string(), vec![batch], out.p_cross.to_vec()),
        ("logits".to_string(), vec![batch, 2], out.logits.to_vec()),
        ("probs".to_string(), vec![batch, 2], out.probs.to_vec()),
    ];
    tensors.extend(prediction_outputs(out.trajectories, "tcnn."));
    if let Some(l) = out.light {
        tensors.extend(light_outputs(l, "attenet."));
    }
    Ok((batch, tensors, read))
}

/// Random forest: `features [B, n]`, as `tick_features` computes them.
fn run_forest(net: &Forest, inputs: &BTreeMap<String, Tensor>, source: &str) -> Result<Ran> {
    let n = net.feature_count();
    let batch = batch_of(inputs, source, "features", &[n])?;
    let features = input(inputs, source, "features", &[batch, n])?;
    let mut p_cross = vec![0.0; batch];
    net.predict_batch(&features.data, &mut p_cross)?;
    Ok((
        batch,
        vec![("p_cross".to_string(), vec![batch], p_cross)],
        vec!["features"],
    ))
}
