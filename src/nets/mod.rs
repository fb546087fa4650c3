//! Networks wired from kernels: configs, IA-TCNN, AtteNet, the window builder.
#![forbid(unsafe_code)]

pub mod arcp;
pub mod attenet;
pub mod baselines;
pub mod config;
pub mod ia_tcnn;
mod layers;
pub mod tracker;
pub mod window;

use std::path::Path;

use crate::error::Result;
use crate::io::weights::WeightFile;
use crate::kernels::Isa;
use crate::nets::arcp::Arcp;
use crate::nets::attenet::Attenet;
use crate::nets::config::NetworkConfig;
use crate::nets::ia_tcnn::IaTcnn;

/// Any network a weight file can hold, chosen by its config's `network`.
#[derive(Debug)]
pub enum Network {
    /// IA-TCNN, IA-LinConv or IA-DResTCNN.
    IaTcnn(IaTcnn),
    /// AtteNet, the traffic-light classifier.
    Attenet(Attenet),
    /// ARCP, the crossing decision (boxed: it holds both sub-networks).
    Arcp(Box<Arcp>),
}

impl Network {
    /// Loads the network a weight file holds, packed for `isa`.
    pub fn load(path: impl AsRef<Path>, isa: Isa) -> Result<Network> {
        Network::from_weights(&WeightFile::open(path.as_ref())?, isa)
    }

    /// Builds the network an opened weight file holds.
    pub fn from_weights(file: &WeightFile, isa: Isa) -> Result<Network> {
        match file.config().get("network").and_then(|v| v.as_str()) {
            Some("ia_tcnn") => Ok(Network::IaTcnn(IaTcnn::from_weights(file, isa)?)),
            Some("attenet") => Ok(Network::Attenet(Attenet::from_weights(file, isa)?)),
            Some("arcp") => Ok(Network::Arcp(Box::new(Arcp::from_weights(file, isa)?))),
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
        }
    }
}
