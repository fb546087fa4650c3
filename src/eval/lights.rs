//! Traffic-light evaluation on the Udacity / MIT photos (data README,
//! section 2): the data set and its splits, the report of one model on one
//! split (accuracy, per-class precision and recall, the confusion matrix,
//! red read as green, one-vs-rest precision-recall curves), the colour-rule
//! baseline of record ([`ColorRule`]) and the robustness perturbations
//! ([`Perturbation`]).
//!
//! # Data and splits
//! `<root>/<folder>/<class>/<photo>.jpg`, folder `training` or `test`, class
//! `red`, `yellow` or `green` (the label is the folder). The test split is
//! `test`. The validation split is held out of `training` by the rule the
//! trainer shares: within each class folder, the photo file names sorted by
//! byte order; index `i` (0-based) is val iff `i % 5 == 0`
//! ([`VAL_EVERY`]), else train. On the shipped data that is red 145,
//! yellow 7, green 86 for val and 578 / 28 / 343 for train.
//!
//! # Scoring
//! A model gives every photo one probability per model class; the
//! prediction is the most probable class (the first of ties). Data labels
//! are matched to model classes by name; a photo whose class the model does
//! not have is always wrong, and that class joins the confusion matrix
//! after the model's classes. Red read as green is the error that sends the
//! robot into traffic: it is counted on its own.
//!
//! # The colour rule
//! The baseline lives here, not in [`crate::nets::baselines`]: it is a
//! baseline of this evaluation only (the robot's light state comes from
//! AtteNet), and it reads the raw photo, not a network input.

use std::path::{Path, PathBuf};

use crate::error::{Error, Result};
use crate::io::image::{Rgb, decode_bytes, decode_file};
use crate::kernels::ThreadPool;
use crate::nets::attenet::Attenet;

/// A photo of `training` is in the val split iff its index in its class
/// folder (file names in byte order) is a multiple of this.
pub const VAL_EVERY: usize = 5;

/// Where the photos come from, for the error when they are absent.
pub const WHERE_TO_GET: &str = "the traffic-light photos are not shipped with streetcross: \
    they are traffic_light_images/ of github.com/udacity/iSDC-P5-traffic-light-classifier-starter-code \
    (CC BY-SA 4.0, images of the MIT self-driving-car course) -> \
    <DIR>/{training,test}/{red,yellow,green}/*.jpg; then pass --data DIR \
    (the project keeps them in ../shared/data/traffic_lights/udacity_mit)";

/// The lit lamp of a photo: the data's classes, in the data README's order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Lamp {
    /// Stop.
    Red,
    /// About to turn red.
    Yellow,
    /// Go.
    Green,
}

impl Lamp {
    /// Every class, in folder order.
    pub const ALL: [Lamp; 3] = [Lamp::Red, Lamp::Yellow, Lamp::Green];

    /// The class folder's name, also the class name a model must use.
    pub fn name(self) -> &'static str {
        match self {
            Lamp::Red => "red",
            Lamp::Yellow => "yellow",
            Lamp::Green => "green",
        }
    }

    /// The class of a folder name.
    pub fn from_name(name: &str) -> Option<Lamp> {
        Lamp::ALL.into_iter().find(|l| l.name() == name)
    }
}

/// One of the three evaluation splits.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LightSplit {
    /// `training` without the val photos.
    Train,
    /// Every fifth photo of each `training` class folder ([module docs](self)).
    Val,
    /// The `test` folder.
    Test,
}

impl LightSplit {
    /// Every split.
    pub const ALL: [LightSplit; 3] = [LightSplit::Train, LightSplit::Val, LightSplit::Test];

    /// `train`, `val` or `test`.
    pub fn name(self) -> &'static str {
        match self {
            LightSplit::Train => "train",
            LightSplit::Val => "val",
            LightSplit::Test => "test",
        }
    }

    /// The split of a name.
    pub fn from_name(name: &str) -> Option<LightSplit> {
        LightSplit::ALL.into_iter().find(|s| s.name() == name)
    }

    /// The data folder the split's photos are in.
    pub fn folder(self) -> &'static str {
        match self {
            LightSplit::Train | LightSplit::Val => "training",
            LightSplit::Test => "test",
        }
    }

    /// Whether the photo at `index` of a sorted class folder belongs here.
    pub fn holds(self, index: usize) -> bool {
        match self {
            LightSplit::Train => !index.is_multiple_of(VAL_EVERY),
            LightSplit::Val => index.is_multiple_of(VAL_EVERY),
            LightSplit::Test => true,
        }
    }
}

impl std::fmt::Display for LightSplit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// One labelled photo of a split.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LightPhoto {
    /// The image file.
    pub path: PathBuf,
    /// Its class (the folder it is in).
    pub label: Lamp,
}

