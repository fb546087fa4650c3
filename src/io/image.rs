//! Image input for AtteNet (`docs/contract.md#preprocessing`): JPEG/PNG
//! decoding under explicit limits, and the reference preprocessing
//! (shorter side to `resize` with PyTorch's antialiased bilinear filter,
//! centre crop `size` x `size`, scale to [0, 1], per-channel normalisation;
//! or, with [`Fit::Pad`], pad to a square with the mean colour and resize
//! to `size` x `size`), NHWC f32, of a whole frame or of a region of it
//! ([`Roi`]).
//!
//! Decoding rejects every hostile input with one [`Error::Invalid`] naming
//! the source: empty, unknown format, truncated (a JPEG must reach its EOI
//! marker and a PNG its IEND chunk, as PIL requires by default), corrupt, or
//! larger than [`MAX_DIMENSION`] / [`MAX_DECODE_BYTES`] as read from the
//! header before any pixel buffer is allocated.

use std::fmt;
use std::fs::File;
use std::io::{Cursor, Read};
use std::ops::Range;
use std::path::Path;

use image::error::{ImageError, LimitErrorKind};
use image::{DynamicImage, ImageDecoder, ImageFormat, ImageReader, Limits};

use crate::error::{Error, Problems, Result};

/// Largest accepted width or height of a decoded image, in pixels.
pub const MAX_DIMENSION: u32 = 16_384;

/// Largest buffer the decoder may allocate, and largest accepted file.
pub const MAX_DECODE_BYTES: u64 = 512 * 1024 * 1024;

/// Largest accepted pixel count: that of an 8-bit RGB image filling
/// [`MAX_DECODE_BYTES`]. Bounding pixels (not only decoder bytes) keeps the
/// f32 RGB copy of a gray image, 12 bytes per 1-byte pixel, as bounded as
/// that of a colour one.
const MAX_PIXELS: u64 = MAX_DECODE_BYTES / 3;

/// How an image of any shape becomes the network's `size` x `size` input
/// (config `fit`, `docs/contract.md#preprocessing`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Fit {
    /// Shorter side to `resize`, then the centred `size` x `size` crop
    /// (the contract's preprocessing).
    #[default]
    Crop,
    /// The shorter side padded symmetrically (the odd pixel at the bottom /
    /// right) to a square with the colour `mean`, then resized to `size` x
    /// `size`; `resize` is unused. For tight crops of one light, whose
    /// lamps a centre crop would cut off.
    Pad,
}

impl Fit {
    /// Every fit, in the order of the config names.
    pub const ALL: [Fit; 2] = [Fit::Crop, Fit::Pad];

    /// The config name: `"crop"` or `"pad"`.
    pub fn name(self) -> &'static str {
        match self {
            Fit::Crop => "crop",
            Fit::Pad => "pad",
        }
    }
}

/// Preprocessing settings: the AtteNet config's resize, size, mean, std
/// and fit (`docs/contract.md#config`), which the network's config builds.
#[derive(Clone, Debug, PartialEq)]
pub struct Preprocess {
    /// Length the shorter side is resized to ([`Fit::Crop`] only).
    pub resize: usize,
    /// Side of the network's square input; with [`Fit::Crop`] at most
    /// `resize`.
    pub size: usize,
    /// Per-channel mean subtracted after scaling to [0, 1], RGB order; also
    /// the colour of the [`Fit::Pad`] border.
    pub mean: [f32; 3],
    /// Per-channel divisor applied after the mean, RGB order; each > 0.
    pub std: [f32; 3],
    /// How the image is brought to `size` x `size`.
    pub fit: Fit,
}

/// A rectangle of a frame, in pixels: columns `x..x + width`, rows
/// `y..y + height` (origin at the top-left pixel). A robot whose map or
/// detector knows where the traffic light is classifies only that region
/// ([`Preprocess::apply_region`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Roi {
    /// First column.
    pub x: usize,
    /// First row.
    pub y: usize,
    /// Columns, at least 1.
    pub width: usize,
    /// Rows, at least 1.
    pub height: usize,
}

impl Roi {
    /// The whole of a `width` x `height` frame.
    pub fn full(width: usize, height: usize) -> Roi {
        Roi {
            x: 0,
            y: 0,
            width,
            height,
        }
    }

    /// Checks that the region is not empty and lies inside a `width` x
    /// `height` frame; the error names both.
    pub fn check(&self, width: usize, height: usize) -> Result<()> {
        const WHAT: &str = "region of interest";
        if self.width == 0 || self.height == 0 {
            return Err(Error::invalid(
                WHAT,
                format!("{self} is empty (in the {width} x {height} frame)"),
            ));
        }
        let right = self.x.checked_add(self.width);
        let bottom = self.y.checked_add(self.height);
        if right.is_none_or(|r| r > width) || bottom.is_none_or(|b| b > height) {
            return Err(Error::invalid(
                WHAT,
                format!(
                    "{self} is not inside the {width} x {height} frame: it spans columns \
                     {}..{} and rows {}..{}",
                    self.x,
                    self.x.saturating_add(self.width),
                    self.y,
                    self.y.saturating_add(self.height)
                ),
            ));
        }
        Ok(())
    }
}

