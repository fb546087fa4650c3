//! AtteNet: traffic-light state from one camera image (`docs/contract.md#attenet`).
//!
//! A pre-activation ResNet-50 with ELU and squeeze-excitation, run in NHWC.
//! Batch norms that follow a conv (the stem's, bn2, bn3) are folded into
//! that conv at load time; the ones that precede an activation of a sum
//! (bn1, bn_final) become a per-channel affine applied in the same pass that
//! forms the sum. One bottleneck unit is then:
//!
//! ```text
//! a ─► conv1 1x1 (+bn2, ELU) ─► conv2 3x3/s (+bn3, ELU) ─► conv3 1x1 ─► r, Σ_hw r
//! z = sigmoid(fc2(elu(fc1(mean r))))              shortcut = x or conv 1x1/s (a)
//! one pass:  y = shortcut + r·z,   a_next = elu(bn1_next(y))   (or F5 = elu(bn_final(y)))
//! ```

use crate::error::{Error, Result};
use crate::io::weights::{TensorTaker, WeightFile};
use crate::kernels::algorithm::{Conv3x3Algorithm, Conv3x3Args, PackedConv3x3};
use crate::kernels::calibrate::{Conv3x3Call, LayerChoice, Selection};
use crate::kernels::conv1d::{Conv1dArgs, PackedConv1d, SeqLayout, conv1d};
use crate::kernels::conv2d::{Conv2dArgs, Conv2dShape, ImageLayout, PackedConv2d, conv2d};
use crate::kernels::isa::Isa;
use crate::kernels::pool::{
    SeResidualArgs, affine_activation, global_avg_pool, max_pool_3x3_s2, max_pool_out, se_residual,
};
use crate::kernels::tile::Activation;
use crate::kernels::vmath;
use crate::kernels::{AlignedBuffer, ThreadPool};
use crate::nets::config::{AttenetConfig, NetworkConfig, NetworkKind};
use crate::nets::ia_tcnn::Trace;
use crate::nets::layers::{build_from_file, take_linear};

/// Inference-mode batch norm as `x * scale + shift`.
#[derive(Clone, Debug)]
struct Affine {
    scale: Vec<f32>,
    shift: Vec<f32>,
}

impl Affine {
    /// Reads `{prefix}.weight|bias|running_mean|running_var` (`[c]` each).
    fn take(take: &mut TensorTaker<'_>, prefix: &str, c: usize, eps: f32) -> Option<Affine> {
        let w = take.get(&format!("{prefix}.weight"), &[c]);
        let b = take.get(&format!("{prefix}.bias"), &[c]);
        let m = take.get(&format!("{prefix}.running_mean"), &[c]);
        let v = take.get(&format!("{prefix}.running_var"), &[c]);
        let (w, b, m, v) = (w?, b?, m?, v?);
        if let Some(i) = v.iter().position(|&x| x < 0.0) {
            take.problem(format!("{prefix}.running_var[{i}] is negative"));
            return None;
        }
        let mut scale = Vec::with_capacity(c);
        let mut shift = Vec::with_capacity(c);
        for i in 0..c {
            let s = f64::from(w[i]) / (f64::from(v[i]) + f64::from(eps)).sqrt();
            scale.push(s as f32);
            shift.push((f64::from(b[i]) - f64::from(m[i]) * s) as f32);
        }
        Some(Affine { scale, shift })
    }
}

/// Reads conv `{name}.weight [c_out, c_in, kh, kw]`, folds the batch norm
/// that follows it (if any) and packs it.
fn take_conv(
    take: &mut TensorTaker<'_>,
    isa: Isa,
    name: &str,
    shape: Conv2dShape,
    bn: Option<&Affine>,
) -> Option<PackedConv2d> {
    take_conv_with(take, isa, name, shape, bn, PackedConv2d::pack)
}