/// Whether a file name is a photo (`.jpg`, `.jpeg` or `.png`, any case):
/// the data folders may hold other files (`.DS_Store`).
fn is_photo(name: &Path) -> bool {
    name.extension().and_then(|e| e.to_str()).is_some_and(|e| {
        ["jpg", "jpeg", "png"]
            .iter()
            .any(|x| e.eq_ignore_ascii_case(x))
    })
}

/// Checks that `root` holds the data set (both folders, every class), with
/// an error that says where to get it.
pub fn locate(root: &Path) -> Result<()> {
    if !root.is_dir() {
        return Err(Error::invalid(
            root.display().to_string(),
            format!("no such folder; {WHERE_TO_GET}"),
        ));
    }
    let missing: Vec<String> = ["training", "test"]
        .iter()
        .flat_map(|f| Lamp::ALL.map(|l| root.join(f).join(l.name())))
        .filter(|d| !d.is_dir())
        .map(|d| d.display().to_string())
        .collect();
    if missing.is_empty() {
        return Ok(());
    }
    Err(Error::invalid(
        root.display().to_string(),
        format!(
            "traffic-light photos not found here (no {}); {WHERE_TO_GET}",
            missing.join(", ")
        ),
    ))
}

/// The photos of a split, class by class ([`Lamp::ALL`] order), each class
/// by file name in byte order ([module docs](self)).
pub fn list_photos(root: &Path, split: LightSplit) -> Result<Vec<LightPhoto>> {
    locate(root)?;
    let mut photos = Vec::new();
    for label in Lamp::ALL {
        let dir = root.join(split.folder()).join(label.name());
        let mut names = Vec::new();
        for entry in std::fs::read_dir(&dir).map_err(|e| Error::io(&dir, e))? {
            let entry = entry.map_err(|e| Error::io(&dir, e))?;
            let name = PathBuf::from(entry.file_name());
            if is_photo(&name) {
                names.push(name);
            }
        }
        names.sort_by(|a, b| {
            a.as_os_str()
                .as_encoded_bytes()
                .cmp(b.as_os_str().as_encoded_bytes())
        });
        photos.extend(
            names
                .into_iter()
                .enumerate()
                .filter(|(i, _)| split.holds(*i))
                .map(|(_, n)| LightPhoto {
                    path: dir.join(n),
                    label,
                }),
        );
    }
    if photos.is_empty() {
        return Err(Error::invalid(
            root.join(split.folder()).display().to_string(),
            format!("the {split} split holds no photo (.jpg, .jpeg or .png)"),
        ));
    }
    Ok(photos)
}

// ---------------------------------------------------------------------------
// The colour rule

/// The colour-rule baseline of record: per photo, the lamp whose colour
/// shows in its own vertical third.
///
/// Every pixel is taken to HSV (hue in degrees, saturation and value in
/// [0, 1], as `colorsys`). A pixel is *lit* if its value is at least
/// `min_value`. A lit pixel votes for the hue band it falls in, with weight
/// `saturation * value`, but only when it sits in that lamp's third of the
/// photo's height (row `r` of `h` is in third `min(3r / h, 2)`):
/// - red: hue below `red_below` or from `red_from`, top third;
/// - yellow: hue in `[red_below, yellow_below)`, middle third;
/// - green: hue in `[green_from, green_below)`, bottom third.
///
/// The scores are the three sums divided by their total (so they sum to 1
/// and give precision-recall curves); a photo with no vote scores 1/3 each,
/// and a tie goes to red, the safe reading.
///
/// The defaults were picked by accuracy on the train split only (a small
/// grid over the value and saturation floors, the band edges and the
/// weight of a vote outside its third: 0, 0.1, 0.3, 0.6, 1; 0 was best):
/// 99.2 % there. They were never tuned on val or test.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ColorRule {
    /// Smallest value (max of R, G, B over 255) of a lit pixel.
    pub min_value: f32,
    /// Red hues are below this (degrees) ...
    pub red_below: f32,
    /// ... or at least this.
    pub red_from: f32,
    /// Yellow hues run from `red_below` up to this.
    pub yellow_below: f32,
    /// Green hues (green to cyan: these lamps are blue-green) run from this ...
    pub green_from: f32,
    /// ... up to this.
    pub green_below: f32,
}

impl Default for ColorRule {
    fn default() -> Self {
        ColorRule {
            min_value: 0.3,
            red_below: 10.0,
            red_from: 330.0,
            yellow_below: 60.0,
            green_from: 100.0,
            green_below: 200.0,
        }
    }
}