/// `W x H at (x, y)`, as the errors name a region.
impl fmt::Display for Roi {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} x {} at ({}, {})",
            self.width, self.height, self.x, self.y
        )
    }
}

/// Decoded pixels, RGB, row-major HxWx3, values 0..=255 as f32 (16-bit
/// images scaled to 0..=255 as f32 without rounding).
#[derive(Clone, Debug, PartialEq)]
pub struct Rgb {
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// `height * width * 3` values, row-major, channels innermost.
    pub data: Vec<f32>,
}

/// Channel order of an 8-bit, 3-bytes-per-pixel camera buffer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PixelOrder {
    /// Red, green, blue.
    Rgb,
    /// Blue, green, red (OpenCV's and many camera drivers' default).
    Bgr,
}

impl Rgb {
    /// An image from the 8-bit buffer a camera driver hands over: `height`
    /// rows of `width` pixels, 3 bytes each in `order`, each row starting
    /// `stride` bytes after the previous one (`stride >= 3 * width`; the
    /// padding is skipped, and the last row needs no padding).
    ///
    /// ```
    /// use streetcross::io::image::{PixelOrder, Rgb};
    /// // 2x1 BGR pixels, rows padded to 8 bytes.
    /// let frame = [255, 0, 0, 0, 0, 255, 9, 9];
    /// let img = Rgb::from_u8(&frame, 2, 1, 8, PixelOrder::Bgr)?;
    /// assert_eq!(img.data, [0.0, 0.0, 255.0, 255.0, 0.0, 0.0]);
    /// # Ok::<(), streetcross::Error>(())
    /// ```
    pub fn from_u8(
        bytes: &[u8],
        width: usize,
        height: usize,
        stride: usize,
        order: PixelOrder,
    ) -> Result<Rgb> {
        let mut img = Rgb {
            width: 0,
            height: 0,
            data: Vec::new(),
        };
        img.fill_from_u8(bytes, width, height, stride, order)?;
        Ok(img)
    }

    /// [`from_u8`](Self::from_u8) into this image, reusing its buffer: a
    /// camera loop at a fixed resolution allocates nothing after the first
    /// frame. On error the image is left unchanged.
    pub fn fill_from_u8(
        &mut self,
        bytes: &[u8],
        width: usize,
        height: usize,
        stride: usize,
        order: PixelOrder,
    ) -> Result<()> {
        const WHAT: &str = "camera buffer";
        if width == 0 || height == 0 {
            return Err(Error::invalid(
                WHAT,
                format!("{width}x{height}: an image needs at least one pixel"),
            ));
        }
        if width > MAX_DIMENSION as usize
            || height > MAX_DIMENSION as usize
            || (width as u64) * (height as u64) > MAX_PIXELS
        {
            return Err(Error::invalid(
                WHAT,
                format!(
                    "{width}x{height} is larger than the {MAX_DIMENSION}-pixel side or \
                     {MAX_PIXELS}-pixel limit"
                ),
            ));
        }
        let row = width * 3;
        if stride < row {
            return Err(Error::invalid(
                WHAT,
                format!("stride {stride} is less than 3 * width = {row} bytes"),
            ));
        }
        let needed = (height - 1)
            .checked_mul(stride)
            .and_then(|n| n.checked_add(row))
            .filter(|&n| n <= bytes.len());
        if needed.is_none() {
            return Err(Error::invalid(
                WHAT,
                format!(
                    "{} bytes for {height} rows of {row} bytes every {stride} bytes: too short",
                    bytes.len()
                ),
            ));
        }
        self.width = width;
        self.height = height;
        self.data.clear();
        self.data.reserve(row * height);
        for r in 0..height {
            let line = &bytes[r * stride..r * stride + row];
            for px in line.chunks_exact(3) {
                let (red, green, blue) = match order {
                    PixelOrder::Rgb => (px[0], px[1], px[2]),
                    PixelOrder::Bgr => (px[2], px[1], px[0]),
                };
                self.data
                    .extend_from_slice(&[f32::from(red), f32::from(green), f32::from(blue)]);
            }
        }
        Ok(())
    }
}

/// Reads and decodes a JPEG or PNG file (format from its content).
///
/// Files larger than [`MAX_DECODE_BYTES`] are refused without being read
/// whole. See [`decode_bytes`] for the rest.
pub fn decode_file(path: impl AsRef<Path>) -> Result<Rgb> {
    let path = path.as_ref();
    let file = File::open(path).map_err(|e| Error::io(path, e))?;
    let hint = file.metadata().map(|m| m.len()).unwrap_or(0);
    // `take` bounds the read even if the file grows or is not a regular file.
    let cap = usize::try_from(hint.min(MAX_DECODE_BYTES)).unwrap_or(0);
    let mut bytes = Vec::with_capacity(cap);
    file.take(MAX_DECODE_BYTES + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| Error::io(path, e))?;
    let what = path.display().to_string();
    if bytes.len() as u64 > MAX_DECODE_BYTES {
        return Err(Error::invalid(
            what,
            format!("file is larger than the {MAX_DECODE_BYTES}-byte limit for an image"),
        ));
    }
    decode_bytes(&bytes, &what)
}

