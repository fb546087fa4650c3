//! NCP(TLR+MP): the crossing classifier on both streams' outputs
//! (`docs/contract.md#ncp-and-the-random-forest`), the comparison of the
//! paper's table that fuses predictions rather than features.
//!
//! ```text
//! x = concat(light_probs [L] (zeros without an image), has_image [1], G)
//! h = elu(fc1 x) : hidden;  p = softmax(fc2 h) : 2;  P(cross) = p[0]
//! ```
//! G is exactly ARCP's fusion input (IA-TCNN's normalised Gaussians times
//! p_valid, slot-major), taken from the same IA-TCNN code.

use crate::error::{Error, Result};
use crate::io::weights::{TensorTaker, WeightFile};
use crate::kernels::ThreadPool;
use crate::kernels::calibrate::Selection;
use crate::kernels::conv1d::{Conv1dArgs, PackedConv1d, SeqLayout, conv1d};
use crate::kernels::isa::Isa;
use crate::kernels::tile::Activation;
use crate::kernels::vmath;
use crate::nets::attenet::{Attenet, AttenetWorkspace, LightState};
use crate::nets::config::{NcpConfig, NetworkConfig, NetworkKind};
use crate::nets::ia_tcnn::{IaTcnn, IaTcnnWorkspace, Prediction, Trace};
use crate::nets::layers::{build_from_file, take_linear};
use crate::scene::Profile;

/// A loaded NCP with its sub-networks, packed for one kernel path.
#[derive(Debug)]
pub struct Ncp {
    config: NcpConfig,
    isa: Isa,
    tcnn: IaTcnn,
    attenet: Attenet,
    fc1: PackedConv1d,
    fc2: PackedConv1d,
    /// Light classes L.
    classes: usize,
    /// Length of G.
    g_len: usize,
}

/// Buffers for one batch size, allocated once.
#[derive(Debug)]
pub struct NcpWorkspace {
    batch: usize,
    tcnn: IaTcnnWorkspace,
    attenet: AttenetWorkspace,
    /// `[B, L + 1 + len(G)]` the classifier input.
    x: Vec<f32>,
    hidden: Vec<f32>,
    logits: Vec<f32>,
    probs: Vec<f32>,
    p_cross: Vec<f32>,
    had_image: bool,
}

impl NcpWorkspace {
    /// The batch size this workspace serves.
    pub fn batch(&self) -> usize {
        self.batch
    }
}

/// What one NCP forward returns, borrowed from the workspace.
#[derive(Clone, Copy, Debug)]
pub struct NcpOutput<'w> {
    /// `[B]` P(safe to cross).
    pub p_cross: &'w [f32],
    /// `[B, 2]` (Cross, Don't cross) scores.
    pub logits: &'w [f32],
    /// `[B, 2]` their softmax.
    pub probs: &'w [f32],
    /// The motion stream's trajectories.
    pub trajectories: &'w Prediction,
    /// The light stream's output, when an image was given.
    pub light: Option<&'w LightState>,
}

impl Ncp {
    /// Loads an NCP weight file and packs it for `isa`.
    pub fn load(path: impl AsRef<std::path::Path>, isa: Isa) -> Result<Ncp> {
        Ncp::from_weights(&WeightFile::open(path.as_ref())?, isa)
    }

    /// Builds NCP and its sub-networks from an opened weight file; every
    /// problem is reported together.
    pub fn from_weights(file: &WeightFile, isa: Isa) -> Result<Ncp> {
        Ncp::from_weights_with(file, isa, Selection::Rule)
    }

    /// [`Ncp::from_weights`] with the sub-networks' conv algorithms chosen
    /// by `selection` (timed on this CPU with [`Selection::Measure`]).
    pub fn from_weights_with(file: &WeightFile, isa: Isa, selection: Selection<'_>) -> Result<Ncp> {
        let pick = |c| match c {
            NetworkConfig::Ncp(c) => Some(c),
            _ => None,
        };
        build_from_file(file, isa, selection, NetworkKind::Ncp, pick, Ncp::build)
    }

    pub(crate) fn build(
        config: NcpConfig,
        isa: Isa,
        selection: Selection<'_>,
        take: &mut TensorTaker<'_>,
    ) -> Option<Ncp> {
        take.set_prefix("tcnn.");
        let tcnn = IaTcnn::build(config.tcnn.clone(), isa, selection, take);
        take.set_prefix("attenet.");
        let attenet = Attenet::build(config.attenet.clone(), isa, selection, take);
        take.set_prefix("");
        let classes = config.attenet.classes.len();
        // G: per slot and predicted step, the means, sigmas and rho (ARCP's G).
        let per_step = match config.tcnn.profile {
            Profile::Xy => 5,
            Profile::Pose => 7,
        };
        let g_len = config.tcnn.n_max * config.tcnn.t_pred * per_step;
        if let Some(t) = &tcnn
            && t.workspace(1).fusion_input().len() != g_len
        {
            take.problem("ncp: the IA-TCNN's G is not the length its config gives");
            return None;
        }
        let x_len = classes + 1 + g_len;
        let hidden = config.hidden;
        let fc1 = take_linear(take, isa, "ncp.fc1", x_len, hidden, false);
        let fc2 = take_linear(take, isa, "ncp.fc2", hidden, 2, false);
        Some(Ncp {
            tcnn: tcnn?,
            attenet: attenet?,
            fc1: fc1?,
            fc2: fc2?,
            g_len,
            classes,
            config,
            isa,
        })
    }