/// `(hue degrees in [0, 360), saturation, value)` of an RGB pixel in
/// 0..=255, as Python's `colorsys.rgb_to_hsv`.
pub fn hsv(rgb: [f32; 3]) -> (f32, f32, f32) {
    let [r, g, b] = rgb.map(|c| c / 255.0);
    let max = r.max(g).max(b);
    let min = r.min(g).min(b);
    let d = max - min;
    if d <= 0.0 {
        return (0.0, 0.0, max);
    }
    let sextant = if max == r {
        ((g - b) / d).rem_euclid(6.0)
    } else if max == g {
        (b - r) / d + 2.0
    } else {
        (r - g) / d + 4.0
    };
    (sextant * 60.0, d / max, max)
}

impl ColorRule {
    /// The classes of [`scores`](Self::scores), in order.
    pub const CLASSES: [Lamp; 3] = [Lamp::Red, Lamp::Yellow, Lamp::Green];

    /// The band a hue votes for, as an index into [`CLASSES`](Self::CLASSES).
    fn band(&self, hue: f32) -> Option<usize> {
        if hue < self.red_below || hue >= self.red_from {
            Some(0)
        } else if hue < self.yellow_below {
            Some(1)
        } else if hue >= self.green_from && hue < self.green_below {
            Some(2)
        } else {
            None
        }
    }

    /// Red, yellow and green scores of a raw photo, summing to 1.
    pub fn scores(&self, img: &Rgb) -> [f32; 3] {
        let mut votes = [0.0f64; 3];
        let h = img.height.max(1);
        for (row, line) in img.data.chunks_exact(img.width.max(1) * 3).enumerate() {
            let third = (row * 3 / h).min(2);
            for px in line.chunks_exact(3) {
                let (hue, s, v) = hsv([px[0], px[1], px[2]]);
                if v < self.min_value {
                    continue;
                }
                if self.band(hue) == Some(third) {
                    votes[third] += f64::from(s * v);
                }
            }
        }
        let total: f64 = votes.iter().sum();
        if total > 0.0 {
            votes.map(|x| (x / total) as f32)
        } else {
            [1.0 / 3.0; 3]
        }
    }
}

// ---------------------------------------------------------------------------
// Perturbations

/// Gaussian blur sigma as a share of the photo's shorter side (4 %: 0.7 px
/// on the narrowest photo, 17 px wide, 4.4 px on the widest, 111 px).
pub const BLUR_SIGMA_SHARE: f32 = 0.04;
/// Gain of `dark`.
pub const DARK_GAIN: f32 = 0.5;
/// Gain of `bright` (values clipped at 255).
pub const BRIGHT_GAIN: f32 = 1.5;
/// JPEG quality of `jpeg30`.
pub const JPEG_QUALITY: u8 = 30;
/// Rotation of `rotate10`, degrees (counter-clockwise on screen).
pub const ROTATE_DEGREES: f32 = 10.0;
/// Shift of `offcentre`, as a share of the width and of the height.
pub const OFFCENTRE_SHARE: f32 = 0.10;

/// A deterministic change of the decoded photo before the model sees it,
/// for the robustness table.
///
/// Geometric ones (`rotate10`, `offcentre`) sample bilinearly and fill what
/// falls outside the photo with the nearest border pixel, so no colour
/// that is not in the photo (a black or mean-grey frame) is added.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Perturbation {
    /// The photo as decoded.
    Clean,
    /// Gaussian blur, sigma [`BLUR_SIGMA_SHARE`] of the shorter side.
    Blur,
    /// Every value times [`DARK_GAIN`].
    Dark,
    /// Every value times [`BRIGHT_GAIN`], clipped at 255.
    Bright,
    /// Encoded as JPEG at quality [`JPEG_QUALITY`] and decoded again.
    Jpeg30,
    /// Turned [`ROTATE_DEGREES`] counter-clockwise about the centre.
    Rotate10,
    /// A crop of the same size shifted by [`OFFCENTRE_SHARE`] of the width
    /// and of the height, so the light is off centre; the direction
    /// (right/left, down/up) cycles with the photo's index in its split:
    /// 0 right-down, 1 left-down, 2 right-up, 3 left-up.
    Offcentre,
}

impl Perturbation {
    /// Every perturbation, clean first (the robustness table's rows).
    pub const ALL: [Perturbation; 7] = [
        Perturbation::Clean,
        Perturbation::Blur,
        Perturbation::Dark,
        Perturbation::Bright,
        Perturbation::Jpeg30,
        Perturbation::Rotate10,
        Perturbation::Offcentre,
    ];

