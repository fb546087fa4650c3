//! IA-TCNN and its variants: interaction-aware trajectory prediction for
//! every agent of a scene at once (`docs/contract.md#ia-tcnn`).
//!
//! Data path of one forward pass, all in time-major `[T, C]` buffers of a
//! workspace allocated once per batch size:
//!
//! ```text
//! window, mask ─► normalise, mask, slot-major channels ─► x0 [L, N(F+1)]
//!   ─► block 0 ─► block 1 (plain or residual) ─► block 2      [L, filters]
//!   ─► head on the last T_pred steps ─► raw [T_pred, N*P]
//!   ─► exp / tanh / normalise / sigmoid, residual offset, back to the caller's frame
//!   ─► uncertainty floor (config `sigma_floor`) on the position Gaussians
//! ```
//!
//! In the agent frame (config `frame: "agent"`) each window's slots with a
//! valid frame are egos, and each ego is one sequence of its own view:
//! itself and its K nearest neighbours in its own frame, `x0 [L, (K+1)(F+1)]`,
//! and the head predicts that one agent, `raw [T_pred, P]`. The egos of all
//! windows, and only they, run as one batch of sequences through the same
//! buffers (sized for every slot of every window); the outputs go back to
//! the caller's frame slot by slot. The geometry is in `agent_frame.rs`.

use crate::error::{Error, Problems, Result};
use crate::io::weights::{TensorTaker, WeightFile};
use crate::kernels::algorithm::{Conv1dAlgorithm, PackedConv1dLayer};
use crate::kernels::calibrate::{Conv1dCall, LayerChoice, Selection};
use crate::kernels::conv1d::{
    Activation, Conv1dArgs, Conv1dShape, PackedConv1d, SeqLayout, conv1d,
};
use crate::kernels::isa::Isa;
use crate::kernels::toom_conv1d::{ToomCost, ToomScratch};
use crate::kernels::vmath;
use crate::kernels::{AlignedBuffer, ThreadPool};
use crate::nets::agent_frame::{EgoFrame, nearest, pose_heading, xy_heading};
use crate::nets::config::{
    Frame, IaTcnnConfig, NetworkConfig, NetworkKind, Origin, ResidualBase, Variant,
};
use crate::nets::layers::build_from_file;
use crate::scene::Profile;

/// A loaded IA-TCNN (any variant, either profile) with weights packed for
/// one kernel path.
#[derive(Debug)]
pub struct IaTcnn {
    config: IaTcnnConfig,
    isa: Isa,
    /// Each conv layer packed for the algorithm chosen at load time for
    /// this network's window (the window's length, its known-zero
    /// prediction frames and the steps the head reads are fixed by the
    /// config): by [`Conv1dAlgorithm::choose`]'s cost rule, or timed on this
    /// CPU ([`Selection::Measure`]).
    convs: Vec<PackedConv1dLayer>,
    /// How each of `convs` was chosen.
    choices: Vec<LayerChoice<Conv1dAlgorithm>>,
    blocks: [Block; 3],
    head: PackedConv1d,
}

/// How conv layers (indices into `IaTcnn::convs`) form a causal block.
#[derive(Clone, Debug)]
enum Block {
    /// Convs in sequence, `activation` after the last.
    Plain {
        convs: std::ops::Range<usize>,
        activation: Activation,
    },
    /// `y = relu(x + conv_b(relu(conv_a(x))))`.
    Residual { conv_a: usize, conv_b: usize },
}

/// The predicted future of every slot, in the caller's frame.
///
/// Every tensor is batch-first and slot-major, as `streetcross run` writes
/// them: `mean [B, N, T_pred, D]` with D = 2 (x, y) or 3 (x, y, v), `sigma`
/// likewise, `rho` and `p_valid` `[B, N, T_pred]`, `quat [B, N, T_pred, 2]`
/// for the `pose` profile (empty for `xy`).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Prediction {
    /// Batch size B.
    pub batch: usize,
    /// Agent slots N.
    pub n_max: usize,
    /// Predicted steps.
    pub t_pred: usize,
    /// Values per mean: 2 (x, y) or 3 (x, y, v).
    pub mean_dims: usize,
    /// Gaussian means.
    pub mean: Vec<f32>,
    /// Standard deviations, > 0.
    pub sigma: Vec<f32>,
    /// Correlation of x and y, in (-1, 1).
    pub rho: Vec<f32>,
    /// Probability that the slot's agent is still there.
    pub p_valid: Vec<f32>,
    /// Unit heading quaternion (qw, qz), `pose` only.
    pub quat: Vec<f32>,
}

impl Prediction {
    /// Copies `other` into `self`, reusing `self`'s buffers (no allocation
    /// when the shapes match, unlike `clone`).
    pub fn copy_from(&mut self, other: &Prediction) {
        self.batch = other.batch;
        self.n_max = other.n_max;
        self.t_pred = other.t_pred;
        self.mean_dims = other.mean_dims;
        self.mean.clone_from(&other.mean);
        self.sigma.clone_from(&other.sigma);
        self.rho.clone_from(&other.rho);
        self.p_valid.clone_from(&other.p_valid);
        self.quat.clone_from(&other.quat);
    }
}

/// Buffers for one batch size, allocated once and reused by every forward.
#[derive(Debug)]
pub struct IaTcnnWorkspace {
    batch: usize,
    /// Sequences the last forward ran: `batch` in the scene frame, the
    /// egos of all windows in the agent frame. The layouts below are for
    /// the most there can be; a forward runs the first `sequences`.
    sequences: usize,
    x0: AlignedBuffer,
    x0_layout: SeqLayout,
    /// Three `filters`-wide buffers: ping, pong, and the residual block's
    /// intermediate.
    hidden: [AlignedBuffer; 3],
    hidden_layout: SeqLayout,
    raw: AlignedBuffer,
    raw_layout: SeqLayout,
    /// The Toom-Cook layers' transformed input and point products.
    toom: ToomScratch,
    /// `[B][2]` origin in the caller's frame.
    origin: Vec<f32>,
    /// `[sequence][head slot][8]` what each predicted slot's head outputs
    /// are added to: last observed normalised position (x, y), velocity per
    /// frame (x, y), frames from the last observation to step `t_obs`, and
    /// the held speed and quaternion (v, qw, qz). Step k's position base is
    /// `position + (frames + k) * velocity`. Velocity, speed and quaternion
    /// stay zero unless the config asks for a constant-velocity base. In
    /// the agent frame the values are the ego's, in its own frame.
    residual_base: Vec<f32>,
    /// The agent frame's egos (empty in the scene frame).
    egos: Egos,
    /// `[B][N][T_pred][5|7]` the Gaussians in the normalised frame, times
    /// `p_valid`: ARCP's motion input G.
    fusion_input: Vec<f32>,
    prediction: Prediction,
}

impl IaTcnnWorkspace {
    /// The batch size this workspace serves.
    pub fn batch(&self) -> usize {
        self.batch
    }

    /// Sequences the network ran in the last forward: the batch size in the
    /// scene frame, the egos (slots with a valid frame) of all windows in
    /// the agent frame.
    pub fn sequences(&self) -> usize {
        self.sequences
    }

    /// `layout` (made for the most sequences) cut to the sequences of the
    /// current forward.
    fn running(&self, layout: SeqLayout) -> SeqLayout {
        SeqLayout {
            batch: self.sequences,
            ..layout
        }
    }

