//! Networks wired from kernels: configs, IA-TCNN, AtteNet, ARCP, NCP, the
//! forest and the baselines; they read windows of [`crate::scene`].
#![forbid(unsafe_code)]

pub mod agent_frame;
pub mod arcp;
pub mod attenet;
pub mod baselines;
pub mod config;
pub mod forest;
pub mod ia_tcnn;
mod layers;
pub mod ncp;

use std::path::Path;

use crate::error::Result;
use crate::io::weights::WeightFile;
use crate::kernels::Isa;
use crate::kernels::calibrate::Selection;
use crate::nets::arcp::Arcp;
use crate::nets::attenet::Attenet;
use crate::nets::config::{NetworkConfig, NetworkKind};
use crate::nets::forest::Forest;
use crate::nets::ia_tcnn::IaTcnn;
use crate::nets::ncp::Ncp;
use crate::random::SplitMix64;

/// Any network a weight file can hold, chosen by its config's `network`.
#[derive(Debug)]
pub enum Network {
    /// IA-TCNN, IA-LinConv or IA-DResTCNN.
    IaTcnn(IaTcnn),
    /// AtteNet, the traffic-light classifier.
    Attenet(Attenet),
    /// ARCP, the crossing decision (boxed: it holds both sub-networks).
    Arcp(Box<Arcp>),
    /// NCP(TLR+MP), the classifier on both streams' outputs (boxed: it
    /// holds both sub-networks).
    Ncp(Box<Ncp>),
    /// The random forest on per-object features.
    Forest(Forest),
}

impl Network {
    /// Loads the network a weight file holds, packed for `isa`.
    pub fn load(path: impl AsRef<Path>, isa: Isa) -> Result<Network> {
        Network::from_weights(&WeightFile::open(path.as_ref())?, isa)
    }

    /// [`Network::load`] with each conv layer's algorithm chosen by
    /// `selection`: [`Selection::Measure`] times every candidate on this
    /// CPU, with the pool and batch the network will run at.
    pub fn load_with(
        path: impl AsRef<Path>,
        isa: Isa,
        selection: Selection<'_>,
    ) -> Result<Network> {
        Network::from_weights_with(&WeightFile::open(path.as_ref())?, isa, selection)
    }

    /// Builds the network an opened weight file holds.
    pub fn from_weights(file: &WeightFile, isa: Isa) -> Result<Network> {
        Network::from_weights_with(file, isa, Selection::Rule)
    }

    /// [`Network::from_weights`] with conv algorithms chosen by `selection`.
    pub fn from_weights_with(
        file: &WeightFile,
        isa: Isa,
        selection: Selection<'_>,
    ) -> Result<Network> {
        let sel = selection;
        match NetworkKind::of(file.config()) {
            Some(NetworkKind::IaTcnn) => {
                Ok(Network::IaTcnn(IaTcnn::from_weights_with(file, isa, sel)?))
            }
            Some(NetworkKind::Attenet) => Ok(Network::Attenet(Attenet::from_weights_with(
                file, isa, sel,
            )?)),
            Some(NetworkKind::Arcp) => Ok(Network::Arcp(Box::new(Arcp::from_weights_with(
                file, isa, sel,
            )?))),
            Some(NetworkKind::Ncp) => Ok(Network::Ncp(Box::new(Ncp::from_weights_with(
                file, isa, sel,
            )?))),
            Some(NetworkKind::Forest) => {
                isa.require()?;
                Ok(Network::Forest(Forest::from_weights(file)?))
            }
            None => {
                // Let the config parser say what is wrong, with every
                // problem: a config naming no network of this build has one.
                let mut problems = crate::error::Problems::new();
                let _ = NetworkConfig::from_json(file.config(), &mut problems);
                problems.into_result(file.source())?;
                Err(crate::Error::invalid(
                    file.source(),
                    "the config names no network this build loads",
                ))
            }
        }
    }

    /// The network it is.
    pub fn kind(&self) -> NetworkKind {
        match self {
            Network::IaTcnn(_) => NetworkKind::IaTcnn,
            Network::Attenet(_) => NetworkKind::Attenet,
            Network::Arcp(_) => NetworkKind::Arcp,
            Network::Ncp(_) => NetworkKind::Ncp,
            Network::Forest(_) => NetworkKind::Forest,
        }
    }

    /// The IA-TCNN it runs: itself, or ARCP's or NCP's motion stream.
    pub fn ia_tcnn(&self) -> Option<&IaTcnn> {
        match self {
            Network::IaTcnn(n) => Some(n),
            Network::Arcp(n) => n.tcnn(),
            Network::Ncp(n) => Some(n.tcnn()),
            Network::Attenet(_) | Network::Forest(_) => None,
        }
    }

    /// The AtteNet it runs: itself, or ARCP's or NCP's image stream.
    pub fn attenet(&self) -> Option<&Attenet> {
        match self {
            Network::Attenet(n) => Some(n),
            Network::Arcp(n) => n.attenet(),
            Network::Ncp(n) => Some(n.attenet()),
            Network::IaTcnn(_) | Network::Forest(_) => None,
        }
    }

