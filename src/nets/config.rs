//! Network configs read from the weight file's `__metadata__["config"]`
//! JSON object (`docs/contract.md#config`), with defaults, enums and checks that name
//! every bad field.

use serde_json::{Map, Value};

use crate::error::Problems;
use crate::io::image::{Fit, Preprocess};
use crate::io::tensor_file::json_kind;
use crate::scene::Profile;

/// The only config format this build reads.
pub const FORMAT_VERSION: u64 = 1;

/// Upper bound on every size field (`n_max`, `t_obs`, `kernel`, ...), so
/// that every shape derived from a config fits in `usize` with room to spare.
pub const MAX_SIZE: usize = 65_536;

/// Networks this build can load.
const SUPPORTED_NETWORKS: [&str; 5] = ["ia_tcnn", "attenet", "arcp", "ncp", "forest"];
/// Networks of the format that later builds load.
const PLANNED_NETWORKS: [&str; 0] = [];

/// IA-TCNN architecture variant.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Variant {
    /// Three causal blocks of dilated convolutions (dilation 1, 2, 3, ...).
    IaTcnn,
    /// As IA-TCNN with one conv per block and every dilation 1.
    IaLinConv,
    /// The middle block is a residual block of two convs; ReLU for tanh.
    IaDResTcnn,
}

impl Variant {
    /// Every variant, in the order of the config names.
    pub const ALL: [Variant; 3] = [Variant::IaTcnn, Variant::IaLinConv, Variant::IaDResTcnn];

    /// The config name: `"ia_tcnn"`, `"ia_linconv"` or `"ia_drestcnn"`.
    pub fn name(self) -> &'static str {
        match self {
            Variant::IaTcnn => "ia_tcnn",
            Variant::IaLinConv => "ia_linconv",
            Variant::IaDResTcnn => "ia_drestcnn",
        }
    }

    /// The variant of a config name.
    pub fn from_name(name: &str) -> Option<Variant> {
        Self::ALL.into_iter().find(|v| v.name() == name)
    }
}

/// Origin subtracted from positions before scaling.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Origin {
    /// Zero: positions are already in the robot's frame.
    Robot,
    /// Mean of the last observed positions of all valid agents.
    Centroid,
}

impl Origin {
    /// Every origin, in the order of the config names.
    pub const ALL: [Origin; 2] = [Origin::Robot, Origin::Centroid];

    /// The config name: `"robot"` or `"centroid"`.
    pub fn name(self) -> &'static str {
        match self {
            Origin::Robot => "robot",
            Origin::Centroid => "centroid",
        }
    }

    /// The origin of a config name.
    pub fn from_name(name: &str) -> Option<Origin> {
        Self::ALL.into_iter().find(|o| o.name() == name)
    }
}

/// What the residual mean offsets are added to: an extension of the
/// contract's `residual`, config field `residual_base`
/// (`docs/contract.md#residual-base`).
///
/// With the contract's zero prediction frames and one head shared by every step, the
/// network alone cannot output "k steps at the last velocity" (its linear
/// part is one shift-invariant filter), so on ETH/UCY it trained no better
/// than standing still. Adding the offsets to a constant-velocity
/// extrapolation makes a zero head predict constant velocity, and the network
/// learns the corrections.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ResidualBase {
    /// The slot's last observed position at every predicted step (the contract's
    /// residual).
    LastPosition,
    /// The last observed position moved on at the slot's last observed
    /// velocity, `(p_last - p_prev) / (t_last - t_prev)` per frame from its
    /// last two valid frames (zero velocity with only one).
    ConstantVelocity,
}

impl ResidualBase {
    /// Every residual base, in the order of the config names.
    pub const ALL: [ResidualBase; 2] = [ResidualBase::LastPosition, ResidualBase::ConstantVelocity];

    /// The config name: `"last_position"` or `"constant_velocity"`.
    pub fn name(self) -> &'static str {
        match self {
            ResidualBase::LastPosition => "last_position",
            ResidualBase::ConstantVelocity => "constant_velocity",
        }
    }
}

/// Whose frame the network sees the agents in: an extension of the
/// contract, config field `frame` (`docs/contract.md#agent-frame`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Frame {
    /// One sequence per window, every slot in the caller's frame about the
    /// window's origin (the contract's network).
    Scene,
    /// One sequence per agent with at least one valid frame, in that agent's
    /// own frame (origin at its last position, x along its heading), holding
    /// it and its nearest neighbours; one head for one agent, shared by all.
    Agent,
}

impl Frame {
    /// Every frame, in the order of the config names.
    pub const ALL: [Frame; 2] = [Frame::Scene, Frame::Agent];

    /// The config name: `"scene"` or `"agent"`.
    pub fn name(self) -> &'static str {
        match self {
            Frame::Scene => "scene",
            Frame::Agent => "agent",
        }
    }
}

/// The default `neighbours` (`docs/contract.md#agent-frame`): agents besides the ego in an agent-frame input.
pub const DEFAULT_NEIGHBOURS: usize = 7;

/// The default `heading_min_step` (`docs/contract.md#agent-frame`), metres: a shorter last displacement
/// gives heading 0.
pub const DEFAULT_HEADING_MIN_STEP: f32 = 0.01;

/// The default `sigma_floor` (`docs/contract.md#uncertainty-floor`): no floor.
pub const DEFAULT_SIGMA_FLOOR: f32 = 0.0;

/// The config of an IA-TCNN (any variant).
#[derive(Clone, Debug, PartialEq)]
pub struct IaTcnnConfig {
    /// Architecture variant (default `ia_tcnn`).
    pub variant: Variant,
    /// Feature profile (required).
    pub profile: Profile,
    /// Agent slots, N_max (required).
    pub n_max: usize,
    /// Observed frames, T_obs (required).
    pub t_obs: usize,
    /// Predicted frames, T_pred (required).
    pub t_pred: usize,
    /// Conv kernel size (default 30).
    pub kernel: usize,
    /// Filters of every conv (default 128).
    pub filters: usize,
    /// Convs per block, n (default 1; must be 1 for IA-LinConv).
    pub convs_per_block: usize,
    /// Whether each slot's mask is an extra input channel (default true).
    pub mask_channel: bool,
    /// Whether predicted means are offsets from the last observed
    /// position (default true).
    pub residual: bool,
    /// What the residual offsets are added to (default `last_position`,
    /// the contract's residual); only written to JSON when it is not the default.
    pub residual_base: ResidualBase,
    /// Normalisation origin (default `robot`).
    pub origin: Origin,
    /// Scene or agent frame (default `scene`, the contract's network); only
    /// written to JSON when it is not the default.
    pub frame: Frame,
    /// Agent frame: neighbours K beside the ego in each input (default 7;
    /// may be 0); only written to JSON when it is not the default.
    pub neighbours: usize,
    /// Agent frame, `xy`: the shortest last displacement (metres, in the
    /// caller's frame) that sets the heading, else heading 0 (default
    /// 0.01); only written to JSON when it is not the default.
    pub heading_min_step: f32,
    /// Uncertainty floor, metres per predicted step: step k's output
    /// position covariance gets `(sigma_floor * (k + 1))^2 I` added
    /// (default 0, none); only written to JSON when it is not the default.
    pub sigma_floor: f32,
    /// Seconds between observed frames, the rate the model was trained at
    /// (default `None`: not stated, and nothing checks the spacing); only
    /// written to JSON when set (`docs/contract.md#frame-interval`).
    pub frame_interval: Option<f32>,
    /// Scale applied to x, y and v after subtracting the origin (default 1).
    pub input_scale: f32,
    /// Free text on the training data (default empty).
    pub trained_on: String,
}

/// Fields an IA-TCNN config may hold.
const IA_TCNN_FIELDS: [&str; 21] = [
    "format_version",
    "network",
    "variant",
    "profile",
    "n_max",
    "t_obs",
    "t_pred",
    "kernel",
    "filters",
    "convs_per_block",
    "mask_channel",
    "residual",
    "residual_base",
    "origin",
    "frame",
    "neighbours",
    "heading_min_step",
    "sigma_floor",
    "frame_interval",
    "input_scale",
    "trained_on",
];