    /// The prediction of the last forward.
    pub fn prediction(&self) -> &Prediction {
        &self.prediction
    }

    /// G of the last forward, ARCP's motion input: per scene, slot-major,
    /// then step, then (mu_x, mu_y[, mu_v], sigma_x, sigma_y[, sigma_v],
    /// rho), each times `p_valid`, in the network's normalised frame
    /// (after the residual add, before mapping back). `[B, N*T_pred*(5|7)]`.
    /// In the agent frame, which has no one normalised frame per window,
    /// the caller-frame outputs normalised as the scene frame would:
    /// `(mean - origin) * s`, speed and sigmas times `s`. Either frame:
    /// before the uncertainty floor (config `sigma_floor`).
    pub fn fusion_input(&self) -> &[f32] {
        &self.fusion_input
    }
}

/// The agent frame's egos of one forward, for every slot `e = b * N + slot`
/// of the batch's windows.
#[derive(Debug, Default)]
struct Egos {
    /// `[B*N]` the sequence of each slot's ego, `None` for a slot with no
    /// valid frame.
    sequence_of: Vec<Option<usize>>,
    /// `[B*N]` the slot `e` of each sequence (the first `sequences` used).
    slot_of: Vec<usize>,
    /// `[B*N]` each ego's frame (default for a slot with no valid frame).
    frames: Vec<EgoFrame>,
    /// `[B*N][K]` each ego's neighbours (slots of its window), nearest first.
    neighbours: Vec<Option<usize>>,
    /// `[K]` squared distances of the neighbours held while choosing them.
    distances: Vec<f64>,
    /// `[P][sequences * T_pred]` the head's outputs parameter-major, so that
    /// the vector exp, tanh and sigmoid map contiguous runs.
    params: AlignedBuffer,
}

/// Intermediate tensors of one forward pass, for layer-by-layer comparison
/// with the reference (`trace.*` in the golden files), all time-major.
#[derive(Clone, Debug, Default)]
pub struct Trace {
    /// `(name, shape, values)` in execution order.
    pub tensors: Vec<(String, Vec<usize>, Vec<f32>)>,
}

impl Trace {
    /// The recorded tensor `name`.
    pub fn get(&self, name: &str) -> Option<(&[usize], &[f32])> {
        self.tensors
            .iter()
            .find(|(n, _, _)| n == name)
            .map(|(_, s, v)| (s.as_slice(), v.as_slice()))
    }
}

impl IaTcnn {
    /// Loads a weight file written by `tools/export_weights.py` (or any
    /// trainer that follows the names of `docs/contract.md#tensor-names`) and packs it for `isa`.
    pub fn load(path: impl AsRef<std::path::Path>, isa: Isa) -> Result<IaTcnn> {
        IaTcnn::from_weights(&WeightFile::open(path.as_ref())?, isa)
    }

    /// Builds the network from an opened weight file. Every problem with the
    /// config and the tensors is reported together in one error.
    pub fn from_weights(file: &WeightFile, isa: Isa) -> Result<IaTcnn> {
        IaTcnn::from_weights_with(file, isa, Selection::Rule)
    }

    /// [`IaTcnn::from_weights`] with each conv layer's algorithm chosen by
    /// `selection` (timed on this CPU with [`Selection::Measure`]).
    pub fn from_weights_with(
        file: &WeightFile,
        isa: Isa,
        selection: Selection<'_>,
    ) -> Result<IaTcnn> {
        let pick = |c| match c {
            NetworkConfig::IaTcnn(c) => Some(c),
            _ => None,
        };
        build_from_file(
            file,
            isa,
            selection,
            NetworkKind::IaTcnn,
            pick,
            IaTcnn::build,
        )
    }

    /// Builds the network for `config` from the tensors `take` hands out
    /// (in its current scope), recording every problem there; `None` if any
    /// layer could not be built.
    pub(crate) fn build(
        config: IaTcnnConfig,
        isa: Isa,
        selection: Selection<'_>,
        take: &mut TensorTaker<'_>,
    ) -> Option<IaTcnn> {
        let dilations = config.dilations();
        let filters = config.filters;
        let mut convs = Vec::with_capacity(dilations.len());
        let mut choices = Vec::with_capacity(dilations.len());
        let mut names = Vec::with_capacity(dilations.len());
        let mut blocks = Vec::with_capacity(3);
        let block_act = match config.variant {
            Variant::IaDResTcnn => Activation::Relu,
            Variant::IaTcnn | Variant::IaLinConv => Activation::Tanh,
        };
        for b in 0..3 {
            if b == 1 && config.variant == Variant::IaDResTcnn {
                names.push("blocks.1.conv_a".to_string());
                names.push("blocks.1.conv_b".to_string());
                blocks.push(Block::Residual {
                    conv_a: names.len() - 2,
                    conv_b: names.len() - 1,
                });
            } else {
                let first = names.len();
                for j in 0..config.convs_per_block {
                    names.push(format!("blocks.{b}.convs.{j}"));
                }
                blocks.push(Block::Plain {
                    convs: first..names.len(),
                    activation: block_act,
                });
            }
        }
        debug_assert_eq!(names.len(), dilations.len());
        let mut pack_errors = Vec::new();
        for (i, (name, &dilation)) in names.iter().zip(&dilations).enumerate() {
            let c_in = if i == 0 {
                config.input_channels()
            } else {
                filters
            };
            let shape = Conv1dShape {
                c_in,
                c_out: filters,
                kernel: config.kernel,
                dilation,
            };
            let w = take.get(&format!("{name}.weight"), &[filters, c_in, config.kernel]);
            let bias = take.get(&format!("{name}.bias"), &[filters]);
            if let (Some(w), Some(bias)) = (w, bias) {
                let (in_valid, out_start) = window_of(&config, i, names.len());
                // The scene frame runs one sequence a window, the agent
                // frame one an agent. The rule weighs the robot's call, one
                // window, in the agent frame half full.
                let sequences = match selection {
                    Selection::Measure { batch, agents, .. } if config.frame == Frame::Agent => {
                        batch * agents
                    }
                    Selection::Measure { batch, .. } => batch,
                    Selection::Rule | Selection::Conv1dPinned(_)
                        if config.frame == Frame::Agent =>
                    {
                        config.n_max.div_ceil(2)
                    }
                    Selection::Rule | Selection::Conv1dPinned(_) => 1,
                };
                let call = Conv1dCall {
                    sequences,
                    shape,
                    len: config.seq_len(),
                    in_valid,
                    out_start,
                };
                let packed = call.choose(isa, selection).and_then(|choice| {
                    let conv = choice.chosen.pack(isa, shape, w, bias)?;
                    Ok((conv, choice))
                });
                match packed {
                    Ok((conv, choice)) => {
                        convs.push(conv);
                        choices.push(choice);
                    }
                    Err(e) => pack_errors.push(format!("{name}: {e}")),
                }
            }
        }
        let head_out = config.head_outputs();
        let head_w = take.get("head.weight", &[head_out, filters]);
        let head_b = take.get("head.bias", &[head_out]);
        for e in pack_errors {
            take.problem(e);
        }
        // The head's outputs are packed parameter-major (`[P][N]`; the
        // contract's order is slot-major `[N][P]`, `docs/contract.md#tensor-names`), so that each parameter of every slot
        // is one contiguous run the vector exp, tanh and sigmoid map in place.
        // (The agent frame's head predicts one slot: nothing moves.)
        let params = config.profile.head_params();
        let head_slots = config.head_slots();
        let to_param_major = |x: &[f32], per_row: usize| {
            let mut out = vec![0.0f32; x.len()];
            for (o, row) in x.chunks_exact(per_row).enumerate() {
                let (slot, k) = (o / params, o % params);
                let at = (k * head_slots + slot) * per_row;
                out[at..at + per_row].copy_from_slice(row);
            }
            out
        };
        let head = match (head_w, head_b) {
            (Some(w), Some(b)) => match PackedConv1d::pack_linear(
                isa,
                filters,
                head_out,
                &to_param_major(w, filters),
                &to_param_major(b, 1),
            ) {
                Ok(h) => Some(h),
                Err(e) => {
                    take.problem(format!("head: {e}"));
                    None
                }
            },
            _ => None,
        };
        if convs.len() != dilations.len() {
            return None;
        }
        Some(IaTcnn {
            config,
            isa,
            convs,
            choices,
            blocks: blocks.try_into().ok()?,
            head: head?,
        })
    }