    /// `clean`, `blur`, `dark`, `bright`, `jpeg30`, `rotate10`, `offcentre`.
    pub fn name(self) -> &'static str {
        match self {
            Perturbation::Clean => "clean",
            Perturbation::Blur => "blur",
            Perturbation::Dark => "dark",
            Perturbation::Bright => "bright",
            Perturbation::Jpeg30 => "jpeg30",
            Perturbation::Rotate10 => "rotate10",
            Perturbation::Offcentre => "offcentre",
        }
    }

    /// The perturbation of a name.
    pub fn from_name(name: &str) -> Option<Perturbation> {
        Perturbation::ALL.into_iter().find(|p| p.name() == name)
    }

    /// Applies the perturbation to photo number `index` of its split (only
    /// `offcentre` reads the index).
    pub fn apply(self, img: Rgb, index: usize) -> Result<Rgb> {
        check_image(&img)?;
        Ok(match self {
            Perturbation::Clean => img,
            Perturbation::Blur => {
                let side = img.width.min(img.height) as f32;
                gaussian_blur(&img, BLUR_SIGMA_SHARE * side)
            }
            Perturbation::Dark => scale_values(img, DARK_GAIN),
            Perturbation::Bright => scale_values(img, BRIGHT_GAIN),
            Perturbation::Jpeg30 => jpeg_roundtrip(&img, JPEG_QUALITY)?,
            Perturbation::Rotate10 => rotate(&img, ROTATE_DEGREES),
            Perturbation::Offcentre => {
                let right = index.is_multiple_of(2);
                let down = index % 4 < 2;
                let sign = |b: bool| if b { 1.0 } else { -1.0 };
                let dx = sign(right) * OFFCENTRE_SHARE * img.width as f32;
                let dy = sign(down) * OFFCENTRE_SHARE * img.height as f32;
                shift(&img, dx, dy)
            }
        })
    }
}

impl std::fmt::Display for Perturbation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Refuses an image whose data does not match its size.
fn check_image(img: &Rgb) -> Result<()> {
    let need = img
        .width
        .checked_mul(img.height)
        .and_then(|n| n.checked_mul(3));
    if img.width == 0 || img.height == 0 || need != Some(img.data.len()) {
        return Err(Error::invalid(
            "image",
            format!(
                "{} x {} with {} values: not a non-empty RGB image",
                img.width,
                img.height,
                img.data.len()
            ),
        ));
    }
    Ok(())
}

/// Every value times `gain`, clipped to 0..=255.
pub fn scale_values(mut img: Rgb, gain: f32) -> Rgb {
    img.data
        .iter_mut()
        .for_each(|v| *v = (*v * gain).clamp(0.0, 255.0));
    img
}

/// Separable Gaussian blur with standard deviation `sigma` pixels (taps
/// out to `ceil(3 sigma)`, at least 1, normalised), borders replicated.
pub fn gaussian_blur(img: &Rgb, sigma: f32) -> Rgb {
    let sigma = sigma.max(1e-3);
    let radius = (3.0 * sigma).ceil().max(1.0) as isize;
    let mut taps: Vec<f32> = (-radius..=radius)
        .map(|i| (-(i * i) as f32 / (2.0 * sigma * sigma)).exp())
        .collect();
    let total: f32 = taps.iter().sum();
    taps.iter_mut().for_each(|t| *t /= total);
    let (w, h) = (img.width, img.height);
    let clamp = |i: isize, n: usize| i.clamp(0, n as isize - 1) as usize;
    let mut across = vec![0.0f32; img.data.len()];
    for y in 0..h {
        for x in 0..w {
            let mut acc = [0.0f32; 3];
            for (k, &t) in taps.iter().enumerate() {
                let sx = clamp(x as isize + k as isize - radius, w);
                let src = &img.data[(y * w + sx) * 3..][..3];
                acc.iter_mut().zip(src).for_each(|(a, &v)| *a += t * v);
            }
            across[(y * w + x) * 3..][..3].copy_from_slice(&acc);
        }
    }
    let mut data = vec![0.0f32; img.data.len()];
    for y in 0..h {
        for x in 0..w {
            let mut acc = [0.0f32; 3];
            for (k, &t) in taps.iter().enumerate() {
                let sy = clamp(y as isize + k as isize - radius, h);
                let src = &across[(sy * w + x) * 3..][..3];
                acc.iter_mut().zip(src).for_each(|(a, &v)| *a += t * v);
            }
            data[(y * w + x) * 3..][..3].copy_from_slice(&acc);
        }
    }
    Rgb {
        width: w,
        height: h,
        data,
    }
}