impl IaTcnnConfig {
    /// Reads an IA-TCNN config, recording every problem in `problems`
    /// (each naming its field); `None` if there was any.
    pub fn from_json(obj: &Map<String, Value>, problems: &mut Problems) -> Option<IaTcnnConfig> {
        let mut f = Fields {
            obj,
            problems,
            failed: false,
        };
        f.format_version();
        f.network("ia_tcnn");
        f.unknown(&IA_TCNN_FIELDS);
        let variant = f.choice(
            "variant",
            Some(Variant::IaTcnn),
            &Variant::ALL,
            Variant::name,
        );
        let profile = f.choice("profile", None, &Profile::ALL, Profile::name);
        let n_max = f.size("n_max", None);
        let t_obs = f.size("t_obs", None);
        let t_pred = f.size("t_pred", None);
        let kernel = f.size("kernel", Some(30));
        let filters = f.size("filters", Some(128));
        let convs_per_block = f.size("convs_per_block", Some(1));
        let mask_channel = f.boolean("mask_channel", true);
        let residual = f.boolean("residual", true);
        let residual_base = f.choice(
            "residual_base",
            Some(ResidualBase::LastPosition),
            &ResidualBase::ALL,
            ResidualBase::name,
        );
        let origin = f.choice("origin", Some(Origin::Robot), &Origin::ALL, Origin::name);
        let frame = f.choice("frame", Some(Frame::Scene), &Frame::ALL, Frame::name);
        let neighbours = f.count("neighbours", DEFAULT_NEIGHBOURS);
        let heading_min_step = f.non_negative_f32("heading_min_step", DEFAULT_HEADING_MIN_STEP);
        let sigma_floor = f.non_negative_f32("sigma_floor", DEFAULT_SIGMA_FLOOR);
        // Absent means "not stated", not a default rate.
        let frame_interval = if obj.contains_key("frame_interval") {
            f.positive_f32("frame_interval", 1.0).map(Some)
        } else {
            Some(None)
        };
        let input_scale = f.positive_f32("input_scale", 1.0);
        let trained_on = f.string("trained_on", "");
        // Sizes are >= 1 here, so `2..` is every count other than one.
        if let (Some(Variant::IaLinConv), Some(n @ 2..)) = (variant, convs_per_block) {
            f.fail(format!(
                "config field convs_per_block: ia_linconv has exactly one conv per block, got {n}"
            ));
        }
        if f.failed {
            return None;
        }
        Some(IaTcnnConfig {
            variant: variant?,
            profile: profile?,
            n_max: n_max?,
            t_obs: t_obs?,
            t_pred: t_pred?,
            kernel: kernel?,
            filters: filters?,
            convs_per_block: convs_per_block?,
            mask_channel: mask_channel?,
            residual: residual?,
            residual_base: residual_base?,
            origin: origin?,
            frame: frame?,
            neighbours: neighbours?,
            heading_min_step: heading_min_step?,
            sigma_floor: sigma_floor?,
            frame_interval: frame_interval?,
            input_scale: input_scale?,
            trained_on: trained_on?,
        })
    }

    /// The config as JSON, every field of `docs/contract.md#config` explicit, including
    /// `"format_version": 1` and `"network": "ia_tcnn"`; the extensions
    /// `residual_base`, `frame`, `neighbours`, `heading_min_step`,
    /// `sigma_floor` and `frame_interval` only when they are not the default (so older files stay
    /// byte-identical).
    pub fn to_json(&self) -> Map<String, Value> {
        let mut m = Map::new();
        m.insert("format_version".into(), FORMAT_VERSION.into());
        m.insert("network".into(), "ia_tcnn".into());
        m.insert("variant".into(), self.variant.name().into());
        m.insert("profile".into(), self.profile.name().into());
        m.insert("n_max".into(), self.n_max.into());
        m.insert("t_obs".into(), self.t_obs.into());
        m.insert("t_pred".into(), self.t_pred.into());
        m.insert("kernel".into(), self.kernel.into());
        m.insert("filters".into(), self.filters.into());
        m.insert("convs_per_block".into(), self.convs_per_block.into());
        m.insert("mask_channel".into(), self.mask_channel.into());
        m.insert("residual".into(), self.residual.into());
        if self.residual_base != ResidualBase::LastPosition {
            m.insert("residual_base".into(), self.residual_base.name().into());
        }
        m.insert("origin".into(), self.origin.name().into());
        if self.frame != Frame::Scene {
            m.insert("frame".into(), self.frame.name().into());
        }
        if self.neighbours != DEFAULT_NEIGHBOURS {
            m.insert("neighbours".into(), self.neighbours.into());
        }
        if self.heading_min_step != DEFAULT_HEADING_MIN_STEP {
            m.insert(
                "heading_min_step".into(),
                f64::from(self.heading_min_step).into(),
            );
        }
        if self.sigma_floor != DEFAULT_SIGMA_FLOOR {
            m.insert("sigma_floor".into(), f64::from(self.sigma_floor).into());
        }
        if let Some(dt) = self.frame_interval {
            m.insert("frame_interval".into(), f64::from(dt).into());
        }
        m.insert("input_scale".into(), f64::from(self.input_scale).into());
        m.insert("trained_on".into(), self.trained_on.clone().into());
        m
    }

    /// Features per agent and frame, F.
    pub fn features(&self) -> usize {
        self.profile.features()
    }

    /// Length of the time axis, `t_obs + t_pred`.
    pub fn seq_len(&self) -> usize {
        self.t_obs + self.t_pred
    }

    /// Agent slots in one input sequence: `n_max` in the scene frame, the
    /// ego and its `neighbours` in the agent frame.
    pub fn input_slots(&self) -> usize {
        match self.frame {
            Frame::Scene => self.n_max,
            Frame::Agent => self.neighbours + 1,
        }
    }

    /// Agents one sequence's head predicts: `n_max` in the scene frame, 1
    /// (the ego) in the agent frame.
    pub fn head_slots(&self) -> usize {
        match self.frame {
            Frame::Scene => self.n_max,
            Frame::Agent => 1,
        }
    }

    /// Outputs of the head per step: `head_slots() * P`.
    pub fn head_outputs(&self) -> usize {
        self.head_slots() * self.profile.head_params()
    }

    /// Sequences the network runs at most for `batch` windows: one per
    /// window in the scene frame, one per slot in the agent frame.
    pub fn max_sequences(&self, batch: usize) -> usize {
        match self.frame {
            Frame::Scene => batch,
            Frame::Agent => batch * self.n_max,
        }
    }

    /// Input channels C0: `input_slots() * (F + 1)` with the mask channel,
    /// else `input_slots() * F`.
    pub fn input_channels(&self) -> usize {
        self.input_slots() * (self.features() + usize::from(self.mask_channel))
    }

    /// Dilation of every conv layer in network order.
    ///
    /// A counter starts at 1 and grows by 1 per conv across the whole
    /// network: IA-TCNN has `3 * n` convs with dilations `1..=3n`;
    /// IA-LinConv has 3 convs of dilation 1; IA-DResTCNN has `n` convs in
    /// block 0, then the middle block's `conv_a` and `conv_b` sharing one
    /// dilation, then `n` convs in block 2 (for n = 1: 1, 2, 2, 3).
    pub fn dilations(&self) -> Vec<usize> {
        let n = self.convs_per_block;
        match self.variant {
            Variant::IaTcnn => (1..=3 * n).collect(),
            Variant::IaLinConv => vec![1; 3 * n],
            Variant::IaDResTcnn => {
                let mut d: Vec<usize> = (1..=n).collect();
                d.extend([n + 1, n + 1]);
                d.extend(n + 2..=2 * n + 1);
                d
            }
        }
    }
}