/// Decodes a JPEG or PNG held in memory; `source` names it in errors.
///
/// The format is taken from the content. RGB, RGBA, gray and gray-alpha at
/// 8 or 16 bits are accepted (PNG palettes are expanded); alpha is dropped
/// without compositing, as PIL's `convert("RGB")` does, and gray is
/// replicated to three channels. EXIF orientation is not applied (PIL's
/// `Image.open` does not apply it either).
pub fn decode_bytes(bytes: &[u8], source: &str) -> Result<Rgb> {
    if bytes.is_empty() {
        return Err(Error::invalid(source, "empty input: no image data"));
    }
    let mut reader = ImageReader::new(Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| Error::invalid(source, format!("cannot read image data: {e}")))?;
    let format = match reader.format() {
        Some(f @ (ImageFormat::Png | ImageFormat::Jpeg)) => f,
        Some(other) => {
            return Err(Error::invalid(
                source,
                format!("{other:?} images are not supported; expected JPEG or PNG"),
            ));
        }
        None => {
            let head: Vec<String> = bytes.iter().take(8).map(|b| format!("{b:02x}")).collect();
            return Err(Error::invalid(
                source,
                format!(
                    "unknown image format: not a JPEG or PNG (first bytes {})",
                    head.join(" ")
                ),
            ));
        }
    };
    let name = format_name(format);

    // The JPEG decoder in non-strict mode pads a truncated file with grey
    // and returns Ok; PIL refuses such files, so completeness is checked
    // here, first: it reads no pixels and names the truncation precisely.
    let complete = match format {
        ImageFormat::Png => png_complete(bytes),
        _ => jpeg_complete(bytes),
    };
    complete.map_err(|p| Error::invalid(source, p))?;

    let mut limits = Limits::default();
    limits.max_image_width = Some(MAX_DIMENSION);
    limits.max_image_height = Some(MAX_DIMENSION);
    limits.max_alloc = Some(MAX_DECODE_BYTES);
    reader.limits(limits);
    // Reads the header only; the dimension limits are checked here.
    let decoder = reader
        .into_decoder()
        .map_err(|e| Error::invalid(source, image_problem(name, &e)))?;

    let (width, height) = decoder.dimensions();
    if width == 0 || height == 0 {
        return Err(Error::invalid(
            source,
            format!("{name} header gives a zero-size image ({width} x {height})"),
        ));
    }
    let pixels = u64::from(width) * u64::from(height);
    if pixels > MAX_PIXELS {
        return Err(Error::invalid(
            source,
            format!("image is {width} x {height} = {pixels} pixels; the limit is {MAX_PIXELS}"),
        ));
    }
    // `ImageReader::decode` reserves this against `max_alloc`; going through
    // `into_decoder` to read the dimensions first means doing it here.
    let total = decoder.total_bytes();
    if total > MAX_DECODE_BYTES {
        return Err(Error::invalid(
            source,
            format!(
                "decoding {width} x {height} pixels needs {total} bytes; \
                 the limit is {MAX_DECODE_BYTES}"
            ),
        ));
    }

    let img = DynamicImage::from_decoder(decoder)
        .map_err(|e| Error::invalid(source, image_problem(name, &e)))?;
    Ok(to_rgb(&img))
}

fn format_name(format: ImageFormat) -> &'static str {
    match format {
        ImageFormat::Png => "PNG",
        _ => "JPEG",
    }
}

/// One readable line for an error of the `image` crate.
fn image_problem(name: &str, e: &ImageError) -> String {
    match e {
        ImageError::Limits(l) => match l.kind() {
            LimitErrorKind::DimensionError => format!(
                "{name} header gives dimensions above the limit of {MAX_DIMENSION} pixels per side"
            ),
            LimitErrorKind::InsufficientMemory => {
                format!("decoding this {name} needs more than {MAX_DECODE_BYTES} bytes")
            }
            _ => format!("{name} exceeds a decoding limit: {e}"),
        },
        ImageError::IoError(io) if io.kind() == std::io::ErrorKind::UnexpectedEof => {
            format!("truncated {name} data: {io}")
        }
        ImageError::Decoding(d) => format!("corrupt {name} data: {d}"),
        ImageError::Unsupported(u) => format!("unsupported {name}: {u}"),
        other => format!("cannot decode {name}: {other}"),
    }
}

/// Checks that the chunk list of a PNG reaches IEND within the data.
fn png_complete(bytes: &[u8]) -> std::result::Result<(), String> {
    let len = bytes.len();
    let mut pos = 8usize;
    loop {
        let Some(head) = bytes.get(pos..pos + 8) else {
            return Err(format!(
                "truncated PNG: the data ends at byte {len} before the IEND chunk"
            ));
        };
        let n = u32::from_be_bytes([head[0], head[1], head[2], head[3]]) as usize;
        let kind = &head[4..8];
        // Length, type, data and CRC.
        let end = pos.checked_add(12).and_then(|p| p.checked_add(n));
        if end.is_none_or(|e| e > len) {
            return Err(format!(
                "truncated PNG: chunk {} at byte {pos} declares {n} data bytes \
                 but the data ends at byte {len}",
                String::from_utf8_lossy(kind)
            ));
        }
        if kind == b"IEND" {
            return Ok(());
        }
        pos = end.unwrap_or(len);
    }
}