    /// The network's config.
    pub fn config(&self) -> &IaTcnnConfig {
        &self.config
    }

    /// Sets the uncertainty floor (config `sigma_floor`, metres per step,
    /// `docs/contract.md#uncertainty-floor`) in place of the file's, e.g. to
    /// evaluate a floor without rewriting the file. It changes the output
    /// Gaussians only, not ARCP's G. An error for a negative or non-finite
    /// value.
    pub fn set_sigma_floor(&mut self, metres_per_step: f32) -> Result<()> {
        if !(metres_per_step.is_finite() && metres_per_step >= 0.0) {
            return Err(Error::invalid(
                "sigma_floor",
                format!("expected a finite number >= 0 (metres per step), got {metres_per_step}"),
            ));
        }
        self.config.sigma_floor = metres_per_step;
        Ok(())
    }

    /// The kernel path the weights are packed for.
    pub fn isa(&self) -> Isa {
        self.isa
    }

    /// Expected length of a `window` slice for `batch` scenes.
    pub fn window_len(&self, batch: usize) -> usize {
        batch * self.config.n_max * self.config.t_obs * self.config.features()
    }

    /// Expected length of a `mask` slice for `batch` scenes.
    pub fn mask_len(&self, batch: usize) -> usize {
        batch * self.config.n_max * self.config.t_obs
    }

    /// Multiply-adds of one forward pass per scene (per agent in the agent
    /// frame, which runs one sequence per agent seen), as the kernels run it
    /// (taps wholly in the causal padding or in the empty prediction frames
    /// skipped, the last conv only over the steps the head reads, the
    /// Toom-Cook layers' point products), and as a dense conv would.
    pub fn macs_per_scene(&self) -> (u64, u64) {
        let c = &self.config;
        let len = c.seq_len();
        let mut done = 0u64;
        let mut dense = 0u64;
        for (i, conv) in self.convs.iter().enumerate() {
            let s = conv.shape();
            let (in_valid, out_start) = self.window_of(i);
            done += conv
                .algorithm()
                .macs(&ToomCost::of(s, len, in_valid, out_start));
            dense += (len * s.kernel * s.c_in * s.c_out) as u64;
        }
        let head = (c.t_pred * c.filters * self.head.shape().c_out) as u64;
        (done + head, dense + head)
    }

