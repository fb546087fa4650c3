//! What every network does when it loads: read its config from the weight
//! file, take its tensors by name and shape, pack them, and report every
//! problem in one error.

use crate::error::{Error, Problems, Result};
use crate::io::weights::{TensorTaker, WeightFile};
use crate::kernels::Isa;
use crate::kernels::calibrate::Selection;
use crate::kernels::conv1d::PackedConv1d;
use crate::nets::config::{NetworkConfig, NetworkKind};

/// Builds a `kind` network from `file`: `pick` selects its config (None for
/// another network), `build` takes and packs its tensors. Config problems,
/// tensor problems and unexpected tensors come back as one error.
pub(crate) fn build_from_file<C, N>(
    file: &WeightFile,
    isa: Isa,
    selection: Selection<'_>,
    kind: NetworkKind,
    pick: fn(NetworkConfig) -> Option<C>,
    build: fn(C, Isa, Selection<'_>, &mut TensorTaker<'_>) -> Option<N>,
) -> Result<N> {
    let isa = isa.require()?;
    let mut problems = Problems::new();
    let Some(config) = NetworkConfig::from_json(file.config(), &mut problems) else {
        return Err(file.taker_with(problems).abandon());
    };
    let other = config.network_name();
    let Some(config) = pick(config) else {
        return Err(Error::invalid(
            file.source(),
            format!("holds a {other} network, not {}", kind.name()),
        ));
    };
    let mut take = file.taker();
    let net = build(config, isa, selection, &mut take);
    take.finish()?;
    net.ok_or_else(|| Error::invalid(file.source(), "a layer could not be built"))
}

/// Takes a linear layer `{name}.weight`, `{name}.bias [out]` and packs it.
/// The weight is `[out, in]`, or `[out, in, 1, 1]` when stored as a 1x1
/// conv (`conv_shaped`, as squeeze-excitation's are).
pub(crate) fn take_linear(
    take: &mut TensorTaker<'_>,
    isa: Isa,
    name: &str,
    c_in: usize,
    c_out: usize,
    conv_shaped: bool,
) -> Option<PackedConv1d> {
    let w = if conv_shaped {
        take.get(&format!("{name}.weight"), &[c_out, c_in, 1, 1])
    } else {
        take.get(&format!("{name}.weight"), &[c_out, c_in])
    };
    let b = take.get(&format!("{name}.bias"), &[c_out]);
    match PackedConv1d::pack_linear(isa, c_in, c_out, w?, b?) {
        Ok(p) => Some(p),
        Err(e) => {
            take.problem(format!("{name}: {e}"));
            None
        }
    }
}