/// The next marker at or after `pos`: a 0xFF followed by a byte other than
/// 0x00 (a stuffed 0xFF in entropy-coded data) and 0xFF (fill). Returns the
/// marker code and the index after it.
fn next_jpeg_marker(bytes: &[u8], mut pos: usize) -> Option<(u8, usize)> {
    while pos < bytes.len() {
        let ff = pos + bytes[pos..].iter().position(|&b| b == 0xFF)?;
        match bytes.get(ff + 1) {
            None => return None,
            Some(0x00) => pos = ff + 2,
            Some(0xFF) => pos = ff + 1,
            Some(&m) => return Some((m, ff + 2)),
        }
    }
    None
}

/// Checks that the segments of a JPEG are whole and reach the EOI marker.
/// Segments are skipped by their lengths, so an EOI inside an embedded EXIF
/// thumbnail does not count.
fn jpeg_complete(bytes: &[u8]) -> std::result::Result<(), String> {
    let len = bytes.len();
    let mut pos = 2usize; // after SOI, which format guessing has checked
    loop {
        let Some((marker, after)) = next_jpeg_marker(bytes, pos) else {
            return Err(format!(
                "truncated JPEG: the data ends at byte {len} without an end-of-image marker"
            ));
        };
        match marker {
            0xD9 => return Ok(()),
            // Standalone markers: restart intervals, TEM, a repeated SOI.
            0xD0..=0xD8 | 0x01 => pos = after,
            _ => {
                let Some(l) = bytes.get(after..after + 2) else {
                    return Err(format!(
                        "truncated JPEG: the data ends inside marker FF{marker:02X} at byte {}",
                        after - 2
                    ));
                };
                let seg = usize::from(u16::from_be_bytes([l[0], l[1]]));
                if seg < 2 {
                    return Err(format!(
                        "corrupt JPEG: marker FF{marker:02X} at byte {} has length {seg}",
                        after - 2
                    ));
                }
                if after + seg > len {
                    return Err(format!(
                        "truncated JPEG: segment FF{marker:02X} at byte {} declares {seg} bytes \
                         but the data ends at byte {len}",
                        after - 2
                    ));
                }
                pos = after + seg;
            }
        }
    }
}

/// The decoded image as RGB f32: alpha dropped, gray replicated, 16-bit
/// values divided by 257 (65535 / 255) so that 8-bit-expanded values stay
/// exact integers.
fn to_rgb(img: &DynamicImage) -> Rgb {
    let (width, height) = (img.width() as usize, img.height() as usize);
    let mut data = Vec::with_capacity(width * height * 3);
    let u8f = f32::from;
    let u16f = |v: u16| f32::from(v) / 257.0;
    match img {
        DynamicImage::ImageRgb8(b) => push_rgb(b.as_raw(), 3, u8f, &mut data),
        DynamicImage::ImageRgba8(b) => push_rgb(b.as_raw(), 4, u8f, &mut data),
        DynamicImage::ImageLuma8(b) => push_rgb(b.as_raw(), 1, u8f, &mut data),
        DynamicImage::ImageLumaA8(b) => push_rgb(b.as_raw(), 2, u8f, &mut data),
        DynamicImage::ImageRgb16(b) => push_rgb(b.as_raw(), 3, u16f, &mut data),
        DynamicImage::ImageRgba16(b) => push_rgb(b.as_raw(), 4, u16f, &mut data),
        DynamicImage::ImageLuma16(b) => push_rgb(b.as_raw(), 1, u16f, &mut data),
        DynamicImage::ImageLumaA16(b) => push_rgb(b.as_raw(), 2, u16f, &mut data),
        // Neither decoder produces float images; kept for completeness.
        other => data.extend(other.to_rgb32f().as_raw().iter().map(|v| v * 255.0)),
    }
    Rgb {
        width,
        height,
        data,
    }
}

fn push_rgb<T: Copy>(raw: &[T], channels: usize, f: impl Fn(T) -> f32, out: &mut Vec<f32>) {
    for px in raw.chunks_exact(channels) {
        if channels >= 3 {
            out.extend([f(px[0]), f(px[1]), f(px[2])]);
        } else {
            let g = f(px[0]);
            out.extend([g, g, g]);
        }
    }
}

/// New (height, width) with the shorter side `target` and the longer
/// `floor(target * long / short)`, as torchvision's `Resize(int)` computes
/// it (Python's `int()` of a float quotient). A square stays square.
pub fn resize_shorter_side(img: &Rgb, target: usize) -> (usize, usize) {
    shorter_side_to(img.height, img.width, target)
}

/// [`resize_shorter_side`] of an `h` x `w` image.
fn shorter_side_to(h: usize, w: usize, target: usize) -> (usize, usize) {
    let (short, long) = if w <= h { (w, h) } else { (h, w) };
    if short == 0 {
        return (0, 0);
    }
    // Both operands are exact in f64 for any real image; the quotient is
    // then correctly rounded, as Python's int / int true division is.
    let new_long = (target as f64 * long as f64 / short as f64) as usize;
    if w <= h {
        (new_long, target)
    } else {
        (target, new_long)
    }
}