    /// The algorithm each conv layer runs, in order: `"direct"`,
    /// `"toom-cook-3"` or `"toom-cook-4"` (blocks of 3 or 4 steps).
    pub fn conv_algorithms(&self) -> Vec<&'static str> {
        self.convs
            .iter()
            .map(|conv| conv.algorithm().name())
            .collect()
    }

    /// How each conv layer's algorithm was chosen: the rule's pick and,
    /// when measured at load, every candidate's time.
    pub fn conv_choices(&self) -> &[LayerChoice<Conv1dAlgorithm>] {
        &self.choices
    }

    /// Conv layer `i`'s valid input steps and first computed step in a
    /// forward pass: the first layer sees T_obs observed steps, the last is
    /// computed only where the head reads.
    fn window_of(&self, i: usize) -> (usize, usize) {
        window_of(&self.config, i, self.convs.len())
    }

    /// A workspace for `batch` scenes (at least 1). In the agent frame it
    /// holds a sequence for every slot of every window, so any number of
    /// egos runs without allocating.
    pub fn workspace(&self, batch: usize) -> IaTcnnWorkspace {
        let c = &self.config;
        let batch = batch.max(1);
        let len = c.seq_len();
        let sequences = c.max_sequences(batch);
        let x0_layout = SeqLayout::dense(sequences, len, c.input_channels());
        let hidden_layout = SeqLayout::dense(sequences, len, c.filters);
        let raw_layout = SeqLayout::dense(sequences, c.t_pred, self.head.shape().c_out);
        let per_step = batch * c.n_max * c.t_pred;
        let dims = c.profile.mean_dims();
        let egos = match c.frame {
            Frame::Scene => Egos::default(),
            Frame::Agent => Egos {
                sequence_of: vec![None; batch * c.n_max],
                slot_of: vec![0; batch * c.n_max],
                frames: vec![EgoFrame::default(); batch * c.n_max],
                neighbours: vec![None; batch * c.n_max * c.neighbours],
                distances: vec![0.0; c.neighbours],
                params: AlignedBuffer::zeros(raw_layout.buffer_len()),
            },
        };
        IaTcnnWorkspace {
            batch,
            sequences,
            x0: AlignedBuffer::zeros(x0_layout.buffer_len()),
            x0_layout,
            hidden: std::array::from_fn(|_| AlignedBuffer::zeros(hidden_layout.buffer_len())),
            hidden_layout,
            raw: AlignedBuffer::zeros(raw_layout.buffer_len()),
            raw_layout,
            toom: self
                .convs
                .iter()
                .map(|conv| conv.scratch(sequences, len))
                .fold(ToomScratch::default(), ToomScratch::max),
            origin: vec![0.0; batch * 2],
            residual_base: vec![0.0; sequences * c.head_slots() * RESIDUAL_BASE_VALUES],
            egos,
            fusion_input: vec![0.0; per_step * gaussian_values(c.profile)],
            prediction: Prediction {
                batch,
                n_max: c.n_max,
                t_pred: c.t_pred,
                mean_dims: dims,
                mean: vec![0.0; per_step * dims],
                sigma: vec![0.0; per_step * dims],
                rho: vec![0.0; per_step],
                p_valid: vec![0.0; per_step],
                quat: if c.profile == Profile::Pose {
                    vec![0.0; per_step * 2]
                } else {
                    Vec::new()
                },
            },
        }
    }

    /// Predicts every slot's future for `ws.batch()` scenes.
    ///
    /// `window` is `[B, N_max, T_obs, F]` in the caller's frame, `mask`
    /// `[B, N_max, T_obs]` of 0 or 1. Values where the mask is 0 are ignored
    /// (even NaN); elsewhere they must be finite. Allocates nothing.
    pub fn forward<'w>(
        &self,
        pool: &ThreadPool,
        window: &[f32],
        mask: &[f32],
        ws: &'w mut IaTcnnWorkspace,
    ) -> Result<&'w Prediction> {
        self.run(pool, window, mask, ws, None)?;
        Ok(&ws.prediction)
    }

    /// [`forward`](Self::forward), also recording every block's output.
    pub fn forward_traced<'w>(
        &self,
        pool: &ThreadPool,
        window: &[f32],
        mask: &[f32],
        ws: &'w mut IaTcnnWorkspace,
        trace: &mut Trace,
    ) -> Result<&'w Prediction> {
        self.run(pool, window, mask, ws, Some(trace))?;
        Ok(&ws.prediction)
    }

    fn run(
        &self,
        pool: &ThreadPool,
        window: &[f32],
        mask: &[f32],
        ws: &mut IaTcnnWorkspace,
        mut trace: Option<&mut Trace>,
    ) -> Result<()> {
        let c = &self.config;
        self.check_inputs(window, mask, ws)?;
        match c.frame {
            Frame::Scene => self.build_input(pool, window, mask, ws),
            Frame::Agent => self.build_agent_input(pool, window, mask, ws),
        }
        if let Some(t) = trace.as_deref_mut() {
            self.record_input(t, ws);
        }

        let mut cur = Src::X0;
        for (b, block) in self.blocks.iter().enumerate() {
            match block {
                Block::Plain { convs, activation } => {
                    for i in convs.clone() {
                        let dst = free_buffer(&[cur]);
                        let act = if i + 1 == convs.end {
                            *activation
                        } else {
                            Activation::None
                        };
                        // The head reads only the prediction steps of the last
                        // conv; a trace records all of them.
                        let out_start = if trace.is_none() {
                            self.window_of(i).1
                        } else {
                            0
                        };
                        self.conv_step(pool, ws, i, cur, dst, None, act, out_start)?;
                        cur = Src::Hidden(dst);
                    }
                }
                Block::Residual { conv_a, conv_b } => {
                    let Src::Hidden(x) = cur else {
                        return Err(Error::invalid(
                            "ia_tcnn",
                            "a residual block cannot be the first block",
                        ));
                    };
                    let mid = free_buffer(&[cur]);
                    let out = free_buffer(&[cur, Src::Hidden(mid)]);
                    self.conv_step(pool, ws, *conv_a, cur, mid, None, Activation::Relu, 0)?;
                    self.conv_step(
                        pool,
                        ws,
                        *conv_b,
                        Src::Hidden(mid),
                        out,
                        Some(x),
                        Activation::Relu,
                        0,
                    )?;
                    cur = Src::Hidden(out);
                }
            }
            if let (Some(t), Src::Hidden(k)) = (trace.as_deref_mut(), cur) {
                let name = format!("trace.block{b}");
                self.record_sequences(t, &name, &ws.hidden[k], ws.hidden_layout, ws);
            }
        }

        let Src::Hidden(last) = cur else {
            return Err(Error::invalid("ia_tcnn", "the network has no conv layer"));
        };
        let (in_layout, out_layout) = (ws.running(ws.hidden_layout), ws.running(ws.raw_layout));
        conv1d(
            pool,
            &self.head,
            Conv1dArgs {
                input: &ws.hidden[last],
                in_layout,
                in_valid: c.seq_len(),
                output: &mut ws.raw,
                out_layout,
                out_start: c.t_obs,
                residual: None,
                activation: Activation::None,
            },
        )?;
        match (c.frame, trace) {
            (Frame::Scene, Some(t)) => {
                // Back to the contract's slot-major order for the comparison.
                let (n, params) = (c.n_max, c.profile.head_params());
                let slot_major: Vec<f32> = ws
                    .raw
                    .chunks_exact(n * params)
                    .flat_map(|row| {
                        (0..n * params).map(move |o| row[(o % params) * n + o / params])
                    })
                    .collect();
                record_seq(t, "trace.head", &slot_major, ws.raw_layout);
            }
            // One slot per sequence: already in the contract's order.
            (Frame::Agent, Some(t)) => {
                self.record_sequences(t, "trace.head", &ws.raw, ws.raw_layout, ws)
            }
            (_, None) => {}
        }
        match c.frame {
            Frame::Scene => self.transform_head(pool, ws),
            Frame::Agent => self.transform_agent_head(pool, ws),
        }
    }

    /// Records the built input: `trace.input`, and `trace.origin` (each
    /// window's origin); in the agent frame also `trace.ego` (each slot's
    /// ego origin and heading, caller's frame, zero for no ego) and
    /// `trace.neighbours` (its neighbours' slots, -1 for none).
    fn record_input(&self, t: &mut Trace, ws: &IaTcnnWorkspace) {
        let c = &self.config;
        let batch = ws.batch;
        self.record_sequences(t, "trace.input", &ws.x0, ws.x0_layout, ws);
        if c.frame == Frame::Agent {
            let egos = &ws.egos;
            let ego: Vec<f32> = egos
                .frames
                .iter()
                .flat_map(|f| [f.origin[0], f.origin[1], f.heading])
                .collect();
            let slots = batch * c.n_max;
            t.tensors.push(("trace.ego".into(), vec![slots, 3], ego));
            let neighbours = egos
                .neighbours
                .iter()
                .map(|n| n.map_or(-1.0, |j| j as f32))
                .collect();
            t.tensors.push((
                "trace.neighbours".into(),
                vec![slots, c.neighbours],
                neighbours,
            ));
        }
        t.tensors
            .push(("trace.origin".into(), vec![batch, 2], ws.origin.clone()));
    }

    /// Records the first `ws.sequences()` sequences of `buf` (laid out by
    /// `layout`) as trace tensor `name`: as they are in the scene frame; in
    /// the agent frame one sequence per slot of the batch, `[B*N, len, C]`,
    /// zero for slots with no ego.
    fn record_sequences(
        &self,
        t: &mut Trace,
        name: &str,
        buf: &[f32],
        layout: SeqLayout,
        ws: &IaTcnnWorkspace,
    ) {
        if self.config.frame == Frame::Scene {
            return record_seq(t, name, buf, ws.running(layout));
        }
        let slots = &ws.egos.sequence_of;
        let mut out = Vec::with_capacity(slots.len() * layout.len * layout.channels);
        for sequence in slots {
            for step in 0..layout.len {
                match sequence {
                    Some(q) => out.extend_from_slice(&buf[layout.row(*q, step)]),
                    None => out.extend(std::iter::repeat_n(0.0, layout.channels)),
                }
            }
        }
        t.tensors.push((
            name.to_string(),
            vec![slots.len(), layout.len, layout.channels],
            out,
        ));
    }

    /// Runs conv layer `conv` from `src` into hidden buffer `dst`, adding
    /// hidden buffer `residual` before the activation when given.
    #[allow(clippy::too_many_arguments)]
    fn conv_step(
        &self,
        pool: &ThreadPool,
        ws: &mut IaTcnnWorkspace,
        conv: usize,
        src: Src,
        dst: usize,
        residual: Option<usize>,
        activation: Activation,
        out_start: usize,
    ) -> Result<()> {
        let hl = ws.running(ws.hidden_layout);
        let x0_layout = ws.running(ws.x0_layout);
        let aliased = || {
            Error::invalid(
                "ia_tcnn",
                "conv input, residual and output must be distinct buffers",
            )
        };
        let (input, in_layout, in_valid, output, residual) = match (src, residual) {
            (Src::X0, None) => (
                &ws.x0[..],
                x0_layout,
                self.config.t_obs,
                &mut ws.hidden[dst][..],
                None,
            ),
            (Src::Hidden(s), None) => {
                let [i, o] = ws
                    .hidden
                    .get_disjoint_mut([s, dst])
                    .map_err(|_| aliased())?;
                (&i[..], hl, hl.len, &mut o[..], None)
            }
            (Src::Hidden(s), Some(r)) => {
                let [i, r, o] = ws
                    .hidden
                    .get_disjoint_mut([s, r, dst])
                    .map_err(|_| aliased())?;
                (&i[..], hl, hl.len, &mut o[..], Some((&r[..], hl)))
            }
            (Src::X0, Some(_)) => return Err(aliased()),
        };
        let args = Conv1dArgs {
            input,
            in_layout,
            in_valid,
            output,
            out_layout: offset_layout(hl, out_start),
            out_start,
            residual,
            activation,
        };
        self.convs[conv].run(pool, args, &mut ws.toom)
    }

    fn check_inputs(&self, window: &[f32], mask: &[f32], ws: &IaTcnnWorkspace) -> Result<()> {
        let c = &self.config;
        let batch = ws.batch;
        let mut problems = Problems::new();
        if ws.prediction.n_max != c.n_max
            || ws.x0_layout.channels != c.input_channels()
            || ws.x0_layout.batch != c.max_sequences(batch)
        {
            problems.push("workspace was made by a different network");
        }
        if window.len() != self.window_len(batch) {
            problems.push(format!(
                "window has {} values, expected [B={batch}, N_max={}, T_obs={}, F={}] = {}",
                window.len(),
                c.n_max,
                c.t_obs,
                c.features(),
                self.window_len(batch)
            ));
        }
        if mask.len() != self.mask_len(batch) {
            problems.push(format!(
                "mask has {} values, expected [B={batch}, N_max={}, T_obs={}] = {}",
                mask.len(),
                c.n_max,
                c.t_obs,
                self.mask_len(batch)
            ));
        }
        if !problems.is_empty() {
            return problems.into_result("ia_tcnn input");
        }
        let f = c.features();
        let mut bad_mask = 0usize;
        let mut first_bad_mask = None;
        let mut bad_values = 0usize;
        let mut first_bad_value = None;
        for (i, &m) in mask.iter().enumerate() {
            if m == 1.0 {
                let row = &window[i * f..(i + 1) * f];
                if row.iter().any(|v| !v.is_finite()) {
                    bad_values += 1;
                    first_bad_value.get_or_insert(i);
                }
            } else if m != 0.0 {
                bad_mask += 1;
                first_bad_mask.get_or_insert(i);
            }
        }
        let at = |i: usize| {
            let per_scene = c.n_max * c.t_obs;
            format!(
                "[b={}, slot={}, t={}]",
                i / per_scene,
                (i % per_scene) / c.t_obs,
                i % c.t_obs
            )
        };
        if let Some(i) = first_bad_mask {
            problems.push(format!(
                "mask holds {bad_mask} values other than 0 or 1, first at {}",
                at(i)
            ));
        }
        if let Some(i) = first_bad_value {
            problems.push(format!(
                "window holds {bad_values} non-finite observations where the mask is 1, first at {}",
                at(i)
            ));
        }
        problems.into_result("ia_tcnn input")
    }

    /// Origin, normalisation, masking and slot-major channels into `x0`,
    /// and each slot's residual base; one scene per parallel item.
    fn build_input(
        &self,
        pool: &ThreadPool,
        window: &[f32],
        mask: &[f32],
        ws: &mut IaTcnnWorkspace,
    ) {
        let c = &self.config;
        let (n, t_obs, f) = (c.n_max, c.t_obs, c.features());
        let scene_layout = SeqLayout {
            batch: 1,
            ..ws.x0_layout
        };
        pool.run_split(
            ws.batch,
            [&mut ws.x0, &mut ws.origin, &mut ws.residual_base],
            &|b, [x0, origin, base]| {
                let scene = &window[b * n * t_obs * f..(b + 1) * n * t_obs * f];
                let scene_mask = &mask[b * n * t_obs..(b + 1) * n * t_obs];
                self.build_scene(scene, scene_mask, scene_layout, x0, origin, base);
            },
        );
    }

    /// [`Self::build_input`] for one scene: `x0` laid out by `layout`
    /// (batch 1), `origin [2]`, `base [N][RESIDUAL_BASE_VALUES]`.
    fn build_scene(
        &self,
        scene: &[f32],
        scene_mask: &[f32],
        layout: SeqLayout,
        x0: &mut [f32],
        origin_out: &mut [f32],
        residual_base: &mut [f32],
    ) {
        let c = &self.config;
        let (t_obs, f) = (c.t_obs, c.features());
        let scale = c.input_scale;
        let stride = if c.mask_channel { f + 1 } else { f };
        let origin = self.scene_origin(scene, scene_mask);
        origin_out.copy_from_slice(&origin);
        for (slot, base) in residual_base
            .chunks_exact_mut(RESIDUAL_BASE_VALUES)
            .enumerate()
        {
            let mut seen = LastObservations::default();
            for t in 0..t_obs {
                let valid = scene_mask[slot * t_obs + t] == 1.0;
                let obs = &scene[(slot * t_obs + t) * f..(slot * t_obs + t + 1) * f];
                let row = layout.index(0, t, slot * stride);
                let dst = &mut x0[row..row + stride];
                if valid {
                    dst[0] = (obs[0] - origin[0]) * scale;
                    dst[1] = (obs[1] - origin[1]) * scale;
                    if f == 5 {
                        dst[2] = obs[2] * scale;
                        dst[3] = obs[3];
                        dst[4] = obs[4];
                    }
                    seen.observe(t, &dst[..f]);
                } else {
                    dst[..f].fill(0.0);
                }
                if c.mask_channel {
                    dst[f] = if valid { 1.0 } else { 0.0 };
                }
            }
            seen.write_base(c, base);
        }
    }

    /// A window's origin in the caller's frame: zero, or the centroid of
    /// the last valid positions of its slots (zero with none).
    fn scene_origin(&self, scene: &[f32], scene_mask: &[f32]) -> [f32; 2] {
        let c = &self.config;
        let (n, t_obs, f) = (c.n_max, c.t_obs, c.features());
        match c.origin {
            Origin::Robot => [0.0f32, 0.0],
            Origin::Centroid => {
                let (mut sx, mut sy, mut count) = (0.0f64, 0.0f64, 0usize);
                for slot in 0..n {
                    if let Some(t) = last_valid_frame(scene_mask, slot, t_obs) {
                        let at = (slot * t_obs + t) * f;
                        sx += scene[at] as f64;
                        sy += scene[at + 1] as f64;
                        count += 1;
                    }
                }
                if count == 0 {
                    [0.0, 0.0]
                } else {
                    [(sx / count as f64) as f32, (sy / count as f64) as f32]
                }
            }
        }
    }

    /// The agent frame's input: each window's origin (for G), each slot's
    /// ego frame and neighbours, then, one ego per parallel item, its view
    /// into `x0` (sequences numbered in slot order over the batch) and its
    /// residual base.
    fn build_agent_input(
        &self,
        pool: &ThreadPool,
        window: &[f32],
        mask: &[f32],
        ws: &mut IaTcnnWorkspace,
    ) {
        let c = &self.config;
        let (n, t_obs, f, k) = (c.n_max, c.t_obs, c.features(), c.neighbours);
        let scene_of = |b: usize| {
            (
                &window[b * n * t_obs * f..(b + 1) * n * t_obs * f],
                &mask[b * n * t_obs..(b + 1) * n * t_obs],
            )
        };
        let Egos {
            sequence_of,
            slot_of,
            frames,
            neighbours,
            distances,
            ..
        } = &mut ws.egos;
        let mut sequences = 0;
        for b in 0..ws.batch {
            let (scene, scene_mask) = scene_of(b);
            let origin = self.scene_origin(scene, scene_mask);
            ws.origin[b * 2..b * 2 + 2].copy_from_slice(&origin);
            for slot in 0..n {
                let e = b * n + slot;
                let mut valid = (0..t_obs)
                    .rev()
                    .filter(|&t| scene_mask[slot * t_obs + t] == 1.0);
                let Some(t_last) = valid.next() else {
                    sequence_of[e] = None;
                    frames[e] = EgoFrame::default();
                    continue;
                };
                let obs = |t: usize| &scene[(slot * t_obs + t) * f..][..f];
                let last = [obs(t_last)[0], obs(t_last)[1]];
                let heading = match c.profile {
                    Profile::Xy => xy_heading(
                        valid.next().map(|t| [obs(t)[0], obs(t)[1]]),
                        last,
                        c.heading_min_step,
                    ),
                    Profile::Pose => pose_heading(obs(t_last)[3], obs(t_last)[4]),
                };
                frames[e] = EgoFrame::new(last, heading);
                sequence_of[e] = Some(sequences);
                slot_of[sequences] = e;
                sequences += 1;
            }
            for slot in 0..n {
                let e = b * n + slot;
                let chosen = &mut neighbours[e * k..(e + 1) * k];
                if sequence_of[e].is_none() {
                    chosen.fill(None);
                    continue;
                }
                let others = (0..n)
                    .filter(|&j| j != slot && sequence_of[b * n + j].is_some())
                    .map(|j| (j, frames[b * n + j].origin));
                nearest(frames[e].origin, others, chosen, distances);
            }
        }
        ws.sequences = sequences;
        let layout = SeqLayout {
            batch: 1,
            ..ws.x0_layout
        };
        let x0_len = sequences * layout.batch_stride();
        let egos = &ws.egos;
        pool.run_split(
            sequences,
            [
                &mut ws.x0[..x0_len],
                &mut ws.residual_base[..sequences * RESIDUAL_BASE_VALUES],
            ],
            &|q, [x0, base]| {
                let e = egos.slot_of[q];
                let (scene, scene_mask) = scene_of(e / n);
                let chosen = &egos.neighbours[e * k..(e + 1) * k];
                let view = EgoView {
                    slot: e % n,
                    frame: egos.frames[e],
                    neighbours: chosen,
                };
                self.build_ego(scene, scene_mask, view, layout, x0, base);
            },
        );
    }

    /// One ego's sequence into `x0` (laid out by `layout`, batch 1): the
    /// ego's slot, then its neighbours' (zero past the last), each in the
    /// ego's frame; and the ego's residual base, `base [8]`, in that frame.
    fn build_ego(
        &self,
        scene: &[f32],
        scene_mask: &[f32],
        view: EgoView<'_>,
        layout: SeqLayout,
        x0: &mut [f32],
        base: &mut [f32],
    ) {
        let c = &self.config;
        let (t_obs, f) = (c.t_obs, c.features());
        let scale = c.input_scale;
        let stride = if c.mask_channel { f + 1 } else { f };
        let frame = view.frame;
        let mut seen = LastObservations::default();
        let agents = std::iter::once(Some(view.slot)).chain(view.neighbours.iter().copied());
        for (input_slot, agent) in agents.enumerate() {
            for t in 0..t_obs {
                let row = layout.index(0, t, input_slot * stride);
                let dst = &mut x0[row..row + stride];
                // Mask 0 (or no agent): every channel zero, the mask's too.
                let Some(j) = agent.filter(|&j| scene_mask[j * t_obs + t] == 1.0) else {
                    dst.fill(0.0);
                    continue;
                };
                let obs = &scene[(j * t_obs + t) * f..(j * t_obs + t + 1) * f];
                dst[..2].copy_from_slice(&frame.position_in([obs[0], obs[1]], scale));
                if f == 5 {
                    dst[2] = obs[2] * scale;
                    dst[3..5].copy_from_slice(&frame.quat_in([obs[3], obs[4]]));
                }
                if c.mask_channel {
                    dst[f] = 1.0;
                }
                if input_slot == 0 {
                    seen.observe(t, &dst[..f]);
                }
            }
        }
        seen.write_base(c, base);
    }

    /// Raw head outputs to Gaussians in the caller's frame, and G; one
    /// scene per parallel item.
    fn transform_head(&self, pool: &ThreadPool, ws: &mut IaTcnnWorkspace) -> Result<()> {
        let (origin, residual_base) = (&ws.origin, &ws.residual_base);
        let per_scene = self.config.n_max * RESIDUAL_BASE_VALUES;
        let pred = &mut ws.prediction;
        // The vector maths can only fail for a path this CPU lacks, which
        // packing already ruled out; the first failure is kept all the same.
        let failure = std::sync::Mutex::new(None);
        pool.run_split(
            ws.batch,
            [
                &mut ws.raw,
                &mut pred.mean,
                &mut pred.sigma,
                &mut pred.rho,
                &mut pred.p_valid,
                &mut pred.quat,
                &mut ws.fusion_input,
            ],
            &|b, [raw, mean, sigma, rho, p_valid, quat, fusion]| {
                let decoded = self.decode_scene(
                    raw,
                    [origin[b * 2], origin[b * 2 + 1]],
                    &residual_base[b * per_scene..(b + 1) * per_scene],
                    [mean, sigma, rho, p_valid, quat, fusion],
                );
                if let Err(e) = decoded {
                    failure
                        .lock()
                        .unwrap_or_else(|e| e.into_inner())
                        .get_or_insert(e);
                }
            },
        );
        match failure.into_inner().unwrap_or_else(|e| e.into_inner()) {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }

    /// [`Self::transform_head`] for one scene: `raw [T_pred][P*N]` (mapped
    /// in place), and the scene's part of mean, sigma, rho, p_valid, quat
    /// and G.
    fn decode_scene(
        &self,
        raw: &mut [f32],
        origin: [f32; 2],
        residual_base: &[f32],
        [mean, sigma, rho, p_valid, quat, fusion]: [&mut [f32]; 6],
    ) -> Result<()> {
        let c = &self.config;
        let t_pred = c.t_pred;
        let p = c.profile.head_params();
        let row_len = c.n_max * p;
        let inv_scale = 1.0 / c.input_scale;
        let pose = c.profile == Profile::Pose;
        let dims = c.profile.mean_dims();
        let gv = gaussian_values(c.profile);
        let n = c.n_max;
        // Parameter `k` of every slot at `step` is `raw[step][k * n..(k + 1) * n]`
        // (the head is packed parameter-major). Map sigma, rho and validity
        // in place: contiguous runs, no gather.
        let HeadColumns {
            log_sigma,
            rho: rho_col,
            valid: valid_col,
        } = HeadColumns::of(c.profile);
        for row in raw.chunks_exact_mut(row_len) {
            map_head_params(self.isa, c.profile, row, n)?;
        }
        // Slot by slot, step by step: the outputs are slot-major, so each
        // slot's are one contiguous run of every output (the head's rows are
        // read with a stride instead, which costs less than strided stores).
        for slot in 0..n {
            let base = &residual_base[slot * RESIDUAL_BASE_VALUES..][..RESIDUAL_BASE_VALUES];
            let held = if c.residual {
                [base[5], base[6], base[7]]
            } else {
                [0.0; 3]
            };
            let steps = slot * t_pred..(slot + 1) * t_pred;
            let outputs = mean[steps.start * dims..steps.end * dims]
                .chunks_exact_mut(dims)
                .zip(sigma[steps.start * dims..steps.end * dims].chunks_exact_mut(dims))
                .zip(&mut rho[steps.clone()])
                .zip(&mut p_valid[steps.clone()])
                .zip(fusion[steps.start * gv..steps.end * gv].chunks_exact_mut(gv));
            for (step, ((((m, sg), rho_out), valid_out), g)) in outputs.enumerate() {
                let row = &raw[step * row_len..][..row_len];
                let param = |k: usize| row[k * n + slot];
                // (x, y) added to the head's outputs: the last observed
                // position, moved on by the velocity of a constant-velocity base.
                let [off_x, off_y] = if c.residual {
                    residual_offset(base, step)
                } else {
                    [0.0, 0.0]
                };
                let (x, y) = (param(0) + off_x, param(1) + off_y);
                let (sx, sy) = (param(log_sigma), param(log_sigma + 1));
                let (r, p) = (param(rho_col), param(valid_col));
                *valid_out = p;
                m[0] = x * inv_scale + origin[0];
                m[1] = y * inv_scale + origin[1];
                // G (below) keeps the unfloored sigmas and rho.
                let ([fx, fy], fr) =
                    floored([sx * inv_scale, sy * inv_scale], r, c.sigma_floor, step);
                sg[0] = fx;
                sg[1] = fy;
                *rho_out = fr;
                if pose {
                    let v = param(2) + held[0];
                    let sv = param(log_sigma + 2);
                    m[2] = v * inv_scale;
                    sg[2] = sv * inv_scale;
                    let q = [param(7) + held[1], param(8) + held[2]];
                    let norm = (q[0] * q[0] + q[1] * q[1]).sqrt().max(1e-12);
                    let o = (steps.start + step) * 2;
                    quat[o] = q[0] / norm;
                    quat[o + 1] = q[1] / norm;
                    // Element by element: `copy_from_slice` of a runtime
                    // length is a memcpy call per step and slot.
                    for (dst, v) in g.iter_mut().zip([x, y, v, sx, sy, sv, r]) {
                        *dst = v * p;
                    }
                } else {
                    for (dst, v) in g.iter_mut().zip([x, y, sx, sy, r]) {
                        *dst = v * p;
                    }
                }
            }
        }
        Ok(())
    }
}