    /// The config's `network` name.
    pub fn name(&self) -> &'static str {
        self.kind().name()
    }
}

/// The tensors the network of `config` (any network's config object, as in
/// a weight file's metadata) asks for: every name and shape, in the order
/// the network reads them. A forest has none to list: its arrays come from
/// a fitted model.
pub fn tensor_shapes(
    config: &serde_json::Map<String, serde_json::Value>,
) -> Result<Vec<(String, Vec<usize>)>> {
    use std::collections::BTreeMap;

    let mut problems = crate::error::Problems::new();
    let Some(parsed) = NetworkConfig::from_json(config, &mut problems) else {
        problems.into_result("config")?;
        return Err(crate::Error::invalid("config", "could not be read"));
    };
    let mut tensors: BTreeMap<String, crate::io::tensor::Tensor> = BTreeMap::new();
    let mut wanted: Vec<(String, Vec<usize>)> = Vec::new();
    // Which tensors a network asks for can depend on the ones it already
    // built (ARCP's motion layer is sized by its IA-TCNN), so ask until the
    // list stops changing; the values do not matter, only the shapes.
    for _ in 0..4 {
        let file =
            WeightFile::from_tensors("<shapes>", config.clone(), std::mem::take(&mut tensors))?;
        let mut take = file.taker();
        match parsed.clone() {
            NetworkConfig::IaTcnn(c) => {
                drop(IaTcnn::build(c, Isa::Scalar, Selection::Rule, &mut take))
            }
            NetworkConfig::Attenet(c) => {
                drop(Attenet::build(c, Isa::Scalar, Selection::Rule, &mut take))
            }
            NetworkConfig::Arcp(c) => drop(Arcp::build(c, Isa::Scalar, Selection::Rule, &mut take)),
            NetworkConfig::Ncp(c) => drop(Ncp::build(c, Isa::Scalar, Selection::Rule, &mut take)),
            NetworkConfig::Forest(_) => {
                return Err(crate::Error::invalid(
                    "config",
                    "a forest has no random weights: its trees come from a fitted model",
                ));
            }
        }
        wanted = take.requests().to_vec();
        drop(take);
        tensors = file.into_tensors();
        let mut changed = false;
        for (name, shape) in &wanted {
            // A layer sized by another one may have been asked for with a
            // provisional shape in an earlier round: replace it.
            if tensors.get(name).is_none_or(|t| &t.shape != shape) {
                let data = vec![1.0; shape.iter().product()];
                let shape = shape.clone();
                tensors.insert(name.clone(), crate::io::tensor::Tensor { shape, data });
                changed = true;
            }
        }
        if !changed {
            break;
        }
    }
    let mut seen = std::collections::BTreeSet::new();
    wanted.retain(|(name, _)| seen.insert(name.clone()));
    Ok(wanted)
}

/// A weight store of seeded random weights for `config` (any network's
/// config object, as in a weight file's metadata): the tensors of
/// [`tensor_shapes`], uniform in ±sqrt(3 / fan_in), batch-norm scales and
/// variances in [0.5, 1.5], each tensor its own [`SplitMix64`] stream. For
/// benchmarks and tests: latency does not depend on the values.
pub fn random_weights(
    config: &serde_json::Map<String, serde_json::Value>,
    seed: u64,
) -> Result<WeightFile> {
    let tensors = tensor_shapes(config)?
        .into_iter()
        .map(|(name, shape)| {
            let t = random_tensor(&name, &shape, seed);
            (name, t)
        })
        .collect();
    WeightFile::from_tensors("<random>", config.clone(), tensors)
}

/// One seeded random tensor, its distribution chosen by its role.
fn random_tensor(name: &str, shape: &[usize], seed: u64) -> crate::io::tensor::Tensor {
    let n: usize = shape.iter().product();
    // Each tensor its own stream, from the seed and its name.
    let stream_seed = name.bytes().fold(seed ^ 0x9E37_79B9_7F4A_7C15, |h, b| {
        (h ^ b as u64).wrapping_mul(0x0100_0000_01B3)
    });
    let mut rng = SplitMix64::new(stream_seed);
    let is_bn = name.split('.').any(|p| p.starts_with("bn"));
    let (lo, hi) = if name.ends_with("running_var") || (is_bn && name.ends_with(".weight")) {
        (0.5, 1.5)
    } else if shape.len() == 1 {
        (-0.1, 0.1)
    } else {
        let fan_in: usize = shape[1..].iter().product();
        let bound = (3.0 / fan_in.max(1) as f32).sqrt();
        (-bound, bound)
    };
    let data = (0..n).map(|_| rng.uniform(lo, hi)).collect();
    crate::io::tensor::Tensor {
        shape: shape.to_vec(),
        data,
    }
}