/// Top and left offsets of a centred `size` x `size` crop of an `h` x `w`
/// image: `round((h - size) / 2)` with Python's round-half-to-even, as
/// torchvision's `center_crop`. A side shorter than `size` gives 0.
pub fn center_crop_offsets(h: usize, w: usize, size: usize) -> (usize, usize) {
    fn offset(len: usize, size: usize) -> usize {
        let d = len.saturating_sub(size);
        let half = d / 2;
        // d odd: d / 2 = half + 0.5 rounds to the even neighbour.
        if d % 2 == 1 && half % 2 == 1 {
            half + 1
        } else {
            half
        }
    }
    (offset(h, size), offset(w, size))
}

/// The taps of one axis of PyTorch's antialiased bilinear resize
/// (`_upsample_bilinear2d_aa`, CPU): a triangle filter stretched by the
/// scale when downscaling.
///
/// Tap ranges follow ATen's float kernel exactly (its mix of float and
/// double, C's truncating casts), so the same input pixels are used. The
/// weights are computed in f64 and rounded once to f32: outputs then agree
/// with the float64 reference to f32 rounding (~2e-7 on the goldens),
/// where weights computed in float as ATen's f32 kernel does put them up to
/// ~4e-6 away on a 4x downscale (the float centre is off by ~1e-5 pixels).
/// Either is within the golden tolerance of 1e-5.
struct Axis {
    len_in: usize,
    len_out: usize,
    /// `in / out` in float, for the tap ranges.
    scale: f32,
    /// `max(scale, 1)` in float, for the tap ranges.
    support: f32,
    /// Weights stored per output index (the largest tap count of the window).
    taps: usize,
}

impl Axis {
    fn new(len_in: usize, len_out: usize, window: Range<usize>) -> Axis {
        // area_pixel_compute_scale with align_corners=False and no explicit
        // scale factor: in / out in float; support = interp_size / 2 * scale.
        let scale = len_in as f32 / len_out as f32;
        let mut axis = Axis {
            len_in,
            len_out,
            scale,
            support: scale.max(1.0),
            taps: 0,
        };
        axis.taps = window.map(|i| axis.bounds(i).1).max().unwrap_or(0);
        axis
    }

    /// First input index and tap count of output `i`, as ATen computes
    /// them: `center = scale * (i + 0.5)` rounded to float, then
    /// `(int64_t)(center -+ support + 0.5)`; the `as i64` casts truncate
    /// toward zero like C's. An axis whose size is unchanged, which ATen
    /// skips, has the one tap `i` (its weight is then exactly 1, so the
    /// pass copies).
    fn bounds(&self, i: usize) -> (usize, usize) {
        if self.len_in == self.len_out {
            return (i, 1);
        }
        let center = (f64::from(self.scale) * (i as f64 + 0.5)) as f32;
        let lo = (f64::from(center - self.support) + 0.5) as i64;
        let hi = (f64::from(center + self.support) + 0.5) as i64;
        let xmin = (lo.max(0) as usize).min(self.len_in);
        let xmax = hi.clamp(0, self.len_in as i64) as usize;
        (xmin, xmax.saturating_sub(xmin))
    }

    /// Normalised weights of the outputs in `window`, `taps` per output
    /// (unused slots zero), into `out`: `w_j = max(0, 1 - |(xmin + j -
    /// center + 0.5) / support|)` over the sum of the taps (left
    /// unnormalised if that sum is 0, as ATen does).
    fn fill_weights(&self, window: Range<usize>, out: &mut [f32]) {
        let scale = self.len_in as f64 / self.len_out as f64;
        let support = scale.max(1.0);
        // `max(1)`: an empty window has no taps and `out` is then empty.
        for (row, i) in out.chunks_exact_mut(self.taps.max(1)).zip(window) {
            let center = scale * (i as f64 + 0.5);
            let (xmin, xsize) = self.bounds(i);
            let w = |j: usize| {
                let x = (((xmin + j) as f64 - center + 0.5) / support).abs();
                if x < 1.0 { 1.0 - x } else { 0.0 }
            };
            let total: f64 = (0..xsize).map(w).sum();
            let norm = if total != 0.0 { total } else { 1.0 };
            for (j, slot) in row.iter_mut().enumerate() {
                *slot = if j < xsize { (w(j) / norm) as f32 } else { 0.0 };
            }
        }
    }
}

/// Resizes an HWC f32 image with PyTorch's
/// `F.interpolate(mode="bilinear", antialias=True, align_corners=False)`:
/// separable, horizontal pass first then vertical as ATen's CPU kernel,
/// accumulating taps in order in f32. An axis whose size is unchanged is
/// copied, as ATen skips it.
///
/// `src` holds `h * w * channels` values and `out` `out_h * out_w *
/// channels`; all sizes must be non-zero.
pub fn resize_bilinear_aa(
    src: &[f32],
    h: usize,
    w: usize,
    channels: usize,
    out_h: usize,
    out_w: usize,
    out: &mut [f32],
) -> Result<()> {
    let mut problems = Problems::new();
    for (name, v) in [
        ("input height", h),
        ("input width", w),
        ("channels", channels),
        ("output height", out_h),
        ("output width", out_w),
    ] {
        if v == 0 {
            problems.push(format!("{name} is 0"));
        }
    }
    let need_src = h.checked_mul(w).and_then(|n| n.checked_mul(channels));
    if need_src != Some(src.len()) {
        problems.push(format!(
            "input has {} values; {h} x {w} x {channels} needs {}",
            src.len(),
            show_size(need_src)
        ));
    }
    let need_out = out_h
        .checked_mul(out_w)
        .and_then(|n| n.checked_mul(channels));
    if need_out != Some(out.len()) {
        problems.push(format!(
            "output has {} values; {out_h} x {out_w} x {channels} needs {}",
            out.len(),
            show_size(need_out)
        ));
    }
    problems.into_result("resize")?;
    let mut work = Vec::new();
    resize_window(
        &Source::whole(src, h, w, channels),
        (out_h, out_w),
        (0..out_h, 0..out_w),
        |v| v,
        out,
        &mut work,
    );
    Ok(())
}