/// [`take_conv`] with the packing function `pack` (for the 3x3 convs, their
/// [`Conv3x3Algorithm`]'s).
fn take_conv_with<P>(
    take: &mut TensorTaker<'_>,
    isa: Isa,
    name: &str,
    shape: Conv2dShape,
    bn: Option<&Affine>,
    pack: impl Fn(Isa, Conv2dShape, &[f32], Option<&[f32]>) -> Result<P>,
) -> Option<P> {
    let w = take.get(
        &format!("{name}.weight"),
        &[shape.c_out, shape.c_in, shape.kh, shape.kw],
    )?;
    let per_out = shape.c_in * shape.kh * shape.kw;
    let packed = match bn {
        Some(bn) => {
            let mut folded = w.to_vec();
            for (o, row) in folded.chunks_mut(per_out).enumerate() {
                row.iter_mut().for_each(|x| *x *= bn.scale[o]);
            }
            pack(isa, shape, &folded, Some(&bn.shift))
        }
        None => pack(isa, shape, w, None),
    };
    match packed {
        Ok(p) => Some(p),
        Err(e) => {
            take.problem(format!("{name}: {e}"));
            None
        }
    }
}

/// One bottleneck unit, weights packed.
#[derive(Debug)]
struct Unit {
    name: String,
    /// Input and output image sizes.
    in_hw: (usize, usize),
    out_hw: (usize, usize),
    c_in: usize,
    planes: usize,
    conv1: PackedConv2d,
    /// The 3x3 conv, packed for the algorithm chosen at load
    /// ([`Conv3x3Algorithm::choose`]'s rule, or timed: [`Selection`]).
    conv2: PackedConv3x3,
    /// How `conv2`'s algorithm was chosen.
    conv2_choice: LayerChoice<Conv3x3Algorithm>,
    conv3: PackedConv2d,
    se_fc1: PackedConv1d,
    se_fc2: PackedConv1d,
    /// Projection shortcut; `None` means the identity (x itself).
    shortcut: Option<PackedConv2d>,
    /// This unit's `bn1`, applied by whoever produces its input.
    bn1: Affine,
}

impl Unit {
    fn c_out(&self) -> usize {
        4 * self.planes
    }
}

/// A loaded AtteNet, weights folded and packed for one kernel path.
#[derive(Debug)]
pub struct Attenet {
    config: AttenetConfig,
    isa: Isa,
    stem: PackedConv2d,
    units: Vec<Unit>,
    bn_final: Affine,
    fc: PackedConv1d,
    /// Sizes along the way: stem output and F5.
    stem_hw: (usize, usize),
    f5_hw: (usize, usize),
}

/// What AtteNet returns for a batch.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LightState {
    /// Batch size B.
    pub batch: usize,
    /// Class names, in logit order.
    pub classes: Vec<String>,
    /// `[B, C]` raw scores.
    pub logits: Vec<f32>,
    /// `[B, C]` softmax of the logits.
    pub probs: Vec<f32>,
    /// `[B, h, w, c]` the F5 map (`elu(bn_final(y))`) the fusion reads.
    pub features: Vec<f32>,
    /// `(h, w, c)` of `features`.
    pub features_shape: (usize, usize, usize),
}

impl LightState {
    /// Index of the most probable class of image `b`.
    pub fn best(&self, b: usize) -> usize {
        let c = self.classes.len();
        let row = &self.probs[b * c..(b + 1) * c];
        (0..c).fold(0, |best, i| if row[i] > row[best] { i } else { best })
    }
}

/// Buffers for one batch size, allocated once.
#[derive(Debug)]
pub struct AttenetWorkspace {
    batch: usize,
    image: (AlignedBuffer, ImageLayout),
    stem: AlignedBuffer,
    /// The max-pool output: the first unit's x.
    pooled_stem: AlignedBuffer,
    /// Ping-pong unit inputs x and pre-activations a.
    x: [AlignedBuffer; 2],
    a: [AlignedBuffer; 2],
    /// conv1 outputs, one per distinct layout, with a zero border for the 3x3.
    t1: Vec<(ImageLayout, AlignedBuffer)>,
    t2: AlignedBuffer,
    /// Scratch of the Winograd 3x3 convs.
    winograd: AlignedBuffer,
    r: AlignedBuffer,
    shortcut: AlignedBuffer,
    row_sums: Vec<f32>,
    means: Vec<f32>,
    se_hidden: Vec<f32>,
    z: Vec<f32>,
    pooled: Vec<f32>,
    out: LightState,
}

impl AttenetWorkspace {
    /// The batch size this workspace serves.
    pub fn batch(&self) -> usize {
        self.batch
    }

