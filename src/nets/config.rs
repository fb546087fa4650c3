//! Network configs read from the weight file's `__metadata__["config"]`
//! JSON object (`docs/contract.md#config`), with defaults, enums and checks that name
//! every bad field.
//!
//! Each config's fields are declared once (`config_struct!`): the struct
//! field, its doc, how it is read (its rule and default) and whether it is
//! written only when not the default. Reading, the unknown-field check and
//! writing all come from that one list; each network adds only the checks
//! that span fields. Reading records every problem before giving up, so a
//! bad file is fixed in one round trip.

use serde_json::{Map, Value};

use crate::error::Problems;
use crate::io::image::{Fit, Preprocess};
use crate::io::tensor_file::json_kind;
use crate::scene::{Corridor, Profile};

/// The only config format this build reads.
pub const FORMAT_VERSION: u64 = 1;

/// Upper bound on every size field (`n_max`, `t_obs`, `kernel`, ...), so
/// that every shape derived from a config fits in `usize` with room to spare.
pub const MAX_SIZE: usize = 65_536;

/// A config value with a fixed set of names (`"xy"`, `"pose"`, ...).
pub trait ConfigName: Copy + PartialEq + 'static {
    /// Every value, in the order of the config names.
    const NAMES: &'static [Self];

    /// The config name.
    fn config_name(self) -> &'static str;
}