/// The image as 8-bit JPEG at `quality` (1..=100), decoded again.
pub fn jpeg_roundtrip(img: &Rgb, quality: u8) -> Result<Rgb> {
    let bytes: Vec<u8> = img
        .data
        .iter()
        .map(|v| v.round().clamp(0.0, 255.0) as u8)
        .collect();
    let mut encoded = Vec::new();
    let (w, h) = (
        u32::try_from(img.width).map_err(|_| Error::invalid("jpeg", "image too wide"))?,
        u32::try_from(img.height).map_err(|_| Error::invalid("jpeg", "image too tall"))?,
    );
    image::ImageEncoder::write_image(
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut encoded, quality),
        &bytes,
        w,
        h,
        image::ExtendedColorType::Rgb8,
    )
    .map_err(|e| Error::invalid("jpeg", format!("encoding at quality {quality} failed: {e}")))?;
    decode_bytes(&encoded, "re-encoded JPEG")
}

/// A new image of the same size whose pixel `(x, y)` is `img` sampled
/// bilinearly at `source(x, y)` (pixel centres at integers); points outside
/// take the nearest border pixel.
fn warp(img: &Rgb, source: impl Fn(f32, f32) -> (f32, f32)) -> Rgb {
    let (w, h) = (img.width, img.height);
    let mut data = Vec::with_capacity(img.data.len());
    let px = |x: usize, y: usize| &img.data[(y * w + x) * 3..][..3];
    for y in 0..h {
        for x in 0..w {
            let (sx, sy) = source(x as f32, y as f32);
            let sx = sx.clamp(0.0, (w - 1) as f32);
            let sy = sy.clamp(0.0, (h - 1) as f32);
            let (x0, y0) = (sx.floor() as usize, sy.floor() as usize);
            let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
            let (fx, fy) = (sx - x0 as f32, sy - y0 as f32);
            let (a, b, c, d) = (px(x0, y0), px(x1, y0), px(x0, y1), px(x1, y1));
            for k in 0..3 {
                let top = a[k] + (b[k] - a[k]) * fx;
                let bottom = c[k] + (d[k] - c[k]) * fx;
                data.push(top + (bottom - top) * fy);
            }
        }
    }
    Rgb {
        width: w,
        height: h,
        data,
    }
}

/// The image turned `degrees` counter-clockwise (on screen, rows going
/// down) about its centre, same size, bilinear, border pixels outside.
pub fn rotate(img: &Rgb, degrees: f32) -> Rgb {
    let (sin, cos) = degrees.to_radians().sin_cos();
    let cx = (img.width as f32 - 1.0) / 2.0;
    let cy = (img.height as f32 - 1.0) / 2.0;
    // The inverse map: where each output pixel comes from.
    warp(img, |x, y| {
        let (dx, dy) = (x - cx, y - cy);
        (cx + dx * cos - dy * sin, cy + dx * sin + dy * cos)
    })
}

/// The crop of the same size whose origin is moved by `(dx, dy)` pixels:
/// output `(x, y)` is input `(x + dx, y + dy)`, so the content moves by
/// `(-dx, -dy)`; bilinear, border pixels outside.
pub fn shift(img: &Rgb, dx: f32, dy: f32) -> Rgb {
    warp(img, |x, y| (x + dx, y + dy))
}

// ---------------------------------------------------------------------------
// The report

/// One photo's outcome.
#[derive(Clone, Debug, PartialEq)]
pub struct PhotoResult {
    /// The image file.
    pub photo: PathBuf,
    /// The true class name.
    pub label: String,
    /// Index into [`LightsReport::model_classes`] of the most probable class.
    pub predicted: usize,
    /// One probability per model class.
    pub probs: Vec<f32>,
}

/// Figures of one class.
#[derive(Clone, Debug, PartialEq)]
pub struct ClassMetrics {
    /// Class name.
    pub class: String,
    /// Photos of this class.
    pub support: usize,
    /// Photos predicted as this class.
    pub predicted: usize,
    /// Share of the photos predicted as this class that are of it; `None`
    /// when none was predicted as it.
    pub precision: Option<f64>,
    /// Share of this class's photos predicted as it; `None` without any.
    pub recall: Option<f64>,
    /// Average precision of its one-vs-rest curve ([`PrCurve`]); `None`
    /// when the model lacks the class or the data has none of it.
    pub average_precision: Option<f64>,
}

/// One point of a precision-recall curve: predicting the class for every
/// photo whose probability is at least `threshold`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PrPoint {
    /// The probability threshold.
    pub threshold: f32,
    /// Precision at the threshold.
    pub precision: f64,
    /// Recall at the threshold.
    pub recall: f64,
}

/// A one-vs-rest precision-recall curve of one model class: one point per
/// distinct probability, thresholds decreasing, so recall rises to 1 and
/// the last point's precision is the class's share of the photos.
#[derive(Clone, Debug, PartialEq)]
pub struct PrCurve {
    /// Class name.
    pub class: String,
    /// The points, highest threshold first.
    pub points: Vec<PrPoint>,
    /// `sum (R_n - R_{n-1}) P_n` over the points, `R_0 = 0` (the step
    /// integral scikit-learn's `average_precision_score` computes).
    pub average_precision: f64,
}