fn show_size(n: Option<usize>) -> String {
    n.map_or_else(|| "more than usize::MAX".to_string(), |n| n.to_string())
}

/// The input of a resize: `h` x `w` pixels of `c` values inside a larger
/// row-major buffer (a region of a frame is read in place), seen as a
/// `rows` x `cols` grid with the pixels at (`top`, `left`) and every other
/// pixel `fill` (the pad of `fit: "pad"`, never materialised).
///
/// Callers check that the pixels lie inside `data` and inside the grid.
struct Source<'a> {
    data: &'a [f32],
    /// Values from the start of one row of pixels to the next.
    stride: usize,
    /// Index of the first value of the first pixel.
    offset: usize,
    h: usize,
    w: usize,
    c: usize,
    top: usize,
    left: usize,
    rows: usize,
    cols: usize,
    /// The pad pixel, `c` values in the units `load` produces; empty when
    /// the grid is exactly the pixels.
    fill: &'a [f32],
}

impl<'a> Source<'a> {
    /// All of an `h` x `w` image, unpadded.
    fn whole(data: &'a [f32], h: usize, w: usize, c: usize) -> Source<'a> {
        Source {
            data,
            stride: w * c,
            offset: 0,
            h,
            w,
            c,
            top: 0,
            left: 0,
            rows: h,
            cols: w,
            fill: &[],
        }
    }

    /// The `w * c` pixel values of grid row `r`, or `None` for a pad row.
    fn row(&self, r: usize) -> Option<&'a [f32]> {
        let y = r.checked_sub(self.top).filter(|&y| y < self.h)?;
        Some(&self.data[self.offset + y * self.stride..][..self.w * self.c])
    }
}

/// The core of [`resize_bilinear_aa`], resizing the grid of `src` to
/// `out_h` x `out_w` but computing only the output rows and columns of
/// `window` into `out` (`rows.len() * cols.len() * c`), so that
/// preprocessing resizes only what the centre crop keeps. Each pixel value
/// passes through `load` first (the /255 of preprocessing, applied where
/// the reference applies it: before filtering; the pad is already in those
/// units). `work` holds the weights and the horizontal pass.
///
/// Sizes are checked by the callers: the window lies inside the output and
/// all sizes are non-zero.
fn resize_window(
    src: &Source<'_>,
    (out_h, out_w): (usize, usize),
    (rows, cols): (Range<usize>, Range<usize>),
    load: impl Fn(f32) -> f32 + Copy,
    out: &mut [f32],
    work: &mut Vec<f32>,
) {
    let c = src.c;
    let ax = Axis::new(src.cols, out_w, cols.clone());
    let ay = Axis::new(src.rows, out_h, rows.clone());
    let cw = cols.len();

    // Grid rows the vertical pass reads.
    let lo = rows.clone().map(|i| ay.bounds(i).0).min().unwrap_or(0);
    let hi = rows
        .clone()
        .map(|i| {
            let (a, n) = ay.bounds(i);
            a + n
        })
        .max()
        .unwrap_or(0);
    let needed = lo..hi.max(lo);

    let wx_len = cw * ax.taps;
    let wy_len = rows.len() * ay.taps;
    let tmp_len = needed.len() * cw * c;
    work.clear();
    work.resize(wx_len + wy_len + cw * c + tmp_len, 0.0);
    let (wx, rest) = work.split_at_mut(wx_len);
    let (wy, rest) = rest.split_at_mut(wy_len);
    let (pad_row, tmp) = rest.split_at_mut(cw * c);
    ax.fill_weights(cols.clone(), wx);
    ay.fill_weights(rows.clone(), wy);

    horizontal(src, needed.clone(), &ax, cols, wx, load, pad_row, tmp);
    let view = Rows {
        data: tmp,
        stride: cw * c,
        first: needed.start,
    };
    vertical(view, cw * c, &ay, rows, wy, out);
}

/// Filters the grid rows `needed` of `src` along x into the output columns
/// `cols`, writing rows of `cols.len() * c` values to `out`. A pad row, or
/// a tap on a pad column, reads `src.fill`, exactly as ATen reads a padded
/// image. `pad_row` (`cols.len() * c` values) receives the filtered pad row.
#[allow(clippy::too_many_arguments)]
fn horizontal(
    src: &Source<'_>,
    needed: Range<usize>,
    ax: &Axis,
    cols: Range<usize>,
    weights: &[f32],
    load: impl Fn(f32) -> f32,
    pad_row: &mut [f32],
    out: &mut [f32],
) {
    let filter = RowFilter {
        pixels: src.left..src.left + src.w,
        fill: src.fill,
        c: src.c,
        ax,
        cols,
        weights,
        load,
    };
    let row_len = pad_row.len();
    // A pad row filters to the same values everywhere, and so does, in any
    // row, an output column whose taps all fall on the pad: computed once
    // (the same operations in the same order, so the same bits) and copied.
    // A tall, narrow image padded to a square is mostly such columns;
    // filtering them row by row made a 24 x 16384 frame take 3 s.
    filter.row(None, &[], pad_row);
    for (n, r) in needed.enumerate() {
        let o = &mut out[n * row_len..(n + 1) * row_len];
        match src.row(r) {
            None => o.copy_from_slice(pad_row),
            line => filter.row(line, pad_row, o),
        }
    }
}