impl IaTcnn {
    /// The agent frame's raw head outputs to Gaussians in the caller's
    /// frame, and G: the head's outputs parameter-major and mapped, then
    /// one slot of the batch per parallel item.
    fn transform_agent_head(&self, pool: &ThreadPool, ws: &mut IaTcnnWorkspace) -> Result<()> {
        let c = &self.config;
        let p = c.profile.head_params();
        let steps = ws.sequences * c.t_pred;
        let params = &mut ws.egos.params[..p * steps];
        for (i, row) in ws.raw[..steps * p].chunks_exact(p).enumerate() {
            for (k, &v) in row.iter().enumerate() {
                params[k * steps + i] = v;
            }
        }
        map_head_params(self.isa, c.profile, params, steps)?;
        let (origin, residual_base, egos) = (&ws.origin, &ws.residual_base, &ws.egos);
        let pred = &mut ws.prediction;
        pool.run_split(
            ws.batch * c.n_max,
            [
                &mut pred.mean,
                &mut pred.sigma,
                &mut pred.rho,
                &mut pred.p_valid,
                &mut pred.quat,
                &mut ws.fusion_input,
            ],
            &|e, outputs| {
                let b = e / c.n_max;
                let ego = egos.sequence_of[e].map(|q| {
                    let base = &residual_base[q * RESIDUAL_BASE_VALUES..][..RESIDUAL_BASE_VALUES];
                    (q, egos.frames[e], base)
                });
                let origin = [origin[b * 2], origin[b * 2 + 1]];
                self.decode_ego(&egos.params[..p * steps], steps, ego, origin, outputs);
            },
        );
        Ok(())
    }

