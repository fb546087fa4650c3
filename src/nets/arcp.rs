//! ARCP: the crossing decision from both streams (`docs/contract.md#arcp`).
//!
//! ```text
//! IA-TCNN ─► G (normalised Gaussians × p_valid) ─► m = elu(motion(G)) : H x W x C_m
//! AtteNet ─► F5 : H x W x C5
//! f = concat_channels(F5, m) ─► avg pool | flatten (NHWC) ─► fc1 512, ELU ─► fc2 2 ─► softmax
//! P(cross) = softmax[0]; Cross iff P(cross) >= threshold
//! ```
//! Either stream can be left out by `modalities` (ARCP(TLR), ARCP(MP)).

use std::time::Instant;

use crate::error::{Error, Result};
use crate::io::weights::{TensorTaker, WeightFile};
use crate::kernels::calibrate::Selection;
use crate::kernels::conv1d::{Conv1dArgs, PackedConv1d, SeqLayout, conv1d};
use crate::kernels::isa::Isa;
use crate::kernels::tile::Activation;
use crate::kernels::vmath;
use crate::kernels::{AlignedBuffer, ThreadPool};
use crate::nets::attenet::{Attenet, AttenetWorkspace, LightState};
use crate::nets::config::{ArcpConfig, FusionPool, NetworkConfig, NetworkKind};
use crate::nets::ia_tcnn::{IaTcnn, IaTcnnWorkspace, Prediction, Trace};
use crate::nets::layers::{build_from_file, take_linear};

/// Hidden width of the fusion classifier.
const HIDDEN: usize = 512;

/// A loaded ARCP with its sub-networks, packed for one kernel path.
#[derive(Debug)]
pub struct Arcp {
    config: ArcpConfig,
    isa: Isa,
    tcnn: Option<IaTcnn>,
    attenet: Option<Attenet>,
    motion: Option<PackedConv1d>,
    fc1: PackedConv1d,
    fc2: PackedConv1d,
    /// Spatial size of the fused map.
    map_hw: (usize, usize),
    /// Channels of F5 (0 without the image stream).
    f5_channels: usize,
}

/// Buffers for one batch size, allocated once.
#[derive(Debug)]
pub struct ArcpWorkspace {
    batch: usize,
    tcnn: Option<IaTcnnWorkspace>,
    attenet: Option<AttenetWorkspace>,
    /// `[B, H*W*C_m]` the motion map.
    m: AlignedBuffer,
    /// `[B, in]` the classifier input.
    f: Vec<f32>,
    hidden: Vec<f32>,
    logits: Vec<f32>,
    probs: Vec<f32>,
    p_cross: Vec<f32>,
    timings: StageTimes,
}

/// Wall time of each stage of the last forward.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StageTimes {
    /// IA-TCNN and the motion map.
    pub motion: std::time::Duration,
    /// AtteNet.
    pub image: std::time::Duration,
    /// Pooling and the fusion classifier.
    pub fusion: std::time::Duration,
}

impl ArcpWorkspace {
    /// The batch size this workspace serves.
    pub fn batch(&self) -> usize {
        self.batch
    }
}

/// What one ARCP forward returns, borrowed from the workspace.
#[derive(Clone, Copy, Debug)]
pub struct ArcpOutput<'w> {
    /// `[B]` P(safe to cross).
    pub p_cross: &'w [f32],
    /// `[B, 2]` (Cross, Don't cross) scores.
    pub logits: &'w [f32],
    /// `[B, 2]` their softmax.
    pub probs: &'w [f32],
    /// The motion stream's trajectories, when it ran.
    pub trajectories: Option<&'w Prediction>,
    /// The image stream's light state, when it ran.
    pub light: Option<&'w LightState>,
    /// Time per stage.
    pub timings: StageTimes,
}

/// The inputs of one forward; a stream's inputs are needed only when its
/// modality is used.
#[derive(Clone, Copy, Debug, Default)]
pub struct ArcpInputs<'a> {
    /// `[B, N_max, T_obs, F]` IA-TCNN window.
    pub window: Option<&'a [f32]>,
    /// `[B, N_max, T_obs]` its mask.
    pub mask: Option<&'a [f32]>,
    /// `[B, size, size, 3]` normalised NHWC image.
    pub image: Option<&'a [f32]>,
}

impl Arcp {
    /// Loads an ARCP weight file and packs it for `isa`.
    pub fn load(path: impl AsRef<std::path::Path>, isa: Isa) -> Result<Arcp> {
        Arcp::from_weights(&WeightFile::open(path.as_ref())?, isa)
    }

    /// Builds ARCP and its sub-networks from an opened weight file; every
    /// problem is reported together.
    pub fn from_weights(file: &WeightFile, isa: Isa) -> Result<Arcp> {
        Arcp::from_weights_with(file, isa, Selection::Rule)
    }