    /// The result of the last forward.
    pub fn last(&self) -> &LightState {
        &self.out
    }

    /// `[B, c]` the global average of F5 from the last forward (the
    /// classifier's input; ARCP's "avg" fusion reuses it).
    pub fn pooled_features(&self) -> &[f32] {
        &self.pooled
    }
}

impl Attenet {
    /// Loads an AtteNet weight file and packs it for `isa`.
    pub fn load(path: impl AsRef<std::path::Path>, isa: Isa) -> Result<Attenet> {
        Attenet::from_weights(&WeightFile::open(path.as_ref())?, isa)
    }

    /// Builds the network from an opened weight file; every problem with
    /// the config and the tensors is reported together.
    pub fn from_weights(file: &WeightFile, isa: Isa) -> Result<Attenet> {
        Attenet::from_weights_with(file, isa, Selection::Rule)
    }

    /// [`Attenet::from_weights`] with each 3x3 conv's algorithm chosen by
    /// `selection` (timed on this CPU with [`Selection::Measure`]).
    pub fn from_weights_with(
        file: &WeightFile,
        isa: Isa,
        selection: Selection<'_>,
    ) -> Result<Attenet> {
        let pick = |c| match c {
            NetworkConfig::Attenet(c) => Some(c),
            _ => None,
        };
        build_from_file(
            file,
            isa,
            selection,
            NetworkKind::Attenet,
            pick,
            Attenet::build,
        )
    }

    /// Builds the network for `config` from the tensors `take` hands out
    /// (in its current scope), recording every problem there; `None` if any
    /// layer could not be built.
    pub(crate) fn build(
        config: AttenetConfig,
        isa: Isa,
        selection: Selection<'_>,
        take: &mut TensorTaker<'_>,
    ) -> Option<Attenet> {
        let eps = config.bn_eps;
        let stem_c = config.stem_channels();
        let stem_shape = Conv2dShape::square(3, stem_c, 7, 2, 3);
        let Some(stem_hw) = stem_shape.out_size(config.size, config.size) else {
            take.problem(format!(
                "image size {} is too small for the stem",
                config.size
            ));
            return None;
        };
        let stem_bn = Affine::take(take, "stem.bn", stem_c, eps);
        let stem = take_conv(take, isa, "stem.conv", stem_shape, stem_bn.as_ref());

        let mut units = Vec::new();
        let mut hw = max_pool_out(stem_hw.0, stem_hw.1);
        let mut c_in = stem_c;
        for (s, &count) in config.units.iter().enumerate() {
            let planes = config.planes(s);
            let c_out = 4 * planes;
            for u in 0..count {
                let stride = if u == 0 && s > 0 { 2 } else { 1 };
                let name = format!("stages.{s}.{u}");
                let conv2_shape = Conv2dShape::square(planes, planes, 3, stride, 1);
                let out_hw = conv2_shape.out_size(hw.0, hw.1).unwrap_or((0, 0));
                if out_hw.0 == 0 || out_hw.1 == 0 {
                    take.problem(format!("{name}: image size {} too small", config.size));
                }
                let bn1 = Affine::take(take, &format!("{name}.bn1"), c_in, eps);
                let bn2 = Affine::take(take, &format!("{name}.bn2"), planes, eps);
                let bn3 = Affine::take(take, &format!("{name}.bn3"), planes, eps);
                let conv1 = take_conv(
                    take,
                    isa,
                    &format!("{name}.conv1"),
                    Conv2dShape::square(c_in, planes, 1, 1, 0),
                    bn2.as_ref(),
                );
                let conv2_name = format!("{name}.conv2");
                let call = Conv3x3Call {
                    shape: conv2_shape,
                    hw,
                };
                let conv2_choice = match call.choose(isa, selection) {
                    Ok(choice) => Some(choice),
                    Err(e) => {
                        take.problem(format!("{conv2_name}: {e}"));
                        None
                    }
                };
                let conv2 = conv2_choice.as_ref().and_then(|choice| {
                    take_conv_with(
                        take,
                        isa,
                        &conv2_name,
                        conv2_shape,
                        bn3.as_ref(),
                        |isa, shape, w, b| choice.chosen.pack(isa, shape, w, b),
                    )
                });
                let conv3 = take_conv(
                    take,
                    isa,
                    &format!("{name}.conv3"),
                    Conv2dShape::square(planes, c_out, 1, 1, 0),
                    None,
                );
                let hidden = config.se_hidden(c_out);
                let se_fc1 = take_linear(take, isa, &format!("{name}.se.fc1"), c_out, hidden, true);
                let se_fc2 = take_linear(take, isa, &format!("{name}.se.fc2"), hidden, c_out, true);
                let projection = c_in != c_out || stride != 1;
                let shortcut = if projection {
                    take_conv(
                        take,
                        isa,
                        &format!("{name}.shortcut"),
                        Conv2dShape::square(c_in, c_out, 1, stride, 0),
                        None,
                    )
                    .map(Some)
                } else {
                    Some(None)
                };
                if let (
                    Some(bn1),
                    Some(conv1),
                    Some(conv2),
                    Some(conv3),
                    Some(se_fc1),
                    Some(se_fc2),
                    Some(shortcut),
                    Some(conv2_choice),
                ) = (
                    bn1,
                    conv1,
                    conv2,
                    conv3,
                    se_fc1,
                    se_fc2,
                    shortcut,
                    conv2_choice,
                ) {
                    units.push(Unit {
                        name,
                        in_hw: hw,
                        out_hw,
                        c_in,
                        planes,
                        conv1,
                        conv2,
                        conv2_choice,
                        conv3,
                        se_fc1,
                        se_fc2,
                        shortcut,
                        bn1,
                    });
                }
                hw = out_hw;
                c_in = c_out;
            }
        }
        let bn_final = Affine::take(take, "bn_final", c_in, eps);
        let fc = take_linear(take, isa, "fc", c_in, config.classes.len(), false);
        let expected: usize = config.units.iter().sum();
        if units.len() != expected {
            return None;
        }
        Some(Attenet {
            stem: stem?,
            bn_final: bn_final?,
            fc: fc?,
            units,
            config,
            isa,
            stem_hw,
            f5_hw: hw,
        })
    }