/// The config of an AtteNet (`docs/contract.md#config`, `#attenet`).
#[derive(Clone, Debug, PartialEq)]
pub struct AttenetConfig {
    /// Width multiplier (default 1.0).
    pub width: f32,
    /// Bottleneck units per stage (default [3, 4, 6, 3]).
    pub units: [usize; 4],
    /// Squeeze-excitation reduction (default 16).
    pub se_reduction: usize,
    /// Shorter image side after the resize (default 256).
    pub resize: usize,
    /// Centre crop, the network's input size (default 224).
    pub size: usize,
    /// Per-channel normalisation mean, RGB (default ImageNet's).
    pub mean: [f32; 3],
    /// Per-channel normalisation std, RGB (default ImageNet's).
    pub std: [f32; 3],
    /// Batch-norm epsilon (default 1e-5).
    pub bn_eps: f32,
    /// How an image becomes the `size` x `size` input (extension field
    /// `fit`, default [`Fit::Crop`]; `resize` is unused with [`Fit::Pad`]).
    pub fit: Fit,
    /// Class names in logit order (default off, red, green, yellow).
    pub classes: Vec<String>,
    /// Free text on the training data (default empty).
    pub trained_on: String,
}

/// Fields an AtteNet config may hold.
const ATTENET_FIELDS: [&str; 13] = [
    "format_version",
    "network",
    "width",
    "units",
    "se_reduction",
    "resize",
    "size",
    "mean",
    "std",
    "bn_eps",
    "fit",
    "classes",
    "trained_on",
];

impl AttenetConfig {
    /// Reads an AtteNet config, recording every problem in `problems`
    /// (each naming its field); `None` if there was any.
    pub fn from_json(obj: &Map<String, Value>, problems: &mut Problems) -> Option<AttenetConfig> {
        let mut f = Fields {
            obj,
            problems,
            failed: false,
        };
        f.format_version();
        f.network("attenet");
        f.unknown(&ATTENET_FIELDS);
        let width = f.positive_f32("width", 1.0);
        let units = f.sizes::<4>("units", [3, 4, 6, 3]);
        let se_reduction = f.size("se_reduction", Some(16));
        let resize = f.size("resize", Some(256));
        let size = f.size("size", Some(224));
        let mean = f.finite_f32s::<3>("mean", [0.485, 0.456, 0.406], false);
        let std = f.finite_f32s::<3>("std", [0.229, 0.224, 0.225], true);
        let bn_eps = f.positive_f32("bn_eps", 1e-5);
        let fit = f.choice("fit", Some(Fit::Crop), &Fit::ALL, Fit::name);
        let classes = f.classes("classes", &["off", "red", "green", "yellow"]);
        let trained_on = f.string("trained_on", "");
        // With "pad" the resize is unused, so it need not hold the crop.
        if let (Some(r), Some(s), Some(Fit::Crop)) = (resize, size, fit)
            && r < s
        {
            f.fail(format!(
                "config field resize: {r} is smaller than the crop size {s}"
            ));
        }
        if let Some(w) = width {
            if (64.0 * f64::from(w)).round() < 1.0 {
                f.fail(format!(
                    "config field width: {w} leaves the stem with no channels"
                ));
            } else if 64.0 * 8.0 * 4.0 * f64::from(w) > MAX_SIZE as f64 {
                f.fail(format!("config field width: {w} is over the limit"));
            }
        }
        if f.failed {
            return None;
        }
        Some(AttenetConfig {
            width: width?,
            units: units?,
            se_reduction: se_reduction?,
            resize: resize?,
            size: size?,
            mean: mean?,
            std: std?,
            bn_eps: bn_eps?,
            fit: fit?,
            classes: classes?,
            trained_on: trained_on?,
        })
    }

    /// The config as JSON, every field explicit but the extension `fit`,
    /// written only when it is not the default (so a crop model's file
    /// keeps its bytes).
    pub fn to_json(&self) -> Map<String, Value> {
        let mut m = Map::new();
        m.insert("format_version".into(), Value::from(FORMAT_VERSION));
        m.insert("network".into(), Value::from("attenet"));
        m.insert("width".into(), Value::from(f64::from(self.width)));
        m.insert("units".into(), Value::from(self.units.to_vec()));
        m.insert("se_reduction".into(), Value::from(self.se_reduction));
        m.insert("resize".into(), Value::from(self.resize));
        m.insert("size".into(), Value::from(self.size));
        let floats = |v: &[f32]| Value::from(v.iter().map(|&x| f64::from(x)).collect::<Vec<_>>());
        m.insert("mean".into(), floats(&self.mean));
        m.insert("std".into(), floats(&self.std));
        m.insert("bn_eps".into(), Value::from(f64::from(self.bn_eps)));
        if self.fit != Fit::Crop {
            m.insert("fit".into(), Value::from(self.fit.name()));
        }
        m.insert("classes".into(), Value::from(self.classes.clone()));
        m.insert("trained_on".into(), Value::from(self.trained_on.clone()));
        m
    }

    /// The image preprocessing this model expects.
    pub fn preprocess(&self) -> Preprocess {
        Preprocess {
            resize: self.resize,
            size: self.size,
            mean: self.mean,
            std: self.std,
            fit: self.fit,
        }
    }

    /// Stem channels: `round(64 * width)`, halves rounded away from zero as
    /// the reference trainer does.
    pub fn stem_channels(&self) -> usize {
        round_width(64.0 * f64::from(self.width))
    }

    /// Planes of stage `s` (0-based): `round(64 * 2^s * width)`; units of
    /// the stage output `4 * planes`.
    pub fn planes(&self, stage: usize) -> usize {
        round_width(64.0 * f64::from(1u32 << stage) * f64::from(self.width))
    }

    /// Hidden width of a squeeze-excitation block on `channels`.
    pub fn se_hidden(&self, channels: usize) -> usize {
        (channels / self.se_reduction).max(1)
    }
}

fn round_width(x: f64) -> usize {
    x.round().max(1.0) as usize
}

/// How ARCP reduces the fused map before its classifier.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FusionPool {
    /// Global average over the map: `C_F5 + C_m` values.
    Avg,
    /// The whole map, NHWC order (the paper's choice).
    Flatten,
}

impl FusionPool {
    /// Every pooling mode.
    pub const ALL: [FusionPool; 2] = [FusionPool::Avg, FusionPool::Flatten];

    /// The config's name for it.
    pub fn name(self) -> &'static str {
        match self {
            FusionPool::Avg => "avg",
            FusionPool::Flatten => "flatten",
        }
    }
}

/// Which streams ARCP fuses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Modalities {
    /// AtteNet's F5 map.
    pub image: bool,
    /// IA-TCNN's Gaussians.
    pub motion: bool,
}

/// The config of an ARCP (`docs/contract.md#config`, `#arcp`).
#[derive(Clone, Debug, PartialEq)]
pub struct ArcpConfig {
    /// The motion stream, present exactly when `modalities.motion`.
    pub tcnn: Option<IaTcnnConfig>,
    /// The image stream, present exactly when `modalities.image`.
    pub attenet: Option<AttenetConfig>,
    /// The fused streams (default both).
    pub modalities: Modalities,
    /// Channels C_m of the motion map (default 32).
    pub motion_channels: usize,
    /// Motion map height when there is no image stream (default 7).
    pub motion_h: usize,
    /// Motion map width when there is no image stream (default 7).
    pub motion_w: usize,
    /// Reduction before the classifier (default avg).
    pub fusion_pool: FusionPool,
    /// Cross iff P(cross) >= threshold (default 0.5).
    pub threshold: f32,
    /// Free text on the training data (default empty).
    pub trained_on: String,
}

/// Fields an ARCP config may hold.
const ARCP_FIELDS: [&str; 11] = [
    "format_version",
    "network",
    "tcnn",
    "attenet",
    "modalities",
    "motion_channels",
    "motion_h",
    "motion_w",
    "fusion_pool",
    "threshold",
    "trained_on",
];