    /// [`Arcp::from_weights`] with the sub-networks' conv algorithms chosen
    /// by `selection` (timed on this CPU with [`Selection::Measure`]).
    pub fn from_weights_with(
        file: &WeightFile,
        isa: Isa,
        selection: Selection<'_>,
    ) -> Result<Arcp> {
        let pick = |c| match c {
            NetworkConfig::Arcp(c) => Some(c),
            _ => None,
        };
        build_from_file(file, isa, selection, NetworkKind::Arcp, pick, Arcp::build)
    }

    pub(crate) fn build(
        config: ArcpConfig,
        isa: Isa,
        selection: Selection<'_>,
        take: &mut TensorTaker<'_>,
    ) -> Option<Arcp> {
        take.set_prefix("tcnn.");
        let tcnn = config
            .tcnn
            .clone()
            .map(|c| IaTcnn::build(c, isa, selection, take));
        take.set_prefix("attenet.");
        let attenet = config
            .attenet
            .clone()
            .map(|c| Attenet::build(c, isa, selection, take));
        take.set_prefix("");
        let (f5_h, f5_w, f5_channels) = match &attenet {
            Some(Some(a)) => a.features_shape(),
            _ => (config.motion_h, config.motion_w, 0),
        };
        let map_hw = (f5_h, f5_w);
        let c_m = if config.modalities.motion {
            config.motion_channels
        } else {
            0
        };
        let motion = match &tcnn {
            Some(Some(t)) => {
                let g = t.workspace(1).fusion_input().len();
                Some(take_linear(
                    take,
                    isa,
                    "fusion.motion",
                    g,
                    f5_h * f5_w * c_m,
                    false,
                ))
            }
            _ => None,
        };
        let channels = f5_channels + c_m;
        let fc_in = match config.fusion_pool {
            FusionPool::Avg => channels,
            FusionPool::Flatten => f5_h * f5_w * channels,
        };
        let fc1 = take_linear(take, isa, "fusion.fc1", fc_in, HIDDEN, false);
        let fc2 = take_linear(take, isa, "fusion.fc2", HIDDEN, 2, false);
        Some(Arcp {
            tcnn: tcnn.map(|t| t.ok_or(())).transpose().ok()?,
            attenet: attenet.map(|a| a.ok_or(())).transpose().ok()?,
            motion: motion.map(|m| m.ok_or(())).transpose().ok()?,
            fc1: fc1?,
            fc2: fc2?,
            config,
            isa,
            map_hw,
            f5_channels,
        })
    }

    /// The network's config.
    pub fn config(&self) -> &ArcpConfig {
        &self.config
    }

    /// The motion stream, if used.
    pub fn tcnn(&self) -> Option<&IaTcnn> {
        self.tcnn.as_ref()
    }

    /// The image stream, if used.
    pub fn attenet(&self) -> Option<&Attenet> {
        self.attenet.as_ref()
    }

    /// The kernel path the weights are packed for.
    pub fn isa(&self) -> Isa {
        self.isa
    }

    fn motion_channels(&self) -> usize {
        if self.config.modalities.motion {
            self.config.motion_channels
        } else {
            0
        }
    }

    /// A workspace for `batch` scenes (at least 1).
    pub fn workspace(&self, batch: usize) -> ArcpWorkspace {
        let batch = batch.max(1);
        let (h, w) = self.map_hw;
        ArcpWorkspace {
            batch,
            tcnn: self.tcnn.as_ref().map(|t| t.workspace(batch)),
            attenet: self.attenet.as_ref().map(|a| a.workspace(batch)),
            m: AlignedBuffer::zeros(batch * h * w * self.motion_channels()),
            f: vec![0.0; batch * self.fc1.shape().c_in],
            hidden: vec![0.0; batch * HIDDEN],
            logits: vec![0.0; batch * 2],
            probs: vec![0.0; batch * 2],
            p_cross: vec![0.0; batch],
            timings: StageTimes::default(),
        }
    }