    /// One slot's outputs in the agent frame from the mapped head outputs
    /// `params [P][steps]`: its ego's `(sequence, frame, residual base)`,
    /// or the outputs of a slot with no ego (mean 0, sigma 1, rho 0,
    /// p_valid 0, quat (1, 0), G 0).
    fn decode_ego(
        &self,
        params: &[f32],
        steps: usize,
        ego: Option<(usize, EgoFrame, &[f32])>,
        origin: [f32; 2],
        [mean, sigma, rho, p_valid, quat, fusion]: [&mut [f32]; 6],
    ) {
        let Some((q, frame, base)) = ego else {
            mean.fill(0.0);
            sigma.fill(1.0);
            rho.fill(0.0);
            p_valid.fill(0.0);
            for q in quat.chunks_exact_mut(2) {
                q.copy_from_slice(&[1.0, 0.0]);
            }
            fusion.fill(0.0);
            return;
        };
        let c = &self.config;
        let (scale, inv_scale) = (c.input_scale, 1.0 / c.input_scale);
        let dims = c.profile.mean_dims();
        let gv = gaussian_values(c.profile);
        let HeadColumns {
            log_sigma,
            rho: rho_col,
            valid: valid_col,
        } = HeadColumns::of(c.profile);
        let held = if c.residual {
            [base[5], base[6], base[7]]
        } else {
            [0.0; 3]
        };
        let outputs = mean
            .chunks_exact_mut(dims)
            .zip(sigma.chunks_exact_mut(dims))
            .zip(rho.iter_mut())
            .zip(p_valid.iter_mut())
            .zip(fusion.chunks_exact_mut(gv));
        for (step, ((((m, sg), rho_out), valid_out), g)) in outputs.enumerate() {
            let param = |k: usize| params[k * steps + q * c.t_pred + step];
            let [off_x, off_y] = if c.residual {
                residual_offset(base, step)
            } else {
                [0.0, 0.0]
            };
            let xy = frame.position_out([param(0) + off_x, param(1) + off_y], inv_scale);
            let ([sx, sy], r) = frame.gaussian_out(
                [param(log_sigma), param(log_sigma + 1)],
                param(rho_col),
                inv_scale,
            );
            let p = param(valid_col);
            m[..2].copy_from_slice(&xy);
            // G (below) keeps the unfloored sigmas and rho.
            let (floored_sigma, floored_rho) = floored([sx, sy], r, c.sigma_floor, step);
            sg[..2].copy_from_slice(&floored_sigma);
            *rho_out = floored_rho;
            *valid_out = p;
            // G from the caller-frame outputs, normalised as the scene
            // frame's (so one ARCP fusion layer reads either frame).
            let (gx, gy) = ((xy[0] - origin[0]) * scale, (xy[1] - origin[1]) * scale);
            if dims == 3 {
                m[2] = (param(2) + held[0]) * inv_scale;
                sg[2] = param(log_sigma + 2) * inv_scale;
                let raw_q = [param(7) + held[1], param(8) + held[2]];
                let norm = (raw_q[0] * raw_q[0] + raw_q[1] * raw_q[1])
                    .sqrt()
                    .max(1e-12);
                let turned = frame.quat_out([raw_q[0] / norm, raw_q[1] / norm]);
                quat[step * 2..step * 2 + 2].copy_from_slice(&turned);
                let values = [
                    gx,
                    gy,
                    m[2] * scale,
                    sx * scale,
                    sy * scale,
                    sg[2] * scale,
                    r,
                ];
                for (dst, v) in g.iter_mut().zip(values) {
                    *dst = v * p;
                }
            } else {
                for (dst, v) in g.iter_mut().zip([gx, gy, sx * scale, sy * scale, r]) {
                    *dst = v * p;
                }
            }
        }
    }
}