impl ArcpConfig {
    /// Reads an ARCP config and its sub-networks' configs, recording every
    /// problem (sub-config problems prefixed with `tcnn:` / `attenet:`).
    pub fn from_json(obj: &Map<String, Value>, problems: &mut Problems) -> Option<ArcpConfig> {
        let mut f = Fields {
            obj,
            problems,
            failed: false,
        };
        f.format_version();
        f.network("arcp");
        f.unknown(&ARCP_FIELDS);
        let modalities = f.modalities("modalities");
        let motion_channels = f.size("motion_channels", Some(32));
        let motion_h = f.size("motion_h", Some(7));
        let motion_w = f.size("motion_w", Some(7));
        let fusion_pool = f.choice(
            "fusion_pool",
            Some(FusionPool::Avg),
            &FusionPool::ALL,
            FusionPool::name,
        );
        let threshold = f.unit_f32("threshold", 0.5);
        let trained_on = f.string("trained_on", "");
        let tcnn = f.sub_config(
            "tcnn",
            modalities.map(|m| m.motion),
            "motion",
            IaTcnnConfig::from_json,
        );
        let attenet = f.sub_config(
            "attenet",
            modalities.map(|m| m.image),
            "image",
            AttenetConfig::from_json,
        );
        if f.failed {
            return None;
        }
        Some(ArcpConfig {
            tcnn: tcnn?,
            attenet: attenet?,
            modalities: modalities?,
            motion_channels: motion_channels?,
            motion_h: motion_h?,
            motion_w: motion_w?,
            fusion_pool: fusion_pool?,
            threshold: threshold?,
            trained_on: trained_on?,
        })
    }

    /// The config as JSON, every field explicit.
    pub fn to_json(&self) -> Map<String, Value> {
        let mut m = Map::new();
        m.insert("format_version".into(), Value::from(FORMAT_VERSION));
        m.insert("network".into(), Value::from("arcp"));
        if let Some(t) = &self.tcnn {
            m.insert("tcnn".into(), Value::Object(t.to_json()));
        }
        if let Some(a) = &self.attenet {
            m.insert("attenet".into(), Value::Object(a.to_json()));
        }
        let mut mods = Vec::new();
        if self.modalities.image {
            mods.push("image");
        }
        if self.modalities.motion {
            mods.push("motion");
        }
        m.insert("modalities".into(), Value::from(mods));
        m.insert("motion_channels".into(), Value::from(self.motion_channels));
        m.insert("motion_h".into(), Value::from(self.motion_h));
        m.insert("motion_w".into(), Value::from(self.motion_w));
        m.insert("fusion_pool".into(), Value::from(self.fusion_pool.name()));
        m.insert("threshold".into(), Value::from(f64::from(self.threshold)));
        m.insert("trained_on".into(), Value::from(self.trained_on.clone()));
        m
    }
}

/// The config of an NCP(TLR+MP) (`docs/contract.md#ncp-and-the-random-forest`):
/// a classifier on AtteNet's light probabilities and IA-TCNN's G.
#[derive(Clone, Debug, PartialEq)]
pub struct NcpConfig {
    /// The motion stream.
    pub tcnn: IaTcnnConfig,
    /// The light stream.
    pub attenet: AttenetConfig,
    /// Width of the hidden layer (default 256).
    pub hidden: usize,
    /// Cross iff P(cross) >= threshold (default 0.5).
    pub threshold: f32,
    /// Free text on the training data (default empty).
    pub trained_on: String,
}

/// Fields an NCP config may hold.
const NCP_FIELDS: [&str; 7] = [
    "format_version",
    "network",
    "tcnn",
    "attenet",
    "hidden",
    "threshold",
    "trained_on",
];

impl NcpConfig {
    /// Reads an NCP config and both sub-network configs, recording every
    /// problem (sub-config problems prefixed with `tcnn:` / `attenet:`).
    pub fn from_json(obj: &Map<String, Value>, problems: &mut Problems) -> Option<NcpConfig> {
        let mut f = Fields {
            obj,
            problems,
            failed: false,
        };
        f.format_version();
        f.network("ncp");
        f.unknown(&NCP_FIELDS);
        let hidden = f.size("hidden", Some(256));
        let threshold = f.unit_f32("threshold", 0.5);
        let trained_on = f.string("trained_on", "");
        let tcnn = f.sub_config("tcnn", Some(true), "", IaTcnnConfig::from_json);
        let attenet = f.sub_config("attenet", Some(true), "", AttenetConfig::from_json);
        if f.failed {
            return None;
        }
        Some(NcpConfig {
            tcnn: tcnn??,
            attenet: attenet??,
            hidden: hidden?,
            threshold: threshold?,
            trained_on: trained_on?,
        })
    }

    /// The config as JSON, every field explicit.
    pub fn to_json(&self) -> Map<String, Value> {
        let mut m = Map::new();
        m.insert("format_version".into(), Value::from(FORMAT_VERSION));
        m.insert("network".into(), Value::from("ncp"));
        m.insert("tcnn".into(), Value::Object(self.tcnn.to_json()));
        m.insert("attenet".into(), Value::Object(self.attenet.to_json()));
        m.insert("hidden".into(), Value::from(self.hidden));
        m.insert("threshold".into(), Value::from(f64::from(self.threshold)));
        m.insert("trained_on".into(), Value::from(self.trained_on.clone()));
        m
    }
}

/// The only forest feature layout this build computes.
pub const FEATURE_VERSION: u64 = 1;

/// Most light classes a feature vector holds (AtteNet's own limit).
pub const MAX_LIGHT_CLASSES: usize = 16;

/// What the forest's feature vector is computed from
/// (`docs/contract.md#forest-features`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FeatureConfig {
    /// Objects described, M (default 8).
    pub objects: usize,
    /// Cap on the corridor entry and exit times, seconds (default 10).
    pub horizon: f32,
    /// Growth of the corridor on every side for those times, metres
    /// (default 1.5).
    pub margin: f32,
    /// The crossing corridor in the robot frame (default
    /// [`Corridor::default`](crate::scene::Corridor)).
    pub corridor: crate::scene::Corridor,
    /// Light probabilities in the vector, L (default 4; 0 for no light).
    pub light_classes: usize,
}

impl Default for FeatureConfig {
    fn default() -> Self {
        FeatureConfig {
            objects: 8,
            horizon: 10.0,
            margin: 1.5,
            corridor: crate::scene::Corridor::default(),
            light_classes: 4,
        }
    }
}

/// Fields of a feature config.
const FEATURE_FIELDS: [&str; 6] = [
    "version",
    "objects",
    "horizon",
    "margin",
    "corridor",
    "light_classes",
];

/// Fields of a corridor.
const CORRIDOR_FIELDS: [&str; 4] = ["x_min", "x_max", "y_min", "y_max"];

impl FeatureConfig {
    /// Reads a feature config, recording every problem.
    pub fn from_json(obj: &Map<String, Value>, problems: &mut Problems) -> Option<FeatureConfig> {
        let mut f = Fields {
            obj,
            problems,
            failed: false,
        };
        match f.value("version", true) {
            None => {}
            Some(Value::Number(n)) if n.as_u64() == Some(FEATURE_VERSION) => {}
            Some(v) => {
                let shown = shown(v);
                f.fail(format!(
                    "config field version: unknown feature version {shown} (this build computes {FEATURE_VERSION})"
                ));
            }
        }
        f.unknown(&FEATURE_FIELDS);
        let d = FeatureConfig::default();
        let objects = f.count("objects", d.objects);
        let horizon = f.positive_f32("horizon", d.horizon);
        let margin = f.non_negative_f32("margin", d.margin);
        let light_classes = f.count("light_classes", d.light_classes);
        if light_classes.is_some_and(|l| l > MAX_LIGHT_CLASSES) {
            f.fail(format!(
                "config field light_classes: at most {MAX_LIGHT_CLASSES}"
            ));
        }
        let corridor = match f.value("corridor", false).cloned() {
            None => Some(d.corridor),
            Some(Value::Object(c)) => {
                let mut inner = Fields {
                    obj: &c,
                    problems: &mut *f.problems,
                    failed: false,
                };
                inner.unknown(&CORRIDOR_FIELDS);
                let mut bound = |key: &str| -> Option<f32> {
                    let v = inner.value(key, true)?;
                    let x = v.as_f64().map(|x| x as f32).filter(|x| x.is_finite());
                    if x.is_none() {
                        let shown = shown(v);
                        inner.fail(format!(
                            "config field corridor.{key}: expected a finite number, got {shown}"
                        ));
                    }
                    x
                };
                let (x_min, x_max) = (bound("x_min"), bound("x_max"));
                let (y_min, y_max) = (bound("y_min"), bound("y_max"));
                let mut corridor = None;
                if let (Some(x_min), Some(x_max), Some(y_min), Some(y_max)) =
                    (x_min, x_max, y_min, y_max)
                {
                    if x_min < x_max && y_min < y_max {
                        corridor = Some(crate::scene::Corridor {
                            x_min,
                            x_max,
                            y_min,
                            y_max,
                        });
                    } else {
                        inner.fail(
                            "config field corridor: needs x_min < x_max and y_min < y_max".into(),
                        );
                    }
                }
                let failed = inner.failed;
                f.failed |= failed;
                corridor
            }
            Some(v) => {
                let kind = json_kind(&v);
                f.fail(format!(
                    "config field corridor: expected an object, got {kind}"
                ));
                None
            }
        };
        if f.failed {
            return None;
        }
        Some(FeatureConfig {
            objects: objects?,
            horizon: horizon?,
            margin: margin?,
            corridor: corridor?,
            light_classes: light_classes?,
        })
    }