/// The evaluation of one model on one split.
#[derive(Clone, Debug, PartialEq)]
pub struct LightsReport {
    /// The model's classes, in its output order.
    pub model_classes: Vec<String>,
    /// The confusion matrix's classes: the model's, then the data's classes
    /// the model lacks (in order of first appearance).
    pub classes: Vec<String>,
    /// `confusion[t][p]`: photos of class `classes[t]` predicted as
    /// `classes[p]` (true x predicted).
    pub confusion: Vec<Vec<usize>>,
    /// Share of the photos predicted as their own class.
    pub accuracy: f64,
    /// One entry per class of [`classes`](Self::classes).
    pub per_class: Vec<ClassMetrics>,
    /// Red photos predicted as green: the dangerous error.
    pub red_as_green: usize,
    /// Red photos.
    pub red_photos: usize,
    /// One curve per model class the data has photos of.
    pub pr_curves: Vec<PrCurve>,
    /// Every photo, in evaluation order.
    pub photos: Vec<PhotoResult>,
}

impl LightsReport {
    /// The report of the per-photo probabilities `(photo, label, probs)`,
    /// `probs` one per model class (finite). Fails without photos or on a
    /// probability row of the wrong length.
    pub fn new(
        model_classes: &[String],
        photos: impl IntoIterator<Item = (PathBuf, String, Vec<f32>)>,
    ) -> Result<LightsReport> {
        let mut results = Vec::new();
        for (photo, label, probs) in photos {
            if probs.len() != model_classes.len() {
                return Err(Error::invalid(
                    photo.display().to_string(),
                    format!(
                        "{} probabilities for {} model classes",
                        probs.len(),
                        model_classes.len()
                    ),
                ));
            }
            if let Some(p) = probs.iter().find(|p| !p.is_finite()) {
                return Err(Error::invalid(
                    photo.display().to_string(),
                    format!("probability {p} is not finite"),
                ));
            }
            let predicted =
                (0..probs.len()).fold(0, |b, i| if probs[i] > probs[b] { i } else { b });
            results.push(PhotoResult {
                photo,
                label,
                predicted,
                probs,
            });
        }
        if results.is_empty() || model_classes.is_empty() {
            return Err(Error::invalid(
                "lights evaluation",
                "nothing to evaluate: no photo or no model class",
            ));
        }
        let mut classes = model_classes.to_vec();
        for r in &results {
            if !classes.contains(&r.label) {
                classes.push(r.label.clone());
            }
        }
        let index = |name: &str| classes.iter().position(|c| c == name).unwrap_or(0);
        let n = classes.len();
        let mut confusion = vec![vec![0usize; n]; n];
        for r in &results {
            // Model class p is classes[p]: the model's come first.
            confusion[index(&r.label)][r.predicted] += 1;
        }
        let correct: usize = (0..n).map(|i| confusion[i][i]).sum();
        let accuracy = correct as f64 / results.len() as f64;
        let pr_curves: Vec<PrCurve> = model_classes
            .iter()
            .enumerate()
            .filter_map(|(k, class)| pr_curve(class, &results, k))
            .collect();
        let per_class = classes
            .iter()
            .enumerate()
            .map(|(i, class)| {
                let support: usize = confusion[i].iter().sum();
                let predicted: usize = confusion.iter().map(|row| row[i]).sum();
                let tp = confusion[i][i] as f64;
                ClassMetrics {
                    class: class.clone(),
                    support,
                    predicted,
                    precision: (predicted > 0).then(|| tp / predicted as f64),
                    recall: (support > 0).then(|| tp / support as f64),
                    average_precision: pr_curves
                        .iter()
                        .find(|c| &c.class == class)
                        .map(|c| c.average_precision),
                }
            })
            .collect();
        let red = Lamp::Red.name();
        let green = model_classes.iter().position(|c| c == Lamp::Green.name());
        let red_photos = results.iter().filter(|r| r.label == red).count();
        let red_as_green = results
            .iter()
            .filter(|r| r.label == red && Some(r.predicted) == green)
            .count();
        Ok(LightsReport {
            model_classes: model_classes.to_vec(),
            classes,
            confusion,
            accuracy,
            per_class,
            red_as_green,
            red_photos,
            pr_curves,
            photos: results,
        })
    }

    /// Share of the red photos read as green; `None` without red photos.
    pub fn red_as_green_share(&self) -> Option<f64> {
        (self.red_photos > 0).then(|| self.red_as_green as f64 / self.red_photos as f64)
    }