    /// P(cross) for `ws.batch()` scenes. Allocates nothing.
    pub fn forward<'w>(
        &self,
        pool: &ThreadPool,
        inputs: ArcpInputs<'_>,
        ws: &'w mut ArcpWorkspace,
    ) -> Result<ArcpOutput<'w>> {
        self.run(pool, inputs, ws, None)?;
        Ok(output(ws))
    }

    /// [`forward`](Self::forward), also recording the fusion's intermediates
    /// (`trace.g`, `trace.m`, `trace.f`, `trace.fc1`).
    pub fn forward_traced<'w>(
        &self,
        pool: &ThreadPool,
        inputs: ArcpInputs<'_>,
        ws: &'w mut ArcpWorkspace,
        trace: &mut Trace,
    ) -> Result<ArcpOutput<'w>> {
        self.run(pool, inputs, ws, Some(trace))?;
        Ok(output(ws))
    }

    fn run(
        &self,
        pool: &ThreadPool,
        inputs: ArcpInputs<'_>,
        ws: &mut ArcpWorkspace,
        trace: Option<&mut Trace>,
    ) -> Result<()> {
        let batch = ws.batch;
        let (h, w) = self.map_hw;
        let hw = h * w;
        let c_m = self.motion_channels();
        let started = Instant::now();
        if let (Some(net), Some(tws), Some(motion)) = (&self.tcnn, ws.tcnn.as_mut(), &self.motion) {
            let (Some(window), Some(mask)) = (inputs.window, inputs.mask) else {
                return Err(Error::invalid(
                    "arcp input",
                    "the motion stream needs window and mask",
                ));
            };
            net.forward(pool, window, mask, tws)?;
            let g = tws.fusion_input();
            conv1d(
                pool,
                motion,
                Conv1dArgs {
                    input: g,
                    in_layout: SeqLayout::dense(batch, 1, g.len() / batch),
                    in_valid: 1,
                    output: &mut ws.m,
                    out_layout: SeqLayout::dense(batch, 1, hw * c_m),
                    out_start: 0,
                    residual: None,
                    activation: Activation::Elu,
                },
            )?;
        }
        let motion_done = Instant::now();
        if let (Some(net), Some(aws)) = (&self.attenet, ws.attenet.as_mut()) {
            let Some(image) = inputs.image else {
                return Err(Error::invalid(
                    "arcp input",
                    "the image stream needs an image",
                ));
            };
            net.forward(pool, image, aws)?;
        }
        let image_done = Instant::now();

        // The classifier input f: F5's channels first, then m's.
        let c5 = self.f5_channels;
        let fc_in = self.fc1.shape().c_in;
        for b in 0..batch {
            let f = &mut ws.f[b * fc_in..(b + 1) * fc_in];
            let m = &ws.m[b * hw * c_m..(b + 1) * hw * c_m];
            let f5 = ws
                .attenet
                .as_ref()
                .map(|a| &a.last().features[b * hw * c5..(b + 1) * hw * c5]);
            match self.config.fusion_pool {
                FusionPool::Avg => {
                    if let Some(a) = &ws.attenet {
                        f[..c5].copy_from_slice(&a.pooled_features()[b * c5..(b + 1) * c5]);
                    }
                    let mean = &mut f[c5..];
                    mean.fill(0.0);
                    if c_m > 0 {
                        for px in m.chunks_exact(c_m) {
                            mean.iter_mut().zip(px).for_each(|(a, v)| *a += v);
                        }
                    }
                    let inv = 1.0 / hw as f32;
                    mean.iter_mut().for_each(|a| *a *= inv);
                }
                FusionPool::Flatten => {
                    let c = c5 + c_m;
                    for p in 0..hw {
                        let dst = &mut f[p * c..(p + 1) * c];
                        if let Some(f5) = f5 {
                            dst[..c5].copy_from_slice(&f5[p * c5..(p + 1) * c5]);
                        }
                        dst[c5..].copy_from_slice(&m[p * c_m..(p + 1) * c_m]);
                    }
                }
            }
        }
        conv1d(
            pool,
            &self.fc1,
            Conv1dArgs {
                input: &ws.f,
                in_layout: SeqLayout::dense(batch, 1, fc_in),
                in_valid: 1,
                output: &mut ws.hidden,
                out_layout: SeqLayout::dense(batch, 1, HIDDEN),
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
                in_layout: SeqLayout::dense(batch, 1, HIDDEN),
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
        ws.timings = StageTimes {
            motion: motion_done - started,
            image: image_done - motion_done,
            fusion: image_done.elapsed(),
        };
        if let Some(t) = trace {
            if let Some(tws) = &ws.tcnn {
                let g = tws.fusion_input();
                t.tensors
                    .push(("trace.g".into(), vec![batch, g.len() / batch], g.to_vec()));
                t.tensors
                    .push(("trace.m".into(), vec![batch, h, w, c_m], ws.m.to_vec()));
            }
            t.tensors
                .push(("trace.f".into(), vec![batch, fc_in], ws.f.clone()));
            t.tensors
                .push(("trace.fc1".into(), vec![batch, HIDDEN], ws.hidden.clone()));
        }
        Ok(())
    }
}

fn output(ws: &ArcpWorkspace) -> ArcpOutput<'_> {
    ArcpOutput {
        p_cross: &ws.p_cross,
        logits: &ws.logits,
        probs: &ws.probs,
        trajectories: ws.tcnn.as_ref().map(IaTcnnWorkspace::prediction),
        light: ws.attenet.as_ref().map(AttenetWorkspace::last),
        timings: ws.timings,
    }
}