    /// The config as JSON, every field explicit.
    pub fn to_json(&self) -> Map<String, Value> {
        let c = &self.corridor;
        let mut corridor = Map::new();
        corridor.insert("x_min".into(), Value::from(f64::from(c.x_min)));
        corridor.insert("x_max".into(), Value::from(f64::from(c.x_max)));
        corridor.insert("y_min".into(), Value::from(f64::from(c.y_min)));
        corridor.insert("y_max".into(), Value::from(f64::from(c.y_max)));
        let mut m = Map::new();
        m.insert("version".into(), Value::from(FEATURE_VERSION));
        m.insert("objects".into(), Value::from(self.objects));
        m.insert("horizon".into(), Value::from(f64::from(self.horizon)));
        m.insert("margin".into(), Value::from(f64::from(self.margin)));
        m.insert("corridor".into(), Value::Object(corridor));
        m.insert("light_classes".into(), Value::from(self.light_classes));
        m
    }
}

/// The config of a random forest over [`FeatureConfig`]'s features.
#[derive(Clone, Debug, PartialEq)]
pub struct ForestConfig {
    /// How the feature vector is computed.
    pub features: FeatureConfig,
    /// Number of trees T.
    pub trees: usize,
    /// Cross iff P(cross) >= threshold (default 0.5).
    pub threshold: f32,
    /// Free text on the training data (default empty).
    pub trained_on: String,
}

/// Fields a forest config may hold.
const FOREST_FIELDS: [&str; 6] = [
    "format_version",
    "network",
    "features",
    "trees",
    "threshold",
    "trained_on",
];

impl ForestConfig {
    /// Reads a forest config, recording every problem (feature-config
    /// problems prefixed with `features:`).
    pub fn from_json(obj: &Map<String, Value>, problems: &mut Problems) -> Option<ForestConfig> {
        let mut f = Fields {
            obj,
            problems,
            failed: false,
        };
        f.format_version();
        f.network("forest");
        f.unknown(&FOREST_FIELDS);
        let trees = f.size("trees", None);
        let threshold = f.unit_f32("threshold", 0.5);
        let trained_on = f.string("trained_on", "");
        let features = f.sub_config("features", Some(true), "", FeatureConfig::from_json);
        if f.failed {
            return None;
        }
        Some(ForestConfig {
            features: features??,
            trees: trees?,
            threshold: threshold?,
            trained_on: trained_on?,
        })
    }

    /// The config as JSON, every field explicit.
    pub fn to_json(&self) -> Map<String, Value> {
        let mut m = Map::new();
        m.insert("format_version".into(), Value::from(FORMAT_VERSION));
        m.insert("network".into(), Value::from("forest"));
        m.insert("features".into(), Value::Object(self.features.to_json()));
        m.insert("trees".into(), Value::from(self.trees));
        m.insert("threshold".into(), Value::from(f64::from(self.threshold)));
        m.insert("trained_on".into(), Value::from(self.trained_on.clone()));
        m
    }
}

/// The config of any network this build loads.
#[derive(Clone, Debug, PartialEq)]
pub enum NetworkConfig {
    /// IA-TCNN, IA-LinConv or IA-DResTCNN.
    IaTcnn(IaTcnnConfig),
    /// AtteNet, the traffic-light classifier.
    Attenet(AttenetConfig),
    /// ARCP, the crossing decision.
    Arcp(ArcpConfig),
    /// NCP(TLR+MP), the classifier baseline on both streams' outputs.
    Ncp(NcpConfig),
    /// The random forest baseline on per-object features.
    Forest(ForestConfig),
}

impl NetworkConfig {
    /// Reads the config of the network named by its `network` field,
    /// recording every problem in `problems`; `None` if there was any.
    pub fn from_json(obj: &Map<String, Value>, problems: &mut Problems) -> Option<NetworkConfig> {
        match obj.get("network") {
            Some(Value::String(s)) if s == "ia_tcnn" => {
                IaTcnnConfig::from_json(obj, problems).map(NetworkConfig::IaTcnn)
            }
            Some(Value::String(s)) if s == "attenet" => {
                AttenetConfig::from_json(obj, problems).map(NetworkConfig::Attenet)
            }
            Some(Value::String(s)) if s == "arcp" => {
                ArcpConfig::from_json(obj, problems).map(NetworkConfig::Arcp)
            }
            Some(Value::String(s)) if s == "ncp" => {
                NcpConfig::from_json(obj, problems).map(NetworkConfig::Ncp)
            }
            Some(Value::String(s)) if s == "forest" => {
                ForestConfig::from_json(obj, problems).map(NetworkConfig::Forest)
            }
            _ => {
                let mut f = Fields {
                    obj,
                    problems,
                    failed: false,
                };
                f.format_version();
                f.network("");
                None
            }
        }
    }

    /// The `network` name of the config.
    pub fn network_name(&self) -> &'static str {
        match self {
            NetworkConfig::IaTcnn(_) => "ia_tcnn",
            NetworkConfig::Attenet(_) => "attenet",
            NetworkConfig::Arcp(_) => "arcp",
            NetworkConfig::Ncp(_) => "ncp",
            NetworkConfig::Forest(_) => "forest",
        }
    }

    /// The config as JSON, every field explicit.
    pub fn to_json(&self) -> Map<String, Value> {
        match self {
            NetworkConfig::IaTcnn(c) => c.to_json(),
            NetworkConfig::Attenet(c) => c.to_json(),
            NetworkConfig::Arcp(c) => c.to_json(),
            NetworkConfig::Ncp(c) => c.to_json(),
            NetworkConfig::Forest(c) => c.to_json(),
        }
    }
}

/// Reads fields of one config object, recording problems.
struct Fields<'a> {
    obj: &'a Map<String, Value>,
    problems: &'a mut Problems,
    failed: bool,
}