    /// The figures of a class, by name.
    pub fn class(&self, name: &str) -> Option<&ClassMetrics> {
        self.per_class.iter().find(|c| c.class == name)
    }
}

/// The one-vs-rest curve of model class `k` (named `class`); `None` when
/// no photo is of the class.
fn pr_curve(class: &str, photos: &[PhotoResult], k: usize) -> Option<PrCurve> {
    let positives = photos.iter().filter(|p| p.label == class).count();
    if positives == 0 {
        return None;
    }
    let mut scored: Vec<(f32, bool)> = photos
        .iter()
        .map(|p| (p.probs[k], p.label == class))
        .collect();
    scored.sort_by(|a, b| b.0.total_cmp(&a.0));
    let mut points = Vec::new();
    let (mut tp, mut fp) = (0usize, 0usize);
    let mut ap = 0.0;
    let mut last_recall = 0.0;
    for (i, &(score, positive)) in scored.iter().enumerate() {
        if positive {
            tp += 1;
        } else {
            fp += 1;
        }
        // A point after the last photo of each run of equal scores.
        if scored.get(i + 1).is_some_and(|next| next.0 == score) {
            continue;
        }
        let precision = tp as f64 / (tp + fp) as f64;
        let recall = tp as f64 / positives as f64;
        ap += (recall - last_recall) * precision;
        last_recall = recall;
        points.push(PrPoint {
            threshold: score,
            precision,
            recall,
        });
    }
    Some(PrCurve {
        class: class.to_owned(),
        points,
        average_precision: ap,
    })
}

// ---------------------------------------------------------------------------
// Running a model

/// Photos per AtteNet forward pass unless the caller says otherwise.
pub const DEFAULT_BATCH: usize = 32;

/// A traffic-light classifier under evaluation.
#[derive(Clone, Copy, Debug)]
pub enum LightModel<'a> {
    /// The engine's AtteNet, run in batches.
    Attenet(&'a Attenet),
    /// The colour-rule baseline.
    ColorRule(ColorRule),
}

impl LightModel<'_> {
    /// `attenet` or `color-rule`.
    pub fn name(&self) -> &'static str {
        match self {
            LightModel::Attenet(_) => "attenet",
            LightModel::ColorRule(_) => "color-rule",
        }
    }

    /// The model's classes, in output order.
    pub fn classes(&self) -> Vec<String> {
        match self {
            LightModel::Attenet(net) => net.config().classes.clone(),
            LightModel::ColorRule(_) => ColorRule::CLASSES.map(|l| l.name().to_owned()).to_vec(),
        }
    }
}

/// Decodes photo `index` of a split and applies `perturbation`.
fn load_photo(photo: &LightPhoto, index: usize, perturbation: Perturbation) -> Result<Rgb> {
    let img = decode_file(&photo.path)?;
    perturbation
        .apply(img, index)
        .map_err(|e| Error::invalid(photo.path.display().to_string(), e.to_string()))
}