    /// The network's config.
    pub fn config(&self) -> &AttenetConfig {
        &self.config
    }

    /// Each bottleneck unit's name and how its 3x3 conv's algorithm was
    /// chosen: the rule's pick and, when measured at load, every
    /// candidate's time.
    pub fn conv3x3_choices(&self) -> Vec<(&str, &LayerChoice<Conv3x3Algorithm>)> {
        self.units
            .iter()
            .map(|u| (u.name.as_str(), &u.conv2_choice))
            .collect()
    }

    /// The kernel path the weights are packed for.
    pub fn isa(&self) -> Isa {
        self.isa
    }

    /// Shape `(h, w, c)` of the F5 map.
    pub fn features_shape(&self) -> (usize, usize, usize) {
        let c = self
            .units
            .last()
            .map_or(self.config.stem_channels(), Unit::c_out);
        (self.f5_hw.0, self.f5_hw.1, c)
    }

    /// Multiply-adds of one forward pass per image.
    pub fn macs_per_image(&self) -> u64 {
        let s = self.config.size;
        let mut macs = self.stem.shape().macs(s, s);
        for u in &self.units {
            let (h, w) = u.in_hw;
            macs += u.conv1.shape().macs(h, w) + u.conv2.shape().macs(h, w);
            let (oh, ow) = u.out_hw;
            macs += u.conv3.shape().macs(oh, ow);
            if let Some(sc) = &u.shortcut {
                macs += sc.shape().macs(h, w);
            }
            let hidden = u.se_fc1.shape().c_out;
            macs += 2 * (hidden * u.c_out()) as u64;
        }
        macs + (self.features_shape().2 * self.config.classes.len()) as u64
    }