impl Fields<'_> {
    fn fail(&mut self, problem: String) {
        self.problems.push(problem);
        self.failed = true;
    }

    /// The value of `key`, or a "missing" problem when it is required
    /// (`required`) and absent.
    fn value(&mut self, key: &str, required: bool) -> Option<&Value> {
        let obj = self.obj;
        let v = obj.get(key);
        if v.is_none() && required {
            self.fail(format!("missing config field {key}"));
        }
        v
    }

    fn format_version(&mut self) {
        let Some(v) = self.value("format_version", true) else {
            return;
        };
        match v {
            Value::Number(n) if n.as_u64() == Some(FORMAT_VERSION) => {}
            Value::Number(n) => {
                let n = n.clone();
                self.fail(format!(
                    "config field format_version: unknown format_version {n} \
                     (this build reads {FORMAT_VERSION})"
                ));
            }
            other => {
                let kind = json_kind(other);
                self.fail(format!(
                    "config field format_version: expected an integer, got {kind}"
                ));
            }
        }
    }

    /// Checks `network`; `expected` is the network the caller reads (empty
    /// when it reads none: then any name is a problem).
    fn network(&mut self, expected: &str) {
        let Some(v) = self.value("network", true) else {
            return;
        };
        let Value::String(name) = v else {
            let kind = json_kind(v);
            self.fail(format!(
                "config field network: expected a string, got {kind}"
            ));
            return;
        };
        if !expected.is_empty() && name == expected {
            return;
        }
        let name = name.clone();
        if PLANNED_NETWORKS.contains(&name.as_str()) {
            self.fail(format!("network {name} is not supported by this build yet"));
        } else if SUPPORTED_NETWORKS.contains(&name.as_str()) {
            self.fail(format!(
                "config field network: expected {expected:?}, got {name:?}"
            ));
        } else {
            let known: Vec<&str> = SUPPORTED_NETWORKS
                .iter()
                .chain(PLANNED_NETWORKS.iter())
                .copied()
                .collect();
            self.fail(format!(
                "config field network: unknown network {name:?} (known: {})",
                known.join(", ")
            ));
        }
    }

    fn unknown(&mut self, known: &[&str]) {
        let obj = self.obj;
        for key in obj.keys() {
            if !known.contains(&key.as_str()) {
                self.fail(format!("unknown config field {key}"));
            }
        }
    }

    /// A size in `1..=MAX_SIZE`; required when `default` is None.
    fn size(&mut self, key: &str, default: Option<usize>) -> Option<usize> {
        self.integer(key, default, 1)
    }

    /// A count in `0..=MAX_SIZE`.
    fn count(&mut self, key: &str, default: usize) -> Option<usize> {
        self.integer(key, Some(default), 0)
    }

    /// An integer in `min..=MAX_SIZE` (`min` 0 or 1); required when
    /// `default` is None.
    fn integer(&mut self, key: &str, default: Option<usize>, min: u64) -> Option<usize> {
        let Some(v) = self.value(key, default.is_none()) else {
            return default;
        };
        match v.as_u64().filter(|&n| n >= min) {
            None => {
                let shown = shown(v);
                let what = if min == 0 {
                    "an integer >= 0"
                } else {
                    "a positive integer"
                };
                self.fail(format!("config field {key}: expected {what}, got {shown}"));
                None
            }
            Some(n) => match usize::try_from(n) {
                Ok(n) if n <= MAX_SIZE => Some(n),
                _ => {
                    self.fail(format!(
                        "config field {key}: {n} is over the limit of {MAX_SIZE}"
                    ));
                    None
                }
            },
        }
    }

    fn boolean(&mut self, key: &str, default: bool) -> Option<bool> {
        let Some(v) = self.value(key, false) else {
            return Some(default);
        };
        if let Value::Bool(b) = v {
            return Some(*b);
        }
        let shown = shown(v);
        self.fail(format!(
            "config field {key}: expected true or false, got {shown}"
        ));
        None
    }

    fn string(&mut self, key: &str, default: &str) -> Option<String> {
        let Some(v) = self.value(key, false) else {
            return Some(default.to_string());
        };
        if let Value::String(s) = v {
            return Some(s.clone());
        }
        let shown = shown(v);
        self.fail(format!(
            "config field {key}: expected a string, got {shown}"
        ));
        None
    }

    /// A finite f32 > 0.
    fn positive_f32(&mut self, key: &str, default: f32) -> Option<f32> {
        let Some(v) = self.value(key, false) else {
            return Some(default);
        };
        let x = v.as_f64().map(|x| x as f32);
        if let Some(x) = x.filter(|x| x.is_finite() && *x > 0.0) {
            return Some(x);
        }
        let shown = shown(v);
        self.fail(format!(
            "config field {key}: expected a finite number > 0 (as f32), got {shown}"
        ));
        None
    }

    /// A finite f32 >= 0.
    fn non_negative_f32(&mut self, key: &str, default: f32) -> Option<f32> {
        let Some(v) = self.value(key, false) else {
            return Some(default);
        };
        let x = v.as_f64().map(|x| x as f32);
        if let Some(x) = x.filter(|x| x.is_finite() && *x >= 0.0) {
            return Some(x);
        }
        let shown = shown(v);
        self.fail(format!(
            "config field {key}: expected a finite number >= 0 (as f32), got {shown}"
        ));
        None
    }

    /// An array of exactly `N` sizes, each in `1..=MAX_SIZE`.
    fn sizes<const N: usize>(&mut self, key: &str, default: [usize; N]) -> Option<[usize; N]> {
        let Some(v) = self.value(key, false) else {
            return Some(default);
        };
        let parsed: Option<Vec<usize>> = v.as_array().filter(|a| a.len() == N).and_then(|a| {
            a.iter()
                .map(|x| {
                    x.as_u64()
                        .and_then(|n| usize::try_from(n).ok())
                        .filter(|n| (1..=MAX_SIZE).contains(n))
                })
                .collect()
        });
        match parsed.and_then(|p| <[usize; N]>::try_from(p).ok()) {
            Some(a) => Some(a),
            None => {
                let shown = shown(v);
                self.fail(format!(
                    "config field {key}: expected {N} positive integers (at most {MAX_SIZE}), got {shown}"
                ));
                None
            }
        }
    }

    /// An array of exactly `N` finite numbers (each > 0 when `positive`).
    fn finite_f32s<const N: usize>(
        &mut self,
        key: &str,
        default: [f32; N],
        positive: bool,
    ) -> Option<[f32; N]> {
        let Some(v) = self.value(key, false) else {
            return Some(default);
        };
        let parsed: Option<Vec<f32>> = v.as_array().filter(|a| a.len() == N).and_then(|a| {
            a.iter()
                .map(|x| {
                    x.as_f64()
                        .map(|x| x as f32)
                        .filter(|x| x.is_finite() && (!positive || *x > 0.0))
                })
                .collect()
        });
        match parsed.and_then(|p| <[f32; N]>::try_from(p).ok()) {
            Some(a) => Some(a),
            None => {
                let shown = shown(v);
                let what = if positive {
                    "finite numbers > 0"
                } else {
                    "finite numbers"
                };
                self.fail(format!(
                    "config field {key}: expected {N} {what}, got {shown}"
                ));
                None
            }
        }
    }

    /// Class names: 2 to 16 distinct, non-empty strings.
    fn classes(&mut self, key: &str, default: &[&str]) -> Option<Vec<String>> {
        let Some(v) = self.value(key, false) else {
            return Some(default.iter().map(|s| s.to_string()).collect());
        };
        let parsed: Option<Vec<String>> = v.as_array().and_then(|a| {
            a.iter()
                .map(|x| x.as_str().filter(|s| !s.is_empty()).map(String::from))
                .collect()
        });
        let distinct = |c: &Vec<String>| c.iter().enumerate().all(|(i, x)| !c[..i].contains(x));
        match parsed.filter(|c| (2..=16).contains(&c.len()) && distinct(c)) {
            Some(c) => Some(c),
            None => {
                let shown = shown(v);
                self.fail(format!(
                    "config field {key}: expected 2 to 16 distinct non-empty names, got {shown}"
                ));
                None
            }
        }
    }

    /// `["image", "motion"]` or a non-empty subset, no repeats.
    fn modalities(&mut self, key: &str) -> Option<Modalities> {
        let Some(v) = self.value(key, false) else {
            return Some(Modalities {
                image: true,
                motion: true,
            });
        };
        let names: Option<Vec<&str>> = v
            .as_array()
            .and_then(|a| a.iter().map(Value::as_str).collect());
        let parsed = names.and_then(|n| {
            let known = n.iter().all(|x| *x == "image" || *x == "motion");
            let unique = n.iter().enumerate().all(|(i, x)| !n[..i].contains(x));
            (known && unique && !n.is_empty()).then(|| Modalities {
                image: n.contains(&"image"),
                motion: n.contains(&"motion"),
            })
        });
        if parsed.is_none() {
            let shown = shown(v);
            self.fail(format!(
                "config field {key}: expected a non-empty list of distinct \"image\", \"motion\", got {shown}"
            ));
        }
        parsed
    }

    /// A number in [0, 1].
    fn unit_f32(&mut self, key: &str, default: f32) -> Option<f32> {
        let Some(v) = self.value(key, false) else {
            return Some(default);
        };
        if let Some(x) = v
            .as_f64()
            .map(|x| x as f32)
            .filter(|x| (0.0..=1.0).contains(x))
        {
            return Some(x);
        }
        let shown = shown(v);
        self.fail(format!(
            "config field {key}: expected a number in [0, 1], got {shown}"
        ));
        None
    }

    /// A nested network config, required exactly when `wanted` (by the
    /// modality `modality`); its problems are prefixed with `key`.
    /// `Some(None)` when correctly absent.
    fn sub_config<T>(
        &mut self,
        key: &str,
        wanted: Option<bool>,
        modality: &str,
        parse: fn(&Map<String, Value>, &mut Problems) -> Option<T>,
    ) -> Option<Option<T>> {
        let present = self.obj.get(key);
        match (wanted?, present) {
            (false, None) => Some(None),
            (false, Some(_)) => {
                self.fail(format!(
                    "config field {key}: present, but modalities has no \"{modality}\""
                ));
                None
            }
            (true, None) if modality.is_empty() => {
                self.fail(format!("missing config field {key}"));
                None
            }
            (true, None) => {
                self.fail(format!(
                    "missing config field {key} (modalities has \"{modality}\")"
                ));
                None
            }
            (true, Some(Value::Object(sub))) => {
                let mut inner = Problems::new();
                let parsed = parse(sub, &mut inner);
                if let Err(e) = inner.into_result(key) {
                    for p in e.problems() {
                        self.fail(format!("{key}: {p}"));
                    }
                }
                parsed.map(Some)
            }
            (true, Some(v)) => {
                let kind = json_kind(v);
                self.fail(format!(
                    "config field {key}: expected an object, got {kind}"
                ));
                None
            }
        }
    }

    /// One of `options` by name; required when `default` is None.
    fn choice<T: Copy>(
        &mut self,
        key: &str,
        default: Option<T>,
        options: &[T],
        name: fn(T) -> &'static str,
    ) -> Option<T> {
        let Some(v) = self.value(key, default.is_none()) else {
            return default;
        };
        let allowed = options
            .iter()
            .map(|&o| format!("{:?}", name(o)))
            .collect::<Vec<_>>()
            .join(", ");
        let Value::String(s) = v else {
            let shown = shown(v);
            self.fail(format!(
                "config field {key}: expected one of {allowed}, got {shown}"
            ));
            return None;
        };
        if let Some(&o) = options.iter().find(|&&o| name(o) == s) {
            return Some(o);
        }
        let s = s.clone();
        self.fail(format!("config field {key}: {s:?} is not one of {allowed}"));
        None
    }
}