/// Evaluates `model` on `photos` (a split's list: the index of a photo in
/// it picks the `offcentre` direction) under `perturbation`. AtteNet runs
/// `batch` photos per forward pass (at least 1; the last batch is padded
/// with zero images whose outputs are dropped) on `pool`. `progress(done,
/// total)` is called after each batch.
pub fn evaluate(
    model: &LightModel<'_>,
    photos: &[LightPhoto],
    perturbation: Perturbation,
    batch: usize,
    pool: &ThreadPool,
    progress: &dyn Fn(usize, usize),
) -> Result<LightsReport> {
    let classes = model.classes();
    let mut rows: Vec<(PathBuf, String, Vec<f32>)> = Vec::with_capacity(photos.len());
    match model {
        LightModel::ColorRule(rule) => {
            for (i, photo) in photos.iter().enumerate() {
                let img = load_photo(photo, i, perturbation)?;
                rows.push((
                    photo.path.clone(),
                    photo.label.name().into(),
                    rule.scores(&img).to_vec(),
                ));
                if (i + 1) % DEFAULT_BATCH == 0 || i + 1 == photos.len() {
                    progress(i + 1, photos.len());
                }
            }
        }
        LightModel::Attenet(net) => {
            let pre = net.config().preprocess();
            pre.validate()?;
            let batch = batch.max(1).min(photos.len().max(1));
            let per_image = pre.size * pre.size * 3;
            let mut ws = net.workspace(batch);
            let mut input = vec![0.0f32; batch * per_image];
            let mut scratch = Vec::new();
            let c = classes.len();
            for (chunk_no, chunk) in photos.chunks(batch).enumerate() {
                input.fill(0.0);
                for (j, photo) in chunk.iter().enumerate() {
                    let img = load_photo(photo, chunk_no * batch + j, perturbation)?;
                    let out = &mut input[j * per_image..(j + 1) * per_image];
                    pre.apply(&img, out, &mut scratch).map_err(|e| {
                        Error::invalid(photo.path.display().to_string(), e.to_string())
                    })?;
                }
                let state = net.forward(pool, &input, &mut ws)?;
                for (j, photo) in chunk.iter().enumerate() {
                    rows.push((
                        photo.path.clone(),
                        photo.label.name().into(),
                        state.probs[j * c..(j + 1) * c].to_vec(),
                    ));
                }
                progress(rows.len(), photos.len());
            }
        }
    }
    LightsReport::new(&classes, rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn solid(w: usize, h: usize, rgb: [f32; 3]) -> Rgb {
        Rgb {
            width: w,
            height: h,
            data: (0..w * h).flat_map(|_| rgb).collect(),
        }
    }

    #[test]
    fn hsv_matches_colorsys() {
        // colorsys.rgb_to_hsv(1, 0.5, 0) = (0.0833, 1, 1); (0, 0.5, 1) = (0.5833, 1, 1).
        let (h, s, v) = hsv([255.0, 127.5, 0.0]);
        assert!((h - 30.0).abs() < 1e-4 && (s - 1.0).abs() < 1e-6 && (v - 1.0).abs() < 1e-6);
        let (h, _, _) = hsv([0.0, 127.5, 255.0]);
        assert!((h - 210.0).abs() < 1e-4);
        // Magenta-red wraps below 360.
        let (h, _, _) = hsv([255.0, 0.0, 51.0]);
        assert!((h - 348.0).abs() < 1e-3, "{h}");
        assert_eq!(hsv([80.0, 80.0, 80.0]), (0.0, 0.0, 80.0 / 255.0));
    }

    #[test]
    fn color_rule_votes_only_in_the_lamps_third() {
        let rule = ColorRule::default();
        // Red on the bottom third only: it is not a red lamp, no vote.
        let mut img = solid(3, 3, [20.0, 20.0, 20.0]);
        img.data[6 * 3..].copy_from_slice(&[255.0, 0.0, 0.0].repeat(3));
        assert_eq!(rule.scores(&img), [1.0 / 3.0; 3]);
        // Green in the bottom third: all green.
        img.data[6 * 3..].copy_from_slice(&[0.0, 255.0, 150.0].repeat(3));
        assert_eq!(rule.scores(&img), [0.0, 0.0, 1.0]);
    }

    #[test]
    fn split_rule_holds_every_fifth() {
        let val: Vec<usize> = (0..12).filter(|&i| LightSplit::Val.holds(i)).collect();
        assert_eq!(val, [0, 5, 10]);
        assert!((0..12).all(|i| LightSplit::Train.holds(i) != LightSplit::Val.holds(i)));
        assert_eq!(LightSplit::Val.folder(), "training");
        assert_eq!(LightSplit::Test.folder(), "test");
    }

    #[test]
    fn blur_keeps_a_flat_image_and_its_mean() {
        let flat = solid(5, 7, [10.0, 100.0, 200.0]);
        let b = gaussian_blur(&flat, 2.0);
        assert!(
            b.data
                .iter()
                .zip(&flat.data)
                .all(|(a, b)| (a - b).abs() < 1e-3)
        );
        let mut dot = solid(9, 9, [0.0; 3]);
        dot.data[(4 * 9 + 4) * 3] = 90.0;
        let b = gaussian_blur(&dot, 1.0);
        let sum: f32 = b.data.iter().step_by(3).sum();
        assert!((sum - 90.0).abs() < 1e-3, "{sum}");
        assert!(b.data[(4 * 9 + 4) * 3] < 90.0 && b.data[(4 * 9 + 5) * 3] > 0.0);
    }

    #[test]
    fn shift_moves_content_and_replicates_the_border() {
        let img = Rgb {
            width: 3,
            height: 1,
            data: vec![1.0, 1.0, 1.0, 2.0, 2.0, 2.0, 3.0, 3.0, 3.0],
        };
        let s = shift(&img, 1.0, 0.0);
        assert_eq!(s.data, [2.0, 2.0, 2.0, 3.0, 3.0, 3.0, 3.0, 3.0, 3.0]);
        let s = shift(&img, -0.5, 0.0);
        assert_eq!(s.data[..3], [1.0; 3]);
        assert_eq!(s.data[3..6], [1.5; 3]);
    }

    #[test]
    fn report_of_an_empty_list_is_an_error() {
        let classes = vec!["red".to_string()];
        assert!(LightsReport::new(&classes, Vec::new()).is_err());
        let bad = vec![(PathBuf::from("a"), "red".into(), vec![0.5, 0.5])];
        assert!(LightsReport::new(&classes, bad).is_err());
    }
}