/// The agents one ego sees: its slot, its frame, its neighbours' slots.
#[derive(Clone, Copy)]
struct EgoView<'a> {
    slot: usize,
    frame: EgoFrame,
    neighbours: &'a [Option<usize>],
}

/// A slot's last two valid frames and the pose values held at the last,
/// from its normalised features in time order: what its residual base
/// is made of.
#[derive(Default)]
struct LastObservations {
    /// (frame, position) of the last and the one before.
    last: Option<(usize, [f32; 2])>,
    prev: Option<(usize, [f32; 2])>,
    /// Speed and quaternion (v, qw, qz) at the last, `pose` only.
    held: [f32; 3],
}

impl LastObservations {
    /// The slot's normalised features at valid frame `t` (after every
    /// earlier one).
    fn observe(&mut self, t: usize, features: &[f32]) {
        self.prev = self.last;
        self.last = Some((t, [features[0], features[1]]));
        if features.len() == 5 {
            self.held.copy_from_slice(&features[2..5]);
        }
    }

    /// The residual base of the slot (zero for a slot never seen).
    fn write_base(&self, c: &IaTcnnConfig, base: &mut [f32]) {
        base.fill(0.0);
        let Some((t_last, p_last)) = self.last else {
            return;
        };
        base[..2].copy_from_slice(&p_last);
        base[4] = (c.t_obs - t_last) as f32;
        if c.residual_base == ResidualBase::ConstantVelocity {
            if let Some((t_prev, p_prev)) = self.prev {
                let gap = (t_last - t_prev) as f32;
                base[2] = (p_last[0] - p_prev[0]) / gap;
                base[3] = (p_last[1] - p_prev[1]) / gap;
            }
            base[5..8].copy_from_slice(&self.held);
        }
    }
}

