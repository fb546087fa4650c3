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
use crate::nets::config::NetworkConfig;
use crate::nets::forest::Forest;
use crate::nets::ia_tcnn::IaTcnn;
use crate::nets::ncp::Ncp;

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
        match file.config().get("network").and_then(|v| v.as_str()) {
            Some("ia_tcnn") => Ok(Network::IaTcnn(IaTcnn::from_weights_with(file, isa, sel)?)),
            Some("attenet") => Ok(Network::Attenet(Attenet::from_weights_with(
                file, isa, sel,
            )?)),
            Some("arcp") => Ok(Network::Arcp(Box::new(Arcp::from_weights_with(
                file, isa, sel,
            )?))),
            Some("ncp") => Ok(Network::Ncp(Box::new(Ncp::from_weights_with(
                file, isa, sel,
            )?))),
            Some("forest") => {
                isa.require()?;
                Ok(Network::Forest(Forest::from_weights(file)?))
            }
            _ => {
                // Let the config parser say what is wrong, with every problem.
                let mut problems = crate::error::Problems::new();
                let parsed = NetworkConfig::from_json(file.config(), &mut problems);
                problems.into_result(file.source())?;
                Err(crate::Error::invalid(
                    file.source(),
                    format!(
                        "network {} is not supported by this build",
                        parsed.map(|c| c.network_name()).unwrap_or("?")
                    ),
                ))
            }
        }
    }

    /// The config's `network` name.
    pub fn name(&self) -> &'static str {
        match self {
            Network::IaTcnn(_) => "ia_tcnn",
            Network::Attenet(_) => "attenet",
            Network::Arcp(_) => "arcp",
            Network::Ncp(_) => "ncp",
            Network::Forest(_) => "forest",
        }
    }
}

/// A weight store of seeded random weights for `config` (any network's
/// config object, as in a weight file's metadata): the tensors the network
/// asks for, uniform in ±sqrt(3 / fan_in), batch-norm scales and variances
/// in [0.5, 1.5]. For benchmarks and tests: latency does not depend on the
/// values.
pub fn random_weights(
    config: &serde_json::Map<String, serde_json::Value>,
    seed: u64,
) -> Result<WeightFile> {
    use std::collections::BTreeMap;

    let mut problems = crate::error::Problems::new();
    let Some(parsed) = NetworkConfig::from_json(config, &mut problems) else {
        problems.into_result("config")?;
        return Err(crate::Error::invalid("config", "could not be read"));
    };
    let mut tensors: BTreeMap<String, crate::io::tensor::Tensor> = BTreeMap::new();
    // Which tensors a network asks for can depend on the ones it already
    // built (ARCP's motion layer is sized by its IA-TCNN), so ask until the
    // list stops growing.
    for _ in 0..4 {
        let file =
            WeightFile::from_tensors("<random>", config.clone(), std::mem::take(&mut tensors))?;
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
        let wanted: Vec<(String, Vec<usize>)> = take.requests().to_vec();
        drop(take);
        tensors = file.into_tensors();
        let mut changed = false;
        for (name, shape) in wanted {
            // A layer sized by another one may have been asked for with a
            // provisional shape in an earlier round: replace it.
            if tensors.get(&name).is_none_or(|t| t.shape != shape) {
                let t = random_tensor(&name, &shape, seed);
                tensors.insert(name, t);
                changed = true;
            }
        }
        if !changed {
            return WeightFile::from_tensors("<random>", config.clone(), tensors);
        }
    }
    WeightFile::from_tensors("<random>", config.clone(), tensors)
}

/// One seeded random tensor, its distribution chosen by its role.
fn random_tensor(name: &str, shape: &[usize], seed: u64) -> crate::io::tensor::Tensor {
    let n: usize = shape.iter().product();
    let mut state = name.bytes().fold(seed ^ 0x9E37_79B9_7F4A_7C15, |h, b| {
        (h ^ b as u64).wrapping_mul(0x0100_0000_01B3)
    });
    let mut unit = move || {
        // SplitMix64 -> [0, 1).
        state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 40) as f32 / (1u64 << 24) as f32
    };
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
    let data = (0..n).map(|_| lo + (hi - lo) * unit()).collect();
    crate::io::tensor::Tensor {
        shape: shape.to_vec(),
        data,
    }
}