/// A JSON value for a message, shortened if long.
fn shown(v: &Value) -> String {
    let mut s = v.to_string();
    if s.len() > 60 {
        let cut = (0..=57).rev().find(|&i| s.is_char_boundary(i)).unwrap_or(0);
        s.truncate(cut);
        s.push_str("...");
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn obj(v: Value) -> Map<String, Value> {
        match v {
            Value::Object(m) => m,
            _ => unreachable!("test objects only"),
        }
    }

    fn problems_of(v: Value) -> Vec<String> {
        let mut p = Problems::new();
        let got = NetworkConfig::from_json(&obj(v), &mut p);
        assert!(got.is_none());
        p.into_result("cfg").unwrap_err().problems().to_vec()
    }

    fn minimal() -> Value {
        json!({"format_version": 1, "network": "ia_tcnn", "profile": "xy",
               "n_max": 4, "t_obs": 8, "t_pred": 12})
    }

    #[test]
    fn defaults() {
        let mut p = Problems::new();
        let c = IaTcnnConfig::from_json(&obj(minimal()), &mut p).unwrap();
        assert!(p.is_empty());
        assert_eq!(c.variant, Variant::IaTcnn);
        assert_eq!((c.kernel, c.filters, c.convs_per_block), (30, 128, 1));
        assert!(c.mask_channel && c.residual);
        assert_eq!(c.origin, Origin::Robot);
        assert_eq!(c.input_scale, 1.0);
        assert_eq!(c.trained_on, "");
        assert_eq!(c.seq_len(), 20);
        assert_eq!(c.input_channels(), 12);
        assert_eq!(c.dilations(), [1, 2, 3]);
    }

    #[test]
    fn round_trip_and_derived() {
        let c = IaTcnnConfig {
            variant: Variant::IaDResTcnn,
            profile: Profile::Pose,
            n_max: 3,
            t_obs: 5,
            t_pred: 6,
            kernel: 4,
            filters: 16,
            convs_per_block: 2,
            mask_channel: false,
            residual: false,
            residual_base: ResidualBase::ConstantVelocity,
            origin: Origin::Centroid,
            frame: Frame::Agent,
            neighbours: 0,
            heading_min_step: 0.5,
            sigma_floor: 0.03,
            frame_interval: Some(0.4),
            input_scale: 0.1,
            trained_on: "fsc".into(),
        };
        let json = c.to_json();
        assert_eq!(json.len(), IA_TCNN_FIELDS.len());
        let mut p = Problems::new();
        let back = NetworkConfig::from_json(&json, &mut p).unwrap();
        assert!(p.is_empty());
        assert_eq!(back, NetworkConfig::IaTcnn(c.clone()));
        assert_eq!(back.network_name(), "ia_tcnn");
        // Agent frame, K = 0: the ego alone, pose without the mask channel.
        assert_eq!(c.input_channels(), 5);
        assert_eq!((c.head_slots(), c.head_outputs()), (1, 10));
        assert_eq!(c.max_sequences(4), 12);
        let scene = IaTcnnConfig {
            frame: Frame::Scene,
            ..c.clone()
        };
        assert_eq!(scene.input_channels(), 15);
        assert_eq!((scene.head_slots(), scene.head_outputs()), (3, 30));
        assert_eq!(scene.max_sequences(4), 4);
        assert_eq!(c.dilations(), [1, 2, 3, 3, 4, 5]);
        let lin = IaTcnnConfig {
            variant: Variant::IaLinConv,
            convs_per_block: 1,
            ..c.clone()
        };
        assert_eq!(lin.dilations(), [1, 1, 1]);
        let tcnn = IaTcnnConfig {
            variant: Variant::IaTcnn,
            ..c
        };
        assert_eq!(tcnn.dilations(), [1, 2, 3, 4, 5, 6]);
    }

    #[test]
    fn every_problem_is_reported() {
        let p = problems_of(json!({
            "format_version": 2, "network": "ia_tcnn", "variant": "ia_linconv",
            "profile": "xyz", "n_max": 0, "t_obs": 2.5, "kernel": "30",
            "convs_per_block": 2, "mask_channel": 1, "origin": "world",
            "input_scale": -1.0, "trained_on": 5, "colour": "red"
        }));
        let want = [
            "config field format_version: unknown format_version 2",
            "unknown config field colour",
            "config field profile: \"xyz\" is not one of \"xy\", \"pose\"",
            "config field n_max: expected a positive integer, got 0",
            "config field t_obs: expected a positive integer, got 2.5",
            "missing config field t_pred",
            "config field kernel: expected a positive integer, got \"30\"",
            "config field mask_channel: expected true or false, got 1",
            "config field origin: \"world\" is not one of \"robot\", \"centroid\"",
            "config field input_scale: expected a finite number > 0",
            "config field trained_on: expected a string, got 5",
            "config field convs_per_block: ia_linconv has exactly one conv per block, got 2",
        ];
        assert_eq!(p.len(), want.len(), "{p:#?}");
        for (got, want) in p.iter().zip(want) {
            assert!(
                got.starts_with(want),
                "{got:?} does not start with {want:?}"
            );
        }
    }

    #[test]
    fn networks() {
        assert_eq!(
            problems_of(
                json!({"format_version": 1, "network": "attenet", "width": 0.0, "size": 300})
            ),
            [
                "config field width: expected a finite number > 0 (as f32), got 0.0",
                "config field resize: 256 is smaller than the crop size 300"
            ]
        );
        assert_eq!(
            problems_of(
                json!({"format_version": 1, "network": "arcp", "modalities": ["motion"], "attenet": {}})
            ),
            [
                "missing config field tcnn (modalities has \"motion\")",
                "config field attenet: present, but modalities has no \"image\""
            ]
        );
        let mut p = Problems::new();
        let arcp = NetworkConfig::from_json(
            &obj(
                json!({"format_version": 1, "network": "arcp", "modalities": ["motion"], "tcnn": minimal()}),
            ),
            &mut p,
        );
        assert!(matches!(arcp, Some(NetworkConfig::Arcp(_))), "{p:?}");
        let nested = problems_of(
            json!({"format_version": 1, "network": "arcp", "modalities": ["motion"],
                                        "tcnn": {"format_version": 1, "network": "ia_tcnn"}}),
        );
        assert!(nested.iter().all(|p| p.starts_with("tcnn: ")), "{nested:?}");
        assert_eq!(
            problems_of(json!({"format_version": 1, "network": "resnet"})),
            [
                "config field network: unknown network \"resnet\" (known: ia_tcnn, attenet, arcp, ncp, forest)"
            ]
        );
        assert_eq!(
            problems_of(json!({"network": 3})),
            [
                "missing config field format_version",
                "config field network: expected a string, got a number"
            ]
        );
        assert_eq!(problems_of(json!({}))[1], "missing config field network");
    }

    #[test]
    fn attenet_fit() {
        let attenet = |v: Value| {
            let mut p = Problems::new();
            let c = AttenetConfig::from_json(&obj(v), &mut p);
            (
                c,
                p.into_result("config").err().map(|e| e.problems().to_vec()),
            )
        };
        let (c, _) = attenet(json!({"format_version": 1, "network": "attenet"}));
        let c = c.unwrap();
        assert_eq!(c.fit, Fit::Crop);
        assert!(
            !c.to_json().contains_key("fit"),
            "the default is not written"
        );
        // With "pad" the resize is unused: below size is accepted.
        let (c, _) = attenet(
            json!({"format_version": 1, "network": "attenet", "fit": "pad", "resize": 8, "size": 64}),
        );
        let c = c.unwrap();
        assert_eq!((c.fit, c.resize), (Fit::Pad, 8));
        assert_eq!(c.to_json()["fit"], "pad");
        assert_eq!(c.preprocess().fit, Fit::Pad);
        let (again, _) = attenet(Value::Object(c.to_json()));
        assert_eq!(again.as_ref(), Some(&c));
        let (_, problems) =
            attenet(json!({"format_version": 1, "network": "attenet", "fit": "stretch"}));
        assert_eq!(
            problems.unwrap(),
            ["config field fit: \"stretch\" is not one of \"crop\", \"pad\""]
        );
        let (_, problems) = attenet(json!({"format_version": 1, "network": "attenet", "fit": 1}));
        assert_eq!(
            problems.unwrap(),
            ["config field fit: expected one of \"crop\", \"pad\", got 1"]
        );
    }

    #[test]
    fn agent_frame_fields() {
        let mut v = minimal();
        v["frame"] = json!("agent");
        let mut p = Problems::new();
        let c = IaTcnnConfig::from_json(&obj(v.clone()), &mut p).unwrap();
        assert_eq!(c.frame, Frame::Agent);
        assert_eq!(c.neighbours, DEFAULT_NEIGHBOURS);
        assert_eq!(c.heading_min_step, DEFAULT_HEADING_MIN_STEP);
        assert_eq!(c.input_channels(), 8 * 3);
        assert_eq!(c.head_outputs(), 6);
        // Only the non-default extension is written back.
        let json = c.to_json();
        assert_eq!(json["frame"], json!("agent"));
        assert!(!json.contains_key("neighbours") && !json.contains_key("heading_min_step"));
        v["neighbours"] = json!(0);
        v["heading_min_step"] = json!(0);
        let c = IaTcnnConfig::from_json(&obj(v), &mut p).unwrap();
        assert!(p.is_empty());
        assert_eq!((c.neighbours, c.heading_min_step), (0, 0.0));
        assert_eq!(c.input_channels(), 3);
        // A scene-frame file of the defaults has none of the three fields.
        let scene = IaTcnnConfig::from_json(&obj(minimal()), &mut p)
            .unwrap()
            .to_json();
        for key in ["frame", "neighbours", "heading_min_step"] {
            assert!(!scene.contains_key(key), "{key}");
        }

        let mut v = minimal();
        v["frame"] = json!("ego");
        v["neighbours"] = json!(-1);
        v["heading_min_step"] = json!(-0.5);
        assert_eq!(
            problems_of(v),
            [
                "config field frame: \"ego\" is not one of \"scene\", \"agent\"",
                "config field neighbours: expected an integer >= 0, got -1",
                "config field heading_min_step: expected a finite number >= 0 (as f32), got -0.5",
            ]
        );
        let mut v = minimal();
        v["frame"] = json!(1);
        v["neighbours"] = json!(2.5);
        v["heading_min_step"] = json!("0.01");
        let p = problems_of(v);
        assert_eq!(p.len(), 3, "{p:?}");
        assert!(
            p[0].starts_with("config field frame: expected one of"),
            "{p:?}"
        );
        assert!(
            p[1].starts_with("config field neighbours: expected an integer"),
            "{p:?}"
        );
        assert!(
            p[2].starts_with("config field heading_min_step: expected a finite"),
            "{p:?}"
        );
        let mut v = minimal();
        v["sigma_floor"] = json!(0.02);
        let mut p = Problems::new();
        let c = IaTcnnConfig::from_json(&obj(v.clone()), &mut p).unwrap();
        assert_eq!(c.sigma_floor, 0.02);
        assert_eq!(
            c.to_json()["sigma_floor"].as_f64().map(|x| x as f32),
            Some(0.02)
        );
        v["sigma_floor"] = json!(0);
        let c = IaTcnnConfig::from_json(&obj(v.clone()), &mut p).unwrap();
        assert!(p.is_empty() && c.sigma_floor == 0.0 && !c.to_json().contains_key("sigma_floor"));
        for bad in [json!(-0.01), json!("0.02"), json!(1e300)] {
            v["sigma_floor"] = bad.clone();
            let p = problems_of(v.clone());
            assert!(
                p.len() == 1
                    && p[0].starts_with("config field sigma_floor: expected a finite number >= 0"),
                "{bad}: {p:?}"
            );
        }
        let mut v = minimal();
        v["neighbours"] = json!(MAX_SIZE + 1);
        assert_eq!(
            problems_of(v),
            ["config field neighbours: 65537 is over the limit of 65536"]
        );
    }

    #[test]
    fn frame_interval_is_optional_and_positive() {
        let mut p = Problems::new();
        let c = IaTcnnConfig::from_json(&obj(minimal()), &mut p).unwrap();
        assert_eq!(c.frame_interval, None);
        assert!(!c.to_json().contains_key("frame_interval"));
        let mut v = minimal();
        v["frame_interval"] = json!(0.4);
        let c = IaTcnnConfig::from_json(&obj(v.clone()), &mut p).unwrap();
        assert!(p.is_empty());
        assert_eq!(c.frame_interval, Some(0.4));
        assert_eq!(
            c.to_json()["frame_interval"].as_f64().map(|x| x as f32),
            Some(0.4)
        );
        for bad in [json!(0), json!(-0.4), json!("0.4"), json!(null)] {
            v["frame_interval"] = bad.clone();
            let p = problems_of(v.clone());
            assert!(
                p.len() == 1
                    && p[0]
                        .starts_with("config field frame_interval: expected a finite number > 0"),
                "{bad}: {p:?}"
            );
        }
    }

    #[test]
    fn limits_and_scale() {
        let mut v = minimal();
        v["n_max"] = json!(MAX_SIZE + 1);
        v["input_scale"] = json!(1e300);
        let p = problems_of(v);
        assert_eq!(p.len(), 2, "{p:?}");
        assert!(p[0].contains("n_max: 65537 is over the limit"));
        assert!(p[1].contains("input_scale"));
        let mut v = minimal();
        v["input_scale"] = json!(0.25);
        let mut pr = Problems::new();
        let c = IaTcnnConfig::from_json(&obj(v), &mut pr).unwrap();
        assert_eq!(c.input_scale, 0.25);
    }
}