/// An enum whose variants are config names, each name written once:
/// generates the enum, `ALL`, `name()`, `from_name()` and [`ConfigName`].
macro_rules! named_enum {
    (
        $(#[$meta:meta])*
        pub enum $name:ident {
            $( $(#[$vmeta:meta])* $variant:ident = $text:literal, )+
        }
    ) => {
        $(#[$meta])*
        #[derive(Clone, Copy, Debug, PartialEq, Eq)]
        pub enum $name {
            $( $(#[$vmeta])* $variant, )+
        }

        impl $name {
            /// Every value, in the order of the config names.
            pub const ALL: [$name; [$($text),+].len()] = [$($name::$variant),+];

            /// The config name.
            pub fn name(self) -> &'static str {
                match self {
                    $( $name::$variant => $text, )+
                }
            }

            /// The value of a config name.
            pub fn from_name(name: &str) -> Option<$name> {
                Self::ALL.into_iter().find(|v| v.name() == name)
            }
        }

        impl ConfigName for $name {
            const NAMES: &'static [Self] = &$name::ALL;
            fn config_name(self) -> &'static str {
                self.name()
            }
        }
    };
}

impl ConfigName for Fit {
    const NAMES: &'static [Self] = &Fit::ALL;
    fn config_name(self) -> &'static str {
        self.name()
    }
}

named_enum! {
    /// The networks this build loads: the config's `network` field.
    pub enum NetworkKind {
        /// IA-TCNN, IA-LinConv or IA-DResTCNN.
        IaTcnn = "ia_tcnn",
        /// AtteNet, the traffic-light classifier.
        Attenet = "attenet",
        /// ARCP, the crossing decision.
        Arcp = "arcp",
        /// NCP(TLR+MP), the classifier baseline on both streams' outputs.
        Ncp = "ncp",
        /// The random forest baseline on per-object features.
        Forest = "forest",
    }
}

impl NetworkKind {
    /// The network a config object names, if it names one this build loads.
    pub fn of(config: &Map<String, Value>) -> Option<NetworkKind> {
        config
            .get("network")
            .and_then(Value::as_str)
            .and_then(NetworkKind::from_name)
    }
}

named_enum! {
    /// IA-TCNN architecture variant.
    pub enum Variant {
        /// Three causal blocks of dilated convolutions (dilation 1, 2, 3, ...).
        IaTcnn = "ia_tcnn",
        /// As IA-TCNN with one conv per block and every dilation 1.
        IaLinConv = "ia_linconv",
        /// The middle block is a residual block of two convs; ReLU for tanh.
        IaDResTcnn = "ia_drestcnn",
    }
}

impl ConfigName for Profile {
    const NAMES: &'static [Self] = &Profile::ALL;
    fn config_name(self) -> &'static str {
        self.name()
    }
}

named_enum! {
    /// Origin subtracted from positions before scaling.
    pub enum Origin {
        /// Zero: positions are already in the robot's frame.
        Robot = "robot",
        /// Mean of the last observed positions of all valid agents.
        Centroid = "centroid",
    }
}

named_enum! {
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
    pub enum ResidualBase {
        /// The slot's last observed position at every predicted step (the contract's
        /// residual).
        LastPosition = "last_position",
        /// The last observed position moved on at the slot's last observed
        /// velocity, `(p_last - p_prev) / (t_last - t_prev)` per frame from its
        /// last two valid frames (zero velocity with only one).
        ConstantVelocity = "constant_velocity",
    }
}

named_enum! {
    /// Whose frame the network sees the agents in: an extension of the
    /// contract, config field `frame` (`docs/contract.md#agent-frame`).
    pub enum Frame {
        /// One sequence per window, every slot in the caller's frame about the
        /// window's origin (the contract's network).
        Scene = "scene",
        /// One sequence per agent with at least one valid frame, in that agent's
        /// own frame (origin at its last position, x along its heading), holding
        /// it and its nearest neighbours; one head for one agent, shared by all.
        Agent = "agent",
    }
}

named_enum! {
    /// How ARCP reduces the fused map before its classifier.
    pub enum FusionPool {
        /// Global average over the map: `C_F5 + C_m` values.
        Avg = "avg",
        /// The whole map, NHWC order (the paper's choice).
        Flatten = "flatten",
    }
}

/// The default `neighbours` (`docs/contract.md#agent-frame`): agents besides the ego in an agent-frame input.
pub const DEFAULT_NEIGHBOURS: usize = 7;

/// The default `heading_min_step` (`docs/contract.md#agent-frame`), metres: a shorter last displacement
/// gives heading 0.
pub const DEFAULT_HEADING_MIN_STEP: f32 = 0.01;

/// The default `sigma_floor` (`docs/contract.md#uncertainty-floor`): no floor.
pub const DEFAULT_SIGMA_FLOOR: f32 = 0.0;

/// Declares a config struct once. Each field is
/// `name: Type = rule(args), [omit DEFAULT];` with its doc: `rule` is the
/// [`Fields`] method that reads it (the key is the field's name; the args
/// give its default), and `omit DEFAULT` writes it only when it differs
/// from `DEFAULT` (extensions, so files without them keep their bytes).
/// Fields are read in the order declared, which is the order their
/// problems are listed in; a rule's args may use the fields read before it.
///
/// Generates the struct, `FIELD_KEYS` (its keys, for the unknown-field
/// check), `read_fields` (every field read, each `None` on a problem, and
/// the struct when all are `Some`) and `write_fields`.
macro_rules! config_struct {
    (
        $(#[$meta:meta])*
        pub struct $name:ident, read as $read:ident {
            $(
                $(#[$fmeta:meta])*
                $field:ident : $ty:ty = $rule:ident ( $($arg:expr),* ) $(, omit $default:expr)? ;
            )+
        }
    ) => {
        $(#[$meta])*
        #[derive(Clone, Debug, PartialEq)]
        pub struct $name {
            $( $(#[$fmeta])* pub $field: $ty, )+
        }

        /// Every field as read: `None` where it had a problem.
        struct $read {
            $( $field: Option<$ty>, )+
        }

        impl $read {
            fn build(self) -> Option<$name> {
                Some($name { $( $field: self.$field?, )+ })
            }
        }

        impl $name {
            /// The config's own keys, in reading order.
            pub const FIELD_KEYS: &'static [&'static str] = &[$(stringify!($field)),+];

            fn read_fields(f: &mut Fields<'_>) -> $read {
                $( let $field: Option<$ty> = f.$rule(stringify!($field) $(, $arg)*); )+
                $read { $( $field, )+ }
            }

            fn write_fields(&self, m: &mut Map<String, Value>) {
                $(
                    let omitted = false $( || self.$field == $default )?;
                    if !omitted && let Some(v) = self.$field.to_config_value() {
                        m.insert(stringify!($field).into(), v);
                    }
                )+
            }
        }
    };
}

/// A field's JSON form; `None`: not written (an absent optional).
trait ToConfigValue {
    fn to_config_value(&self) -> Option<Value>;
}

impl ToConfigValue for usize {
    fn to_config_value(&self) -> Option<Value> {
        Some((*self).into())
    }
}

impl ToConfigValue for bool {
    fn to_config_value(&self) -> Option<Value> {
        Some((*self).into())
    }
}

impl ToConfigValue for f32 {
    fn to_config_value(&self) -> Option<Value> {
        Some(f64::from(*self).into())
    }
}

impl ToConfigValue for String {
    fn to_config_value(&self) -> Option<Value> {
        Some(self.clone().into())
    }
}

impl<const N: usize> ToConfigValue for [usize; N] {
    fn to_config_value(&self) -> Option<Value> {
        Some(self.to_vec().into())
    }
}

impl<const N: usize> ToConfigValue for [f32; N] {
    fn to_config_value(&self) -> Option<Value> {
        Some(
            self.iter()
                .map(|&x| f64::from(x))
                .collect::<Vec<_>>()
                .into(),
        )
    }
}

impl ToConfigValue for Vec<String> {
    fn to_config_value(&self) -> Option<Value> {
        Some(self.clone().into())
    }
}

impl<T: ConfigName> ToConfigValue for T {
    fn to_config_value(&self) -> Option<Value> {
        Some(self.config_name().into())
    }
}

impl<T: ToConfigValue> ToConfigValue for Option<T> {
    fn to_config_value(&self) -> Option<Value> {
        self.as_ref().and_then(T::to_config_value)
    }
}

impl ToConfigValue for Modalities {
    fn to_config_value(&self) -> Option<Value> {
        let mut names = Vec::new();
        if self.image {
            names.push("image");
        }
        if self.motion {
            names.push("motion");
        }
        Some(names.into())
    }
}

impl ToConfigValue for Corridor {
    fn to_config_value(&self) -> Option<Value> {
        let mut m = Map::new();
        for (key, x) in [
            ("x_min", self.x_min),
            ("x_max", self.x_max),
            ("y_min", self.y_min),
            ("y_max", self.y_max),
        ] {
            m.insert(key.into(), f64::from(x).into());
        }
        Some(Value::Object(m))
    }
}

/// A nested config is written as its own object.
macro_rules! nested_config_value {
    ($($name:ident),+) => {
        $(impl ToConfigValue for $name {
            fn to_config_value(&self) -> Option<Value> {
                Some(Value::Object(self.to_json()))
            }
        })+
    };
}
nested_config_value!(IaTcnnConfig, AttenetConfig, FeatureConfig);

/// The keys every network config holds besides its own.
const NETWORK_HEADER_KEYS: [&str; 2] = ["format_version", "network"];

/// `"format_version": 1` and `"network"` of `kind`, then the fields.
fn network_json(
    kind: NetworkKind,
    write_fields: impl FnOnce(&mut Map<String, Value>),
) -> Map<String, Value> {
    let mut m = Map::new();
    m.insert("format_version".into(), FORMAT_VERSION.into());
    m.insert("network".into(), kind.name().into());
    write_fields(&mut m);
    m
}

config_struct! {
    /// The config of an IA-TCNN (any variant).
    pub struct IaTcnnConfig, read as IaTcnnRead {
        /// Architecture variant (default `ia_tcnn`).
        variant: Variant = choice(Some(Variant::IaTcnn));
        /// Feature profile (required).
        profile: Profile = choice(None);
        /// Agent slots, N_max (required).
        n_max: usize = size(None);
        /// Observed frames, T_obs (required).
        t_obs: usize = size(None);
        /// Predicted frames, T_pred (required).
        t_pred: usize = size(None);
        /// Conv kernel size (default 30).
        kernel: usize = size(Some(30));
        /// Filters of every conv (default 128).
        filters: usize = size(Some(128));
        /// Convs per block, n (default 1; must be 1 for IA-LinConv).
        convs_per_block: usize = size(Some(1));
        /// Whether each slot's mask is an extra input channel (default true).
        mask_channel: bool = boolean(true);
        /// Whether predicted means are offsets from the last observed
        /// position (default true).
        residual: bool = boolean(true);
        /// What the residual offsets are added to (default `last_position`,
        /// the contract's residual); only written to JSON when it is not the default.
        residual_base: ResidualBase = choice(Some(ResidualBase::LastPosition)),
            omit ResidualBase::LastPosition;
        /// Normalisation origin (default `robot`).
        origin: Origin = choice(Some(Origin::Robot));
        /// Scene or agent frame (default `scene`, the contract's network); only
        /// written to JSON when it is not the default.
        frame: Frame = choice(Some(Frame::Scene)), omit Frame::Scene;
        /// Agent frame: neighbours K beside the ego in each input (default 7;
        /// may be 0); only written to JSON when it is not the default.
        neighbours: usize = count(DEFAULT_NEIGHBOURS), omit DEFAULT_NEIGHBOURS;
        /// Agent frame, `xy`: the shortest last displacement (metres, in the
        /// caller's frame) that sets the heading, else heading 0 (default
        /// 0.01); only written to JSON when it is not the default.
        heading_min_step: f32 = non_negative_f32(DEFAULT_HEADING_MIN_STEP),
            omit DEFAULT_HEADING_MIN_STEP;
        /// Uncertainty floor, metres per predicted step: step k's output
        /// position covariance gets `(sigma_floor * (k + 1))^2 I` added
        /// (default 0, none); only written to JSON when it is not the default.
        sigma_floor: f32 = non_negative_f32(DEFAULT_SIGMA_FLOOR), omit DEFAULT_SIGMA_FLOOR;
        /// Seconds between observed frames, the rate the model was trained at
        /// (default `None`: not stated, and nothing checks the spacing); only
        /// written to JSON when set (`docs/contract.md#frame-interval`).
        frame_interval: Option<f32> = optional_positive_f32();
        /// Scale applied to x, y and v after subtracting the origin (default 1).
        input_scale: f32 = positive_f32(1.0);
        /// Free text on the training data (default empty).
        trained_on: String = string("");
    }
}

impl IaTcnnConfig {
    /// Reads an IA-TCNN config, recording every problem in `problems`
    /// (each naming its field); `None` if there was any.
    pub fn from_json(obj: &Map<String, Value>, problems: &mut Problems) -> Option<IaTcnnConfig> {
        let mut f = Fields::network_config(obj, problems, NetworkKind::IaTcnn, Self::FIELD_KEYS);
        let read = Self::read_fields(&mut f);
        // Sizes are >= 1 here, so `2..` is every count other than one.
        if let (Some(Variant::IaLinConv), Some(n @ 2..)) = (read.variant, read.convs_per_block) {
            f.fail(format!(
                "config field convs_per_block: ia_linconv has exactly one conv per block, got {n}"
            ));
        }
        f.finish(read.build())
    }

    /// The config as JSON, every field of `docs/contract.md#config` explicit, including
    /// `"format_version": 1` and `"network": "ia_tcnn"`; the extensions
    /// `residual_base`, `frame`, `neighbours`, `heading_min_step`,
    /// `sigma_floor` and `frame_interval` only when they are not the default (so older files stay
    /// byte-identical).
    pub fn to_json(&self) -> Map<String, Value> {
        network_json(NetworkKind::IaTcnn, |m| self.write_fields(m))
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

/// ImageNet's per-channel mean, RGB (AtteNet's default normalisation).
const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
/// ImageNet's per-channel standard deviation, RGB.
const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];
/// AtteNet's default classes, in logit order.
const DEFAULT_CLASSES: [&str; 4] = ["off", "red", "green", "yellow"];

config_struct! {
    /// The config of an AtteNet (`docs/contract.md#config`, `#attenet`).
    pub struct AttenetConfig, read as AttenetRead {
        /// Width multiplier (default 1.0).
        width: f32 = positive_f32(1.0);
        /// Bottleneck units per stage (default [3, 4, 6, 3]).
        units: [usize; 4] = sizes([3, 4, 6, 3]);
        /// Squeeze-excitation reduction (default 16).
        se_reduction: usize = size(Some(16));
        /// Shorter image side after the resize (default 256).
        resize: usize = size(Some(256));
        /// Centre crop, the network's input size (default 224).
        size: usize = size(Some(224));
        /// Per-channel normalisation mean, RGB (default ImageNet's).
        mean: [f32; 3] = finite_f32s(IMAGENET_MEAN, false);
        /// Per-channel normalisation std, RGB (default ImageNet's).
        std: [f32; 3] = finite_f32s(IMAGENET_STD, true);
        /// Batch-norm epsilon (default 1e-5).
        bn_eps: f32 = positive_f32(1e-5);
        /// How an image becomes the `size` x `size` input (extension field
        /// `fit`, default [`Fit::Crop`]; `resize` is unused with [`Fit::Pad`]);
        /// only written to JSON when it is not the default.
        fit: Fit = choice(Some(Fit::Crop)), omit Fit::Crop;
        /// Class names in logit order (default off, red, green, yellow).
        classes: Vec<String> = classes(&DEFAULT_CLASSES);
        /// Free text on the training data (default empty).
        trained_on: String = string("");
    }
}

impl AttenetConfig {
    /// Reads an AtteNet config, recording every problem in `problems`
    /// (each naming its field); `None` if there was any.
    pub fn from_json(obj: &Map<String, Value>, problems: &mut Problems) -> Option<AttenetConfig> {
        let mut f = Fields::network_config(obj, problems, NetworkKind::Attenet, Self::FIELD_KEYS);
        let read = Self::read_fields(&mut f);
        // With "pad" the resize is unused, so it need not hold the crop.
        if let (Some(r), Some(s), Some(Fit::Crop)) = (read.resize, read.size, read.fit)
            && r < s
        {
            f.fail(format!(
                "config field resize: {r} is smaller than the crop size {s}"
            ));
        }
        if let Some(w) = read.width {
            if (64.0 * f64::from(w)).round() < 1.0 {
                f.fail(format!(
                    "config field width: {w} leaves the stem with no channels"
                ));
            } else if 64.0 * 8.0 * 4.0 * f64::from(w) > MAX_SIZE as f64 {
                f.fail(format!("config field width: {w} is over the limit"));
            }
        }
        f.finish(read.build())
    }

    /// The config as JSON, every field explicit but the extension `fit`,
    /// written only when it is not the default (so a crop model's file
    /// keeps its bytes).
    pub fn to_json(&self) -> Map<String, Value> {
        network_json(NetworkKind::Attenet, |m| self.write_fields(m))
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

/// Which streams ARCP fuses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Modalities {
    /// AtteNet's F5 map.
    pub image: bool,
    /// IA-TCNN's Gaussians.
    pub motion: bool,
}

config_struct! {
    /// The config of an ARCP (`docs/contract.md#config`, `#arcp`).
    pub struct ArcpConfig, read as ArcpRead {
        /// The fused streams (default both).
        modalities: Modalities = modalities();
        /// Channels C_m of the motion map (default 32).
        motion_channels: usize = size(Some(32));
        /// Motion map height when there is no image stream (default 7).
        motion_h: usize = size(Some(7));
        /// Motion map width when there is no image stream (default 7).
        motion_w: usize = size(Some(7));
        /// Reduction before the classifier (default avg).
        fusion_pool: FusionPool = choice(Some(FusionPool::Avg));
        /// Cross iff P(cross) >= threshold (default 0.5).
        threshold: f32 = unit_f32(0.5);
        /// Free text on the training data (default empty).
        trained_on: String = string("");
        /// The motion stream, present exactly when `modalities.motion`.
        tcnn: Option<IaTcnnConfig> = sub_config(
            modalities.map(|m| m.motion),
            "motion",
            IaTcnnConfig::from_json
        );
        /// The image stream, present exactly when `modalities.image`.
        attenet: Option<AttenetConfig> = sub_config(
            modalities.map(|m| m.image),
            "image",
            AttenetConfig::from_json
        );
    }
}

impl ArcpConfig {
    /// Reads an ARCP config and its sub-networks' configs, recording every
    /// problem (sub-config problems prefixed with `tcnn:` / `attenet:`).
    pub fn from_json(obj: &Map<String, Value>, problems: &mut Problems) -> Option<ArcpConfig> {
        let mut f = Fields::network_config(obj, problems, NetworkKind::Arcp, Self::FIELD_KEYS);
        let read = Self::read_fields(&mut f);
        f.finish(read.build())
    }

    /// The config as JSON, every field explicit (a sub-config only when its
    /// modality is fused).
    pub fn to_json(&self) -> Map<String, Value> {
        network_json(NetworkKind::Arcp, |m| self.write_fields(m))
    }
}

config_struct! {
    /// The config of an NCP(TLR+MP) (`docs/contract.md#ncp-and-the-random-forest`):
    /// a classifier on AtteNet's light probabilities and IA-TCNN's G.
    pub struct NcpConfig, read as NcpRead {
        /// Width of the hidden layer (default 256).
        hidden: usize = size(Some(256));
        /// Cross iff P(cross) >= threshold (default 0.5).
        threshold: f32 = unit_f32(0.5);
        /// Free text on the training data (default empty).
        trained_on: String = string("");
        /// The motion stream (required).
        tcnn: IaTcnnConfig = required_sub_config(IaTcnnConfig::from_json);
        /// The light stream (required).
        attenet: AttenetConfig = required_sub_config(AttenetConfig::from_json);
    }
}

impl NcpConfig {
    /// Reads an NCP config and both sub-network configs, recording every
    /// problem (sub-config problems prefixed with `tcnn:` / `attenet:`).
    pub fn from_json(obj: &Map<String, Value>, problems: &mut Problems) -> Option<NcpConfig> {
        let mut f = Fields::network_config(obj, problems, NetworkKind::Ncp, Self::FIELD_KEYS);
        let read = Self::read_fields(&mut f);
        f.finish(read.build())
    }

    /// The config as JSON, every field explicit.
    pub fn to_json(&self) -> Map<String, Value> {
        network_json(NetworkKind::Ncp, |m| self.write_fields(m))
    }
}

/// The only forest feature layout this build computes.
pub const FEATURE_VERSION: u64 = 1;

/// Most light classes a feature vector holds (AtteNet's own limit).
pub const MAX_LIGHT_CLASSES: usize = 16;

/// The feature config's defaults (`docs/contract.md#config`, `forest`).
const DEFAULT_OBJECTS: usize = 8;
const DEFAULT_HORIZON: f32 = 10.0;
const DEFAULT_MARGIN: f32 = 1.5;
const DEFAULT_LIGHT_CLASSES: usize = 4;

config_struct! {
    /// What the forest's feature vector is computed from
    /// (`docs/contract.md#forest-features`).
    #[derive(Copy)]
    pub struct FeatureConfig, read as FeatureRead {
        /// Objects described, M (default 8).
        objects: usize = count(DEFAULT_OBJECTS);
        /// Cap on the corridor entry and exit times, seconds (default 10).
        horizon: f32 = positive_f32(DEFAULT_HORIZON);
        /// Growth of the corridor on every side for those times, metres
        /// (default 1.5).
        margin: f32 = non_negative_f32(DEFAULT_MARGIN);
        /// Light probabilities in the vector, L (default 4; 0 for no light).
        light_classes: usize = count_at_most(DEFAULT_LIGHT_CLASSES, MAX_LIGHT_CLASSES);
        /// The crossing corridor in the robot frame (default
        /// [`Corridor::default`]).
        corridor: Corridor = corridor(Corridor::default());
    }
}

impl Default for FeatureConfig {
    fn default() -> Self {
        FeatureConfig {
            objects: DEFAULT_OBJECTS,
            horizon: DEFAULT_HORIZON,
            margin: DEFAULT_MARGIN,
            corridor: Corridor::default(),
            light_classes: DEFAULT_LIGHT_CLASSES,
        }
    }
}

impl FeatureConfig {
    /// Reads a feature config, recording every problem.
    pub fn from_json(obj: &Map<String, Value>, problems: &mut Problems) -> Option<FeatureConfig> {
        let mut f = Fields::new(obj, problems);
        f.feature_version();
        f.unknown(&["version"], Self::FIELD_KEYS);
        let read = Self::read_fields(&mut f);
        f.finish(read.build())
    }

    /// The config as JSON, every field explicit, with `"version": 1`.
    pub fn to_json(&self) -> Map<String, Value> {
        let mut m = Map::new();
        m.insert("version".into(), FEATURE_VERSION.into());
        self.write_fields(&mut m);
        m
    }
}

config_struct! {
    /// The config of a random forest over [`FeatureConfig`]'s features.
    pub struct ForestConfig, read as ForestRead {
        /// Number of trees T (required).
        trees: usize = size(None);
        /// Cross iff P(cross) >= threshold (default 0.5).
        threshold: f32 = unit_f32(0.5);
        /// Free text on the training data (default empty).
        trained_on: String = string("");
        /// How the feature vector is computed (required).
        features: FeatureConfig = required_sub_config(FeatureConfig::from_json);
    }
}

impl ForestConfig {
    /// Reads a forest config, recording every problem (feature-config
    /// problems prefixed with `features:`).
    pub fn from_json(obj: &Map<String, Value>, problems: &mut Problems) -> Option<ForestConfig> {
        let mut f = Fields::network_config(obj, problems, NetworkKind::Forest, Self::FIELD_KEYS);
        let read = Self::read_fields(&mut f);
        f.finish(read.build())
    }

    /// The config as JSON, every field explicit.
    pub fn to_json(&self) -> Map<String, Value> {
        network_json(NetworkKind::Forest, |m| self.write_fields(m))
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
        match NetworkKind::of(obj) {
            Some(NetworkKind::IaTcnn) => {
                IaTcnnConfig::from_json(obj, problems).map(NetworkConfig::IaTcnn)
            }
            Some(NetworkKind::Attenet) => {
                AttenetConfig::from_json(obj, problems).map(NetworkConfig::Attenet)
            }
            Some(NetworkKind::Arcp) => {
                ArcpConfig::from_json(obj, problems).map(NetworkConfig::Arcp)
            }
            Some(NetworkKind::Ncp) => NcpConfig::from_json(obj, problems).map(NetworkConfig::Ncp),
            Some(NetworkKind::Forest) => {
                ForestConfig::from_json(obj, problems).map(NetworkConfig::Forest)
            }
            None => {
                // No network this build loads: say why (missing, not a
                // string, unknown), with the format_version's problem if any.
                let mut f = Fields::new(obj, problems);
                f.format_version();
                f.network(None);
                None
            }
        }
    }

    /// The network the config is of.
    pub fn kind(&self) -> NetworkKind {
        match self {
            NetworkConfig::IaTcnn(_) => NetworkKind::IaTcnn,
            NetworkConfig::Attenet(_) => NetworkKind::Attenet,
            NetworkConfig::Arcp(_) => NetworkKind::Arcp,
            NetworkConfig::Ncp(_) => NetworkKind::Ncp,
            NetworkConfig::Forest(_) => NetworkKind::Forest,
        }
    }

    /// The `network` name of the config.
    pub fn network_name(&self) -> &'static str {
        self.kind().name()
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

impl<'a> Fields<'a> {
    fn new(obj: &'a Map<String, Value>, problems: &'a mut Problems) -> Self {
        Fields {
            obj,
            problems,
            failed: false,
        }
    }

    /// Starts reading the config of a `kind` network whose own keys are
    /// `keys`: checks `format_version`, `network` and that no other key is
    /// there.
    fn network_config(
        obj: &'a Map<String, Value>,
        problems: &'a mut Problems,
        kind: NetworkKind,
        keys: &[&str],
    ) -> Self {
        let mut f = Fields::new(obj, problems);
        f.format_version();
        f.network(Some(kind));
        f.unknown(&NETWORK_HEADER_KEYS, keys);
        f
    }

    /// The config read, or `None` if any problem was recorded.
    fn finish<T>(self, read: Option<T>) -> Option<T> {
        if self.failed { None } else { read }
    }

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

    /// Checks `network`: one of this build's networks and, when `expected`
    /// is given, that one.
    fn network(&mut self, expected: Option<NetworkKind>) {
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
        let name = name.clone();
        match (NetworkKind::from_name(&name), expected) {
            (Some(kind), Some(expected)) if kind != expected => {
                let expected = expected.name();
                self.fail(format!(
                    "config field network: expected {expected:?}, got {name:?}"
                ));
            }
            (Some(_), _) => {}
            (None, _) => {
                let known: Vec<&str> = NetworkKind::ALL.iter().map(|k| k.name()).collect();
                self.fail(format!(
                    "config field network: unknown network {name:?} (known: {})",
                    known.join(", ")
                ));
            }
        }
    }

    /// The forest feature layout's `version`.
    fn feature_version(&mut self) {
        match self.value("version", true) {
            None => {}
            Some(Value::Number(n)) if n.as_u64() == Some(FEATURE_VERSION) => {}
            Some(v) => {
                let shown = shown(v);
                self.fail(format!(
                    "config field version: unknown feature version {shown} (this build computes {FEATURE_VERSION})"
                ));
            }
        }
    }

    /// Every key that is neither in `header` nor in `fields` is a problem.
    fn unknown(&mut self, header: &[&str], fields: &[&str]) {
        let obj = self.obj;
        for key in obj.keys() {
            if !header.contains(&key.as_str()) && !fields.contains(&key.as_str()) {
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

    /// A count in `0..=max`.
    fn count_at_most(&mut self, key: &str, default: usize, max: usize) -> Option<usize> {
        let n = self.count(key, default);
        if n.is_some_and(|n| n > max) {
            self.fail(format!("config field {key}: at most {max}"));
        }
        n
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

    /// A finite f32 > 0, or `None` when absent: "not stated", not a default.
    fn optional_positive_f32(&mut self, key: &str) -> Option<Option<f32>> {
        if self.obj.contains_key(key) {
            self.positive_f32(key, 1.0).map(Some)
        } else {
            Some(None)
        }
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

    /// A nested config that must be there; its problems are prefixed with
    /// `key`.
    fn required_sub_config<T>(
        &mut self,
        key: &str,
        parse: fn(&Map<String, Value>, &mut Problems) -> Option<T>,
    ) -> Option<T> {
        self.sub_config(key, Some(true), "", parse).flatten()
    }

    /// The crossing corridor: an object of `x_min`, `x_max`, `y_min`,
    /// `y_max`, all finite, each min below its max.
    fn corridor(&mut self, key: &str, default: Corridor) -> Option<Corridor> {
        let obj = self.obj;
        let c = match obj.get(key) {
            None => return Some(default),
            Some(Value::Object(c)) => c,
            Some(v) => {
                let kind = json_kind(v);
                self.fail(format!(
                    "config field {key}: expected an object, got {kind}"
                ));
                return None;
            }
        };
        let mut inner = Fields::new(c, &mut *self.problems);
        inner.unknown(&[], &["x_min", "x_max", "y_min", "y_max"]);
        let mut bound = |bound_key: &str| -> Option<f32> {
            let v = inner.value(bound_key, true)?;
            let x = v.as_f64().map(|x| x as f32).filter(|x| x.is_finite());
            if x.is_none() {
                let shown = shown(v);
                inner.fail(format!(
                    "config field {key}.{bound_key}: expected a finite number, got {shown}"
                ));
            }
            x
        };
        let (x_min, x_max) = (bound("x_min"), bound("x_max"));
        let (y_min, y_max) = (bound("y_min"), bound("y_max"));
        let mut corridor = None;
        if let (Some(x_min), Some(x_max), Some(y_min), Some(y_max)) = (x_min, x_max, y_min, y_max) {
            if x_min < x_max && y_min < y_max {
                corridor = Some(Corridor {
                    x_min,
                    x_max,
                    y_min,
                    y_max,
                });
            } else {
                inner.fail(format!(
                    "config field {key}: needs x_min < x_max and y_min < y_max"
                ));
            }
        }
        let failed = inner.failed;
        self.failed |= failed;
        corridor
    }

    /// One of `T`'s config names; required when `default` is None.
    fn choice<T: ConfigName>(&mut self, key: &str, default: Option<T>) -> Option<T> {
        let options = T::NAMES;
        let Some(v) = self.value(key, default.is_none()) else {
            return default;
        };
        let allowed = options
            .iter()
            .map(|&o| format!("{:?}", o.config_name()))
            .collect::<Vec<_>>()
            .join(", ");
        let Value::String(s) = v else {
            let shown = shown(v);
            self.fail(format!(
                "config field {key}: expected one of {allowed}, got {shown}"
            ));
            return None;
        };
        if let Some(&o) = options.iter().find(|&&o| o.config_name() == s) {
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
        assert_eq!(
            json.len(),
            NETWORK_HEADER_KEYS.len() + IaTcnnConfig::FIELD_KEYS.len()
        );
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