    /// A workspace for `batch` images (at least 1).
    pub fn workspace(&self, batch: usize) -> AttenetWorkspace {
        let batch = batch.max(1);
        let size = self.config.size;
        let image = ImageLayout::bordered(batch, size, size, 3, 3);
        let stem_c = self.config.stem_channels();
        let (ph, pw) = max_pool_out(self.stem_hw.0, self.stem_hw.1);
        let dense = |h: usize, w: usize, c: usize| batch * h * w * c;
        let mut xa = dense(ph, pw, stem_c);
        let (mut t2, mut r, mut sc, mut sums, mut chans, mut hidden) = (0, 0, 0, 0, 0, 0);
        let mut wino = 0;
        // Winograd scratch slots: one per hardware thread (a pool with more
        // threads still runs, its items waiting for a slot).
        let threads = std::thread::available_parallelism().map_or(2, |n| n.get());
        let mut t1: Vec<(ImageLayout, AlignedBuffer)> = Vec::new();
        for u in &self.units {
            let (h, w) = u.in_hw;
            let (oh, ow) = u.out_hw;
            let layout = ImageLayout::bordered(batch, h, w, u.planes, 1);
            if !t1.iter().any(|(l, _)| *l == layout) {
                t1.push((layout, AlignedBuffer::zeros(layout.buffer_len())));
            }
            t2 = t2.max(dense(oh, ow, u.planes));
            wino = wino.max(u.conv2.scratch_len(batch, h, w, threads));
            r = r.max(dense(oh, ow, u.c_out()));
            sc = sc.max(dense(oh, ow, u.c_out()));
            xa = xa.max(dense(oh, ow, u.c_out()));
            sums = sums.max(batch * oh * u.c_out());
            chans = chans.max(batch * u.c_out());
            hidden = hidden.max(batch * u.se_fc1.shape().c_out);
        }
        let (fh, fw, fc) = self.features_shape();
        let classes = self.config.classes.len();
        AttenetWorkspace {
            batch,
            image: (AlignedBuffer::zeros(image.buffer_len()), image),
            stem: AlignedBuffer::zeros(dense(self.stem_hw.0, self.stem_hw.1, stem_c)),
            pooled_stem: AlignedBuffer::zeros(dense(ph, pw, stem_c)),
            x: [AlignedBuffer::zeros(xa), AlignedBuffer::zeros(xa)],
            a: [AlignedBuffer::zeros(xa), AlignedBuffer::zeros(xa)],
            t1,
            t2: AlignedBuffer::zeros(t2),
            winograd: AlignedBuffer::zeros(wino),
            r: AlignedBuffer::zeros(r),
            shortcut: AlignedBuffer::zeros(sc),
            row_sums: vec![0.0; sums],
            means: vec![0.0; chans],
            se_hidden: vec![0.0; hidden],
            z: vec![0.0; chans],
            pooled: vec![0.0; batch * fc],
            out: LightState {
                batch,
                classes: self.config.classes.clone(),
                logits: vec![0.0; batch * classes],
                probs: vec![0.0; batch * classes],
                features: vec![0.0; batch * fh * fw * fc],
                features_shape: (fh, fw, fc),
            },
        }
    }