/// What [`horizontal`] filters each row with.
struct RowFilter<'a, L> {
    /// The grid columns holding the image's pixels (the rest is pad).
    pixels: Range<usize>,
    fill: &'a [f32],
    c: usize,
    ax: &'a Axis,
    cols: Range<usize>,
    weights: &'a [f32],
    load: L,
}

impl<L: Fn(f32) -> f32> RowFilter<'_, L> {
    /// One grid row (`line`, or a pad row when `None`) into `out`; with a
    /// pixel row, a column whose taps all fall on the pad is copied from
    /// `pad_row`, the filtered pad row.
    fn row(&self, line: Option<&[f32]>, pad_row: &[f32], out: &mut [f32]) {
        let (c, pixels) = (self.c, &self.pixels);
        for ((k, px), i) in out.chunks_exact_mut(c).enumerate().zip(self.cols.clone()) {
            let (xmin, xsize) = self.ax.bounds(i);
            let wts = &self.weights[k * self.ax.taps..][..xsize];
            if xsize == 0 {
                px.fill(0.0);
                continue;
            }
            // ATen: output = t0 * w0, then += tj * wj in tap order.
            match line {
                // Every tap on the image's pixels (always without a pad).
                Some(l) if pixels.start <= xmin && xmin + xsize <= pixels.end => {
                    let taps = &l[(xmin - pixels.start) * c..][..xsize * c];
                    let mut pairs = taps.chunks_exact(c).zip(wts);
                    if let Some((t, &wt)) = pairs.next() {
                        for (d, &v) in px.iter_mut().zip(t) {
                            *d = (self.load)(v) * wt;
                        }
                    }
                    for (t, &wt) in pairs {
                        for (d, &v) in px.iter_mut().zip(t) {
                            *d += (self.load)(v) * wt;
                        }
                    }
                }
                // Every tap on the pad: the pad row's value.
                Some(_) if xmin + xsize <= pixels.start || xmin >= pixels.end => {
                    px.copy_from_slice(&pad_row[k * c..][..c]);
                }
                // Taps on both: each reads a pixel or the pad colour.
                _ => {
                    for (t, &wt) in wts.iter().enumerate() {
                        let j = xmin + t;
                        let (tap, is_pixel) = match line {
                            Some(l) if pixels.contains(&j) => {
                                (&l[(j - pixels.start) * c..][..c], true)
                            }
                            _ => (self.fill, false),
                        };
                        for (d, &v) in px.iter_mut().zip(tap) {
                            let v = if is_pixel { (self.load)(v) } else { v };
                            *d = if t == 0 { v * wt } else { *d + v * wt };
                        }
                    }
                }
            }
        }
    }
}

/// A row-major view: input row `r` starts at `(r - first) * stride`.
struct Rows<'a> {
    data: &'a [f32],
    stride: usize,
    first: usize,
}

impl Rows<'_> {
    fn row(&self, r: usize, len: usize) -> &[f32] {
        &self.data[(r - self.first) * self.stride..][..len]
    }
}

/// Filters along y into the output rows `rows`, each `row_len` values.
fn vertical(
    input: Rows<'_>,
    row_len: usize,
    ay: &Axis,
    rows: Range<usize>,
    weights: &[f32],
    out: &mut [f32],
) {
    for ((k, o), i) in out.chunks_exact_mut(row_len).enumerate().zip(rows) {
        let (ymin, ysize) = ay.bounds(i);
        let wts = &weights[k * ay.taps..][..ysize];
        // Same order as ATen per element, with the tap loop outside so the
        // inner loop runs along contiguous memory.
        match wts.first() {
            Some(&wt) => {
                for (d, &v) in o.iter_mut().zip(input.row(ymin, row_len)) {
                    *d = v * wt;
                }
            }
            None => o.fill(0.0),
        }
        for (j, &wt) in wts.iter().enumerate().skip(1) {
            for (d, &v) in o.iter_mut().zip(input.row(ymin + j, row_len)) {
                *d += v * wt;
            }
        }
    }
}