/// The (x, y) a slot's head offsets at prediction step `step` are added
/// to, from its residual base: the last position moved on at the base's
/// velocity.
#[inline]
fn residual_offset(base: &[f32], step: usize) -> [f32; 2] {
    let ahead = base[4] + step as f32;
    [base[0] + ahead * base[2], base[1] + ahead * base[3]]
}

/// One step's caller-frame position Gaussian under the uncertainty floor
/// (`docs/contract.md#uncertainty-floor`): `(floor * (step + 1))^2 I` added
/// to its covariance, in f64; unchanged when `floor` is 0.
#[inline]
fn floored(sigma: [f32; 2], rho: f32, floor: f32, step: usize) -> ([f32; 2], f32) {
    if floor == 0.0 {
        return (sigma, rho);
    }
    let f = f64::from(floor) * (step + 1) as f64;
    let (sx, sy) = (f64::from(sigma[0]), f64::from(sigma[1]));
    let (fx, fy) = ((sx * sx + f * f).sqrt(), (sy * sy + f * f).sqrt());
    // fx, fy >= f > 0.
    let r = f64::from(rho) * sx * sy / (fx * fy);
    ([fx as f32, fy as f32], r as f32)
}

/// The last frame in which `slot` of a window's mask is valid.
fn last_valid_frame(scene_mask: &[f32], slot: usize, t_obs: usize) -> Option<usize> {
    (0..t_obs)
        .rev()
        .find(|&t| scene_mask[slot * t_obs + t] == 1.0)
}

/// Where the mapped parameters sit among a profile's P head outputs: the
/// first log-sigma (then one per mean dimension), the correlation, the
/// validity logit.
struct HeadColumns {
    log_sigma: usize,
    rho: usize,
    valid: usize,
}

impl HeadColumns {
    fn of(profile: Profile) -> Self {
        match profile {
            Profile::Xy => HeadColumns {
                log_sigma: 2,
                rho: 4,
                valid: 5,
            },
            Profile::Pose => HeadColumns {
                log_sigma: 3,
                rho: 6,
                valid: 9,
            },
        }
    }
}

/// Maps head outputs laid out parameter-major, `row [P][n]`, in place:
/// `exp` of the log-sigmas, `tanh` of the correlation, `sigmoid` of the
/// validity; each a contiguous run for the vector maths.
fn map_head_params(isa: Isa, profile: Profile, row: &mut [f32], n: usize) -> Result<()> {
    let cols = HeadColumns::of(profile);
    let dims = profile.mean_dims();
    vmath::exp_inplace(
        isa,
        &mut row[cols.log_sigma * n..(cols.log_sigma + dims) * n],
    )?;
    vmath::tanh_inplace(isa, &mut row[cols.rho * n..(cols.rho + 1) * n])?;
    vmath::sigmoid_inplace(isa, &mut row[cols.valid * n..(cols.valid + 1) * n])
}

/// Values per slot in the workspace's residual base: position (2),
/// velocity (2), frames since the last observation (1), held speed and
/// quaternion (3).
const RESIDUAL_BASE_VALUES: usize = 8;

/// Values per step in G: (mu, sigma, rho) of the profile.
fn gaussian_values(profile: Profile) -> usize {
    match profile {
        Profile::Xy => 5,
        Profile::Pose => 7,
    }
}

/// A layout view whose step 0 is step `start` of `layout` (same buffer).
fn offset_layout(layout: SeqLayout, start: usize) -> SeqLayout {
    SeqLayout {
        pad: layout.pad + start,
        len: layout.len - start,
        ..layout
    }
}

/// Where a conv reads from: the built input, or a hidden buffer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Src {
    X0,
    Hidden(usize),
}

/// Conv layer `i` of `convs`: its valid input steps and first computed step
/// in a forward pass without a trace.
fn window_of(config: &IaTcnnConfig, i: usize, convs: usize) -> (usize, usize) {
    let in_valid = if i == 0 {
        config.t_obs
    } else {
        config.seq_len()
    };
    let out_start = if i + 1 == convs { config.t_obs } else { 0 };
    (in_valid, out_start)
}

/// The lowest-numbered hidden buffer none of `busy` holds.
fn free_buffer(busy: &[Src]) -> usize {
    (0..3)
        .find(|&i| !busy.contains(&Src::Hidden(i)))
        .expect("three buffers, at most two in use")
}

/// Copies a padded sequence buffer into a dense `[B, len, C]` trace tensor.
fn record_seq(trace: &mut Trace, name: &str, buf: &[f32], layout: SeqLayout) {
    let mut out = Vec::with_capacity(layout.batch * layout.len * layout.channels);
    for b in 0..layout.batch {
        for t in 0..layout.len {
            out.extend_from_slice(&buf[layout.row(b, t)]);
        }
    }
    trace.tensors.push((
        name.to_string(),
        vec![layout.batch, layout.len, layout.channels],
        out,
    ));
}