    /// Classifies `ws.batch()` images, `image [B, size, size, 3]` NHWC,
    /// already normalised (see [`crate::io::image`]). Allocates nothing.
    pub fn forward<'w>(
        &self,
        pool: &ThreadPool,
        image: &[f32],
        ws: &'w mut AttenetWorkspace,
    ) -> Result<&'w LightState> {
        self.run(pool, image, ws, None)?;
        Ok(&ws.out)
    }

    /// [`forward`](Self::forward), also recording the stem and every unit's
    /// output for layer-by-layer comparison.
    pub fn forward_traced<'w>(
        &self,
        pool: &ThreadPool,
        image: &[f32],
        ws: &'w mut AttenetWorkspace,
        trace: &mut Trace,
    ) -> Result<&'w LightState> {
        self.run(pool, image, ws, Some(trace))?;
        Ok(&ws.out)
    }

    fn run(
        &self,
        pool: &ThreadPool,
        image: &[f32],
        ws: &mut AttenetWorkspace,
        mut trace: Option<&mut Trace>,
    ) -> Result<()> {
        let isa = self.isa;
        let batch = ws.batch;
        let size = self.config.size;
        let want = batch * size * size * 3;
        if image.len() != want {
            return Err(Error::invalid(
                "attenet input",
                format!(
                    "image has {} values, expected [B={batch}, {size}, {size}, 3] = {want}",
                    image.len()
                ),
            ));
        }
        if let Some(i) = image.iter().position(|v| !v.is_finite()) {
            return Err(Error::invalid(
                "attenet input",
                format!("image holds a non-finite value at index {i}"),
            ));
        }
        // Into the bordered buffer the 7x7 stem reads.
        let (img, il) = (&mut ws.image.0, ws.image.1);
        for b in 0..batch {
            for y in 0..size {
                let src = &image[((b * size + y) * size) * 3..((b * size + y + 1) * size) * 3];
                let at = il.index(b, y, 0, 0);
                img[at..at + size * 3].copy_from_slice(src);
            }
        }
        let stem_c = self.config.stem_channels();
        let stem_l = ImageLayout::dense(batch, self.stem_hw.0, self.stem_hw.1, stem_c);
        conv2d(
            pool,
            &self.stem,
            Conv2dArgs {
                input: img,
                in_layout: il,
                output: &mut ws.stem,
                out_layout: stem_l,
                activation: Activation::Elu,
                row_sums: None,
            },
        )?;
        let (ph, pw) = max_pool_out(self.stem_hw.0, self.stem_hw.1);
        let pooled_l = ImageLayout::dense(batch, ph, pw, stem_c);
        max_pool_3x3_s2(pool, isa, &ws.stem, stem_l, &mut ws.pooled_stem, pooled_l)?;
        if let Some(t) = trace.as_deref_mut() {
            record(t, "trace.stem", &ws.pooled_stem, pooled_l);
        }
        let first = self
            .units
            .first()
            .ok_or_else(|| Error::invalid("attenet", "the network has no units"))?;
        affine_activation(
            pool,
            isa,
            &ws.pooled_stem,
            pooled_l,
            &first.bn1.scale,
            &first.bn1.shift,
            Activation::Elu,
            &mut ws.a[0],
            pooled_l,
        )?;

        // x of the first unit is never read: its shortcut is a projection
        // (64w channels in, 256w out).
        let mut cur = 0usize;
        for (i, unit) in self.units.iter().enumerate() {
            let next = self.units.get(i + 1);
            self.run_unit(pool, unit, next, cur, ws, trace.as_deref_mut())?;
            cur ^= 1;
        }

        // `a[cur]` now holds F5.
        let (fh, fw, fc) = self.features_shape();
        let f5_l = ImageLayout::dense(batch, fh, fw, fc);
        let f5 = &ws.a[cur][..f5_l.buffer_len()];
        ws.out.features.copy_from_slice(f5);
        global_avg_pool(pool, isa, f5, f5_l, &mut ws.pooled)?;
        let classes = self.config.classes.len();
        conv1d(
            pool,
            &self.fc,
            Conv1dArgs {
                input: &ws.pooled,
                in_layout: SeqLayout::dense(batch, 1, fc),
                in_valid: 1,
                output: &mut ws.out.logits,
                out_layout: SeqLayout::dense(batch, 1, classes),
                out_start: 0,
                residual: None,
                activation: Activation::None,
            },
        )?;
        ws.out.probs.copy_from_slice(&ws.out.logits);
        vmath::softmax_rows(isa, &mut ws.out.probs, classes)?;
        if let Some(t) = trace {
            record(t, "trace.f5", &ws.out.features, f5_l);
            t.tensors
                .push(("trace.pool".into(), vec![batch, fc], ws.pooled.clone()));
        }
        Ok(())
    }

    /// One bottleneck unit: reads `x[cur]` (identity shortcut) and `a[cur]`,
    /// writes `x[cur ^ 1]` (when read later) and `a[cur ^ 1]`.
    fn run_unit(
        &self,
        pool: &ThreadPool,
        u: &Unit,
        next: Option<&Unit>,
        cur: usize,
        ws: &mut AttenetWorkspace,
        trace: Option<&mut Trace>,
    ) -> Result<()> {
        let isa = self.isa;
        let batch = ws.batch;
        let (h, w) = u.in_hw;
        let (oh, ow) = u.out_hw;
        let c_out = u.c_out();
        let in_l = ImageLayout::dense(batch, h, w, u.c_in);
        let out_l = ImageLayout::dense(batch, oh, ow, c_out);
        let t1_l = ImageLayout::bordered(batch, h, w, u.planes, 1);
        let t2_l = ImageLayout::dense(batch, oh, ow, u.planes);
        let [a_cur, a_next] = &mut ws.a;
        let [x_cur, x_next] = &mut ws.x;
        let (a_in, a_out, x_in, x_out) = if cur == 0 {
            (&*a_cur, a_next, &*x_cur, x_next)
        } else {
            (&*a_next, a_cur, &*x_next, x_cur)
        };
        let t1 = ws
            .t1
            .iter_mut()
            .find(|(l, _)| *l == t1_l)
            .map(|(_, b)| b)
            .ok_or_else(|| {
                Error::invalid("attenet", "workspace was made by a different network")
            })?;
        conv2d(
            pool,
            &u.conv1,
            Conv2dArgs {
                input: a_in,
                in_layout: in_l,
                output: t1,
                out_layout: t1_l,
                activation: Activation::Elu,
                row_sums: None,
            },
        )?;
        u.conv2.run(
            pool,
            Conv3x3Args {
                input: t1,
                in_layout: t1_l,
                output: &mut ws.t2,
                out_layout: t2_l,
                activation: Activation::Elu,
                scratch: &mut ws.winograd,
            },
        )?;
        conv2d(
            pool,
            &u.conv3,
            Conv2dArgs {
                input: &ws.t2,
                in_layout: t2_l,
                output: &mut ws.r,
                out_layout: out_l,
                activation: Activation::None,
                row_sums: Some(&mut ws.row_sums),
            },
        )?;
        let shortcut: &[f32] = match &u.shortcut {
            Some(proj) => {
                conv2d(
                    pool,
                    proj,
                    Conv2dArgs {
                        input: a_in,
                        in_layout: in_l,
                        output: &mut ws.shortcut,
                        out_layout: out_l,
                        activation: Activation::None,
                        row_sums: None,
                    },
                )?;
                &ws.shortcut
            }
            None => x_in,
        };

        // Squeeze: channel means from the row sums; excite: two small FCs.
        let inv = 1.0 / (oh * ow) as f32;
        for b in 0..batch {
            let means = &mut ws.means[b * c_out..(b + 1) * c_out];
            means.fill(0.0);
            for y in 0..oh {
                let row = &ws.row_sums[(b * oh + y) * c_out..(b * oh + y + 1) * c_out];
                means.iter_mut().zip(row).for_each(|(m, s)| *m += s);
            }
            means.iter_mut().for_each(|m| *m *= inv);
        }
        let hidden = u.se_fc1.shape().c_out;
        conv1d(
            pool,
            &u.se_fc1,
            Conv1dArgs {
                input: &ws.means,
                in_layout: SeqLayout::dense(batch, 1, c_out),
                in_valid: 1,
                output: &mut ws.se_hidden,
                out_layout: SeqLayout::dense(batch, 1, hidden),
                out_start: 0,
                residual: None,
                activation: Activation::Elu,
            },
        )?;
        conv1d(
            pool,
            &u.se_fc2,
            Conv1dArgs {
                input: &ws.se_hidden,
                in_layout: SeqLayout::dense(batch, 1, hidden),
                in_valid: 1,
                output: &mut ws.z,
                out_layout: SeqLayout::dense(batch, 1, c_out),
                out_start: 0,
                residual: None,
                activation: Activation::Sigmoid,
            },
        )?;

        // y is read later only as the next unit's identity shortcut (or by
        // the trace).
        let keep_y = trace.is_some() || next.is_some_and(|n| n.shortcut.is_none());
        let bn = next.map_or(&self.bn_final, |n| &n.bn1);
        se_residual(
            pool,
            isa,
            SeResidualArgs {
                r: (&ws.r, out_l),
                shortcut: (shortcut, out_l),
                z: &ws.z,
                scale: &bn.scale,
                shift: &bn.shift,
                activation: Activation::Elu,
                y: keep_y.then_some((&mut x_out[..], out_l)),
                a: (a_out, out_l),
            },
        )?;
        if let Some(t) = trace {
            record(t, &format!("trace.{}", u.name), x_out, out_l);
        }
        Ok(())
    }
}

/// Copies a dense NHWC image batch into a trace tensor.
fn record(trace: &mut Trace, name: &str, buf: &[f32], l: ImageLayout) {
    trace.tensors.push((
        name.to_string(),
        vec![l.batch, l.h, l.w, l.c],
        buf[..l.buffer_len()].to_vec(),
    ));
}