impl Preprocess {
    /// Checks the settings, listing every problem: `size` 0, with
    /// [`Fit::Crop`] `resize` below `size` or above [`MAX_DIMENSION`], with
    /// [`Fit::Pad`] `size` above [`MAX_DIMENSION`], a non-finite mean, a std
    /// that is not finite and positive.
    pub fn validate(&self) -> Result<()> {
        let mut p = Problems::new();
        if self.size == 0 {
            p.push("size is 0; the crop must be at least 1 pixel");
        }
        match self.fit {
            Fit::Crop => {
                if self.resize < self.size {
                    p.push(format!(
                        "resize {} is smaller than size {}: the centre crop would not fit",
                        self.resize, self.size
                    ));
                }
                if self.resize > MAX_DIMENSION as usize {
                    p.push(format!(
                        "resize {} is above the limit of {MAX_DIMENSION}",
                        self.resize
                    ));
                }
            }
            // `resize` is unused; `size` alone bounds the output.
            Fit::Pad => {
                if self.size > MAX_DIMENSION as usize {
                    p.push(format!(
                        "size {} is above the limit of {MAX_DIMENSION}",
                        self.size
                    ));
                }
            }
        }
        for (i, m) in self.mean.iter().enumerate() {
            if !m.is_finite() {
                p.push(format!("mean[{i}] is {m}; it must be finite"));
            }
        }
        for (i, s) in self.std.iter().enumerate() {
            if !(s.is_finite() && *s > 0.0) {
                p.push(format!("std[{i}] is {s}; it must be finite and > 0"));
            }
        }
        p.into_result("preprocess")
    }

    /// Decoded image -> NHWC f32 `[size, size, 3]`: /255, then with
    /// [`Fit::Crop`] resize and centre crop, with [`Fit::Pad`] pad to a
    /// square and resize, then `(x - mean) / std`. Writes into `out` (len
    /// `size * size * 3`); uses `scratch` (resized to what it needs) so a
    /// caller can reuse buffers.
    ///
    /// Only the cropped window of the resized image is computed; each of its
    /// values is what the full resize gives, since every output of the
    /// separable filter depends only on its own taps. The pad is not
    /// materialised: the filter reads `mean` where the padded image has it.
    pub fn apply(&self, img: &Rgb, out: &mut [f32], scratch: &mut Vec<f32>) -> Result<()> {
        self.check_buffers(img, out)?;
        self.preprocess(img, Roi::full(img.width, img.height), out, scratch);
        Ok(())
    }

    /// [`apply`](Self::apply) to the `region` of the frame `img` only, as if
    /// those pixels were an image of their own (the region is read in
    /// place, not copied). A region that is empty or not inside the frame
    /// is an [`Error::Invalid`] naming the region and the frame size.
    pub fn apply_region(
        &self,
        img: &Rgb,
        region: Roi,
        out: &mut [f32],
        scratch: &mut Vec<f32>,
    ) -> Result<()> {
        self.check_buffers(img, out)?;
        region.check(img.width, img.height)?;
        self.preprocess(img, region, out, scratch);
        Ok(())
    }

    /// The settings, the image's size against its data, and `out`'s length.
    fn check_buffers(&self, img: &Rgb, out: &[f32]) -> Result<()> {
        self.validate()?;
        let mut p = Problems::new();
        if img.width == 0 || img.height == 0 {
            p.push(format!(
                "image is {} x {}; it must not be empty",
                img.width, img.height
            ));
        }
        let need = img
            .width
            .checked_mul(img.height)
            .and_then(|n| n.checked_mul(3));
        if need != Some(img.data.len()) {
            p.push(format!(
                "image data has {} values; {} x {} x 3 needs {}",
                img.data.len(),
                img.height,
                img.width,
                show_size(need)
            ));
        }
        let size = self.size;
        if out.len() != size * size * 3 {
            p.push(format!(
                "output has {} values; {size} x {size} x 3 needs {}",
                out.len(),
                size * size * 3
            ));
        }
        p.into_result("preprocess")
    }

    /// The pipeline on a checked, non-empty region inside `img`.
    fn preprocess(&self, img: &Rgb, region: Roi, out: &mut [f32], scratch: &mut Vec<f32>) {
        let (h, w, size) = (region.height, region.width, self.size);
        let pixels = Source {
            offset: (region.y * img.width + region.x) * 3,
            h,
            w,
            rows: h,
            cols: w,
            ..Source::whole(&img.data, img.height, img.width, 3)
        };
        let load = |v: f32| v / 255.0;
        match self.fit {
            Fit::Crop => {
                // The longer side is at least the shorter, which is
                // resize >= size, so the crop fits.
                let (rh, rw) = shorter_side_to(h, w, self.resize);
                let (top, left) = center_crop_offsets(rh, rw, size);
                let window = (top..top + size, left..left + size);
                resize_window(&pixels, (rh, rw), window, load, out, scratch);
            }
            Fit::Pad => {
                let side = h.max(w);
                let padded = Source {
                    top: (side - h) / 2,
                    left: (side - w) / 2,
                    rows: side,
                    cols: side,
                    fill: &self.mean,
                    ..pixels
                };
                let window = (0..size, 0..size);
                resize_window(&padded, (size, size), window, load, out, scratch);
            }
        }
        for px in out.chunks_exact_mut(3) {
            for ((v, m), s) in px.iter_mut().zip(self.mean).zip(self.std) {
                *v = (*v - m) / s;
            }
        }
    }

    /// Decodes a JPEG or PNG file and preprocesses it ([`decode_file`],
    /// then [`Preprocess::apply`]) into a new `[size, size, 3]` buffer.
    pub fn image_file(&self, path: &Path) -> Result<Vec<f32>> {
        self.validate()?;
        let img = decode_file(path)?;
        let mut out = vec![0.0; self.size * self.size * 3];
        let mut scratch = Vec::new();
        self.apply(&img, &mut out, &mut scratch)?;
        Ok(out)
    }
}