    /// The network's config.
    pub fn config(&self) -> &NcpConfig {
        &self.config
    }

    /// The motion stream.
    pub fn tcnn(&self) -> &IaTcnn {
        &self.tcnn
    }

    /// The light stream.
    pub fn attenet(&self) -> &Attenet {
        &self.attenet
    }

    /// The kernel path the weights are packed for.
    pub fn isa(&self) -> Isa {
        self.isa
    }

    /// Length of the classifier input, `L + 1 + len(G)`.
    pub fn input_len(&self) -> usize {
        self.classes + 1 + self.g_len
    }

    /// A workspace for `batch` scenes (at least 1).
    pub fn workspace(&self, batch: usize) -> NcpWorkspace {
        let batch = batch.max(1);
        NcpWorkspace {
            batch,
            tcnn: self.tcnn.workspace(batch),
            attenet: self.attenet.workspace(batch),
            x: vec![0.0; batch * self.input_len()],
            hidden: vec![0.0; batch * self.config.hidden],
            logits: vec![0.0; batch * 2],
            probs: vec![0.0; batch * 2],
            p_cross: vec![0.0; batch],
            had_image: false,
        }
    }

    /// P(cross) for `ws.batch()` scenes: `window [B, N_max, T_obs, F]`,
    /// `mask [B, N_max, T_obs]` and, when the camera sees the light, `image
    /// [B, size, size, 3]` (normalised NHWC). Allocates nothing.
    pub fn forward<'w>(
        &self,
        pool: &ThreadPool,
        window: &[f32],
        mask: &[f32],
        image: Option<&[f32]>,
        ws: &'w mut NcpWorkspace,
    ) -> Result<NcpOutput<'w>> {
        self.run(pool, window, mask, image, ws, None)?;
        Ok(output(ws))
    }

    /// [`forward`](Self::forward), also recording the classifier's input
    /// and hidden layer (`trace.x`, `trace.fc1`).
    pub fn forward_traced<'w>(
        &self,
        pool: &ThreadPool,
        window: &[f32],
        mask: &[f32],
        image: Option<&[f32]>,
        ws: &'w mut NcpWorkspace,
        trace: &mut Trace,
    ) -> Result<NcpOutput<'w>> {
        self.run(pool, window, mask, image, ws, Some(trace))?;
        Ok(output(ws))
    }

    fn run(
        &self,
        pool: &ThreadPool,
        window: &[f32],
        mask: &[f32],
        image: Option<&[f32]>,
        ws: &mut NcpWorkspace,
        trace: Option<&mut Trace>,
    ) -> Result<()> {
        let batch = ws.batch;
        if ws.x.len() != batch * self.input_len() {
            return Err(Error::invalid(
                "ncp input",
                "the workspace was made by another network",
            ));
        }
        self.tcnn.forward(pool, window, mask, &mut ws.tcnn)?;
        if let Some(image) = image {
            self.attenet.forward(pool, image, &mut ws.attenet)?;
        }
        ws.had_image = image.is_some();
        let (l, n) = (self.classes, self.input_len());
        let g = ws.tcnn.fusion_input();
        let probs = &ws.attenet.last().probs;
        for b in 0..batch {
            let x = &mut ws.x[b * n..(b + 1) * n];
            if image.is_some() {
                x[..l].copy_from_slice(&probs[b * l..(b + 1) * l]);
                x[l] = 1.0;
            } else {
                x[..=l].fill(0.0);
            }
            x[l + 1..].copy_from_slice(&g[b * self.g_len..(b + 1) * self.g_len]);
        }
        let hidden = self.config.hidden;
        conv1d(
            pool,
            &self.fc1,
            Conv1dArgs {
                input: &ws.x,
                in_layout: SeqLayout::dense(batch, 1, n),
                in_valid: 1,
                output: &mut ws.hidden,
                out_layout: SeqLayout::dense(batch, 1, hidden),
                out_start: 0,
                residual: None,
                activation: Activation::Elu,
            },
        )?;
        conv1d(
            pool,
            &self.fc2,
            Conv1dArgs {
                input: &ws.hidden,
                in_layout: SeqLayout::dense(batch, 1, hidden),
                in_valid: 1,
                output: &mut ws.logits,
                out_layout: SeqLayout::dense(batch, 1, 2),
                out_start: 0,
                residual: None,
                activation: Activation::None,
            },
        )?;
        ws.probs.copy_from_slice(&ws.logits);
        vmath::softmax_rows(self.isa, &mut ws.probs, 2)?;
        for b in 0..batch {
            ws.p_cross[b] = ws.probs[b * 2];
        }
        if let Some(t) = trace {
            t.tensors
                .push(("trace.x".into(), vec![batch, n], ws.x.clone()));
            t.tensors
                .push(("trace.fc1".into(), vec![batch, hidden], ws.hidden.clone()));
        }
        Ok(())
    }
}

fn output(ws: &NcpWorkspace) -> NcpOutput<'_> {
    NcpOutput {
        p_cross: &ws.p_cross,
        logits: &ws.logits,
        probs: &ws.probs,
        trajectories: ws.tcnn.prediction(),
        light: ws.had_image.then(|| ws.attenet.last()),
    }
}
