//! AtteNet input: decoding under limits, PyTorch's antialiased bilinear
//! resize, centre crop and normalisation.
//!
//! Hostile inputs (empty, random, truncated at every length, corrupt, huge
//! or zero dimension claims) must give an `Error::Invalid` with a readable
//! message and never panic. Formats decode to known pixels. The resize is
//! checked by hand-computed values, then against the PyTorch reference
//! through `tests/golden/preprocess_*.safetensors`.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};

use image::codecs::jpeg::JpegEncoder;
use image::codecs::png::PngEncoder;
use image::{ExtendedColorType, ImageEncoder};
use serde_json::Value;
use streetcross::Error;
use streetcross::io::image::{
    Fit, MAX_DIMENSION, Preprocess, Rgb, center_crop_offsets, decode_bytes, decode_file,
    resize_bilinear_aa, resize_shorter_side,
};
use streetcross::io::tensor_file::read_tensors;

// ---------------------------------------------------------------- helpers

/// A small deterministic generator (xorshift64*), so failures reproduce.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    fn bytes(&mut self, n: usize) -> Vec<u8> {
        (0..n).map(|_| (self.next() >> 56) as u8).collect()
    }
    fn unit(&mut self) -> f32 {
        (self.next() >> 40) as f32 / (1u64 << 24) as f32
    }
}

fn encode_png(w: u32, h: u32, color: ExtendedColorType, data: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    PngEncoder::new(&mut out)
        .write_image(data, w, h, color)
        .expect("encode PNG");
    out
}

fn encode_jpeg(w: u32, h: u32, color: ExtendedColorType, data: &[u8], quality: u8) -> Vec<u8> {
    let mut out = Vec::new();
    JpegEncoder::new_with_quality(&mut out, quality)
        .write_image(data, w, h, color)
        .expect("encode JPEG");
    out
}

/// A smooth colour test card: gradients plus a pattern, 8-bit RGB.
fn test_card(w: usize, h: usize) -> Vec<u8> {
    let mut v = Vec::with_capacity(w * h * 3);
    for y in 0..h {
        for x in 0..w {
            v.push((x * 255 / w.max(2).saturating_sub(1).max(1)).min(255) as u8);
            v.push((y * 255 / h.max(2).saturating_sub(1).max(1)).min(255) as u8);
            v.push(((x + 2 * y) * 7 % 256) as u8);
        }
    }
    v
}

fn as_f32(v: &[u8]) -> Vec<f32> {
    v.iter().map(|&b| f32::from(b)).collect()
}

/// The PNG CRC-32 (ISO-HDLC, reflected 0xEDB88320), bit by bit.
fn crc32(parts: &[&[u8]]) -> u32 {
    let mut crc = 0xFFFF_FFFFu32;
    for part in parts {
        for &b in *part {
            crc ^= u32::from(b);
            for _ in 0..8 {
                crc = if crc & 1 != 0 {
                    (crc >> 1) ^ 0xEDB8_8320
                } else {
                    crc >> 1
                };
            }
        }
    }
    !crc
}

fn chunk(out: &mut Vec<u8>, kind: &[u8; 4], data: &[u8]) {
    out.extend((data.len() as u32).to_be_bytes());
    out.extend(kind);
    out.extend(data);
    out.extend(crc32(&[kind, data]).to_be_bytes());
}

/// A zlib stream of one stored (uncompressed) deflate block.
fn zlib_stored(data: &[u8]) -> Vec<u8> {
    assert!(data.len() <= 65_535);
    let mut z = vec![0x78, 0x01, 0x01];
    let n = data.len() as u16;
    z.extend(n.to_le_bytes());
    z.extend((!n).to_le_bytes());
    z.extend(data);
    let (mut a, mut b) = (1u32, 0u32);
    for &x in data {
        a = (a + u32::from(x)) % 65_521;
        b = (b + a) % 65_521;
    }
    z.extend(((b << 16) | a).to_be_bytes());
    z
}

/// A hand-made PNG: IHDR with the given fields, optional PLTE, one IDAT of
/// `raw` scanlines (filter bytes included), IEND.
fn craft_png(w: u32, h: u32, bit_depth: u8, color_type: u8, plte: &[u8], raw: &[u8]) -> Vec<u8> {
    let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
    let mut ihdr = Vec::new();
    ihdr.extend(w.to_be_bytes());
    ihdr.extend(h.to_be_bytes());
    ihdr.extend([bit_depth, color_type, 0, 0, 0]);
    chunk(&mut png, b"IHDR", &ihdr);
    if !plte.is_empty() {
        chunk(&mut png, b"PLTE", plte);
    }
    chunk(&mut png, b"IDAT", &zlib_stored(raw));
    chunk(&mut png, b"IEND", &[]);
    png
}

/// Decodes, turning a panic into a test failure that names the case.
fn decode_no_panic(bytes: &[u8], case: &str) -> Result<Rgb, Error> {
    match catch_unwind(AssertUnwindSafe(|| decode_bytes(bytes, case))) {
        Ok(r) => r,
        Err(_) => panic!("{case}: the decoder panicked"),
    }
}

/// Asserts an `Error::Invalid` naming `case`, whose message contains one of
/// `words` (case-insensitive); returns the message.
fn expect_invalid(r: Result<Rgb, Error>, case: &str, words: &[&str]) -> String {
    let e = match r {
        Ok(img) => panic!("{case}: decoded to {} x {}", img.width, img.height),
        Err(e) => e,
    };
    let msg = e.to_string();
    match &e {
        Error::Invalid { what, problems } => {
            assert_eq!(what, case, "{case}: error names {what}");
            assert!(!problems.is_empty() && problems.iter().all(|p| !p.trim().is_empty()));
        }
        other => panic!("{case}: expected Error::Invalid, got {other:?}"),
    }
    let lower = msg.to_lowercase();
    assert!(
        words.is_empty() || words.iter().any(|w| lower.contains(w)),
        "{case}: message {msg:?} mentions none of {words:?}"
    );
    msg
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

fn resize(src: &[f32], h: usize, w: usize, c: usize, oh: usize, ow: usize) -> Vec<f32> {
    let mut out = vec![f32::NAN; oh * ow * c];
    resize_bilinear_aa(src, h, w, c, oh, ow, &mut out).expect("resize");
    out
}

fn imagenet(resize: usize, size: usize) -> Preprocess {
    Preprocess {
        resize,
        size,
        mean: [0.485, 0.456, 0.406],
        std: [0.229, 0.224, 0.225],
        fit: Fit::Crop,
    }
}

// ---------------------------------------------------------------- hostile

#[test]
fn empty_and_random_bytes_are_rejected() {
    expect_invalid(decode_no_panic(&[], "<empty>"), "<empty>", &["empty"]);
    let mut rng = Rng(0x9E37_79B9_7F4A_7C15);
    for n in [1usize, 2, 3, 7, 8, 16, 100, 1000, 10_000] {
        let case = format!("<random {n}>");
        let bytes = rng.bytes(n);
        let r = decode_no_panic(&bytes, &case);
        expect_invalid(r, &case, &[]);
    }
    // Random bodies behind a valid signature reach the decoders themselves.
    for (sig, name) in [
        (&b"\x89PNG\r\n\x1a\n"[..], "png"),
        (&b"\xFF\xD8\xFF"[..], "jpeg"),
    ] {
        for n in [0usize, 1, 5, 13, 64, 500, 5000] {
            let case = format!("<{name} signature + {n} random>");
            let mut bytes = sig.to_vec();
            bytes.extend(rng.bytes(n));
            expect_invalid(decode_no_panic(&bytes, &case), &case, &[]);
        }
    }
    let gif = b"GIF89a\x01\x00\x01\x00\x00\x00\x00;";
    let msg = expect_invalid(decode_no_panic(gif, "<gif>"), "<gif>", &["gif", "jpeg"]);
    assert!(msg.contains("JPEG or PNG"), "{msg}");
    let text = b"hello, this is not an image at all";
    expect_invalid(
        decode_no_panic(text, "<text>"),
        "<text>",
        &["unknown image format"],
    );
}

#[test]
fn truncated_png_fails_at_every_length() {
    let (w, h) = (23u32, 17u32);
    let png = encode_png(w, h, ExtendedColorType::Rgb8, &test_card(23, 17));
    assert!(decode_bytes(&png, "<full>").is_ok());
    for n in 0..png.len() {
        let case = format!("<png cut at {n} of {}>", png.len());
        expect_invalid(decode_no_panic(&png[..n], &case), &case, &[]);
    }
    // Past the signature and IHDR, the message says what happened.
    let msg = expect_invalid(
        decode_no_panic(&png[..png.len() - 12], "<no IEND>"),
        "<no IEND>",
        &["truncated"],
    );
    assert!(msg.contains("IEND"), "{msg}");
}

#[test]
fn truncated_jpeg_fails_at_every_length() {
    for (w, h, quality) in [(31u32, 19u32, 90u8), (8, 8, 50), (64, 40, 100)] {
        let jpg = encode_jpeg(
            w,
            h,
            ExtendedColorType::Rgb8,
            &test_card(w as usize, h as usize),
            quality,
        );
        assert!(decode_bytes(&jpg, "<full>").is_ok());
        for n in 0..jpg.len() {
            let case = format!("<{w}x{h} jpeg cut at {n} of {}>", jpg.len());
            expect_invalid(decode_no_panic(&jpg[..n], &case), &case, &[]);
        }
        // A cut inside the entropy-coded data, which the `image` crate's
        // own JPEG decoder accepts (it pads the missing blocks).
        let sos = (0..jpg.len() - 1)
            .find(|&i| jpg[i] == 0xFF && jpg[i + 1] == 0xDA)
            .expect("SOS");
        let cut = (sos + jpg.len()) / 2;
        let msg = expect_invalid(
            decode_no_panic(&jpg[..cut], "<cut>"),
            "<cut>",
            &["truncated"],
        );
        assert!(msg.contains("end-of-image"), "{msg}");
    }
}

#[test]
fn corrupt_bytes_never_panic() {
    let png = encode_png(19, 13, ExtendedColorType::Rgb8, &test_card(19, 13));
    let jpg = encode_jpeg(19, 13, ExtendedColorType::Rgb8, &test_card(19, 13), 85);
    let mut rng = Rng(42);
    for (name, file) in [("png", &png), ("jpeg", &jpg)] {
        for k in 0..400 {
            let mut bad = file.clone();
            // Keep the signature so the decoder, not format guessing, sees it.
            let at = 3 + (rng.next() as usize) % (bad.len() - 3);
            bad[at] ^= 1 << (rng.next() % 8);
            if k % 4 == 0 {
                let at2 = 3 + (rng.next() as usize) % (bad.len() - 3);
                bad[at2] = (rng.next() >> 56) as u8;
            }
            let case = format!("<{name} corrupt {k}>");
            let r = decode_no_panic(&bad, &case);
            // Every PNG chunk is CRC-checked up to the image data, so a
            // change there is an error. The CRC of IEND (the last 4 bytes)
            // is checked neither by the png crate nor by PIL, which stop
            // reading at the end of the image data.
            let changed_before_iend_crc = bad
                .iter()
                .zip(file.iter())
                .take(file.len() - 4)
                .any(|(a, b)| a != b);
            if name == "png" && changed_before_iend_crc {
                expect_invalid(r, &case, &[]);
            }
        }
    }
}

#[test]
fn huge_dimension_claims_are_rejected_before_allocating() {
    // A structurally complete PNG (valid CRCs, a real zlib stream) whose
    // header claims 100000 x 100000 RGB: 30 GB if it were believed.
    let png = craft_png(100_000, 100_000, 8, 2, &[], &[0, 1, 2, 3]);
    let msg = expect_invalid(
        decode_no_panic(&png, "<huge png>"),
        "<huge png>",
        &["limit"],
    );
    assert!(msg.contains(&MAX_DIMENSION.to_string()), "{msg}");
    // Just over the limit on one side only.
    let png = craft_png(MAX_DIMENSION + 1, 1, 8, 0, &[], &[0, 0]);
    expect_invalid(
        decode_no_panic(&png, "<wide png>"),
        "<wide png>",
        &["limit"],
    );

    // A JPEG whose frame header is patched to 60000 x 60000.
    let mut jpg = encode_jpeg(16, 16, ExtendedColorType::Rgb8, &test_card(16, 16), 90);
    let sof = (0..jpg.len() - 1)
        .find(|&i| jpg[i] == 0xFF && jpg[i + 1] == 0xC0)
        .expect("baseline SOF0");
    jpg[sof + 5..sof + 9].copy_from_slice(&[0xEA, 0x60, 0xEA, 0x60]);
    let msg = expect_invalid(
        decode_no_panic(&jpg, "<huge jpeg>"),
        "<huge jpeg>",
        &["limit"],
    );
    assert!(msg.contains(&MAX_DIMENSION.to_string()), "{msg}");
}

#[test]
fn zero_size_claims_are_rejected() {
    // Sanity check of the PNG crafting: a valid 1 x 1 file decodes.
    let ok = craft_png(1, 1, 8, 2, &[], &[0, 10, 20, 30]);
    let img = decode_bytes(&ok, "<1x1>").expect("crafted 1x1 PNG");
    assert_eq!(img.data, [10.0, 20.0, 30.0]);

    let png = craft_png(0, 5, 8, 2, &[], &[0]);
    expect_invalid(
        decode_no_panic(&png, "<zero-width png>"),
        "<zero-width png>",
        &[],
    );
    let png = craft_png(5, 0, 8, 2, &[], &[]);
    expect_invalid(
        decode_no_panic(&png, "<zero-height png>"),
        "<zero-height png>",
        &[],
    );

    let mut jpg = encode_jpeg(16, 16, ExtendedColorType::Rgb8, &test_card(16, 16), 90);
    let sof = (0..jpg.len() - 1)
        .find(|&i| jpg[i] == 0xFF && jpg[i + 1] == 0xC0)
        .expect("baseline SOF0");
    jpg[sof + 7..sof + 9].copy_from_slice(&[0, 0]);
    expect_invalid(
        decode_no_panic(&jpg, "<zero-width jpeg>"),
        "<zero-width jpeg>",
        &[],
    );
}

#[test]
fn file_errors_name_the_path() {
    let missing = Path::new("/nonexistent/streetcross/light.png");
    match decode_file(missing) {
        Err(Error::Io { path, .. }) => assert_eq!(path, missing),
        other => panic!("expected Error::Io, got {:?}", other.map(|i| i.width)),
    }
    let dir = std::env::temp_dir().join(format!("streetcross-image-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bad = dir.join("bad.jpg");
    std::fs::write(&bad, b"\xFF\xD8\xFF\xE0 truncated").unwrap();
    let Err(e) = decode_file(&bad) else {
        panic!("bad file must fail")
    };
    assert!(e.to_string().starts_with(&bad.display().to_string()), "{e}");
    let good = dir.join("good.png");
    std::fs::write(
        &good,
        encode_png(3, 2, ExtendedColorType::Rgb8, &test_card(3, 2)),
    )
    .unwrap();
    assert_eq!(decode_file(&good).unwrap().data, as_f32(&test_card(3, 2)));
    std::fs::remove_dir_all(&dir).ok();
}

// ---------------------------------------------------------------- formats

#[test]
fn png_colour_types_decode_exactly() {
    let (w, h) = (7usize, 5usize);
    let rgb = test_card(w, h);
    let want = as_f32(&rgb);

    let img = decode_bytes(&encode_png(7, 5, ExtendedColorType::Rgb8, &rgb), "<rgb>").unwrap();
    assert_eq!((img.width, img.height), (w, h));
    assert_eq!(img.data, want);

    // Alpha is dropped without compositing: colour kept even where alpha is 0.
    let rgba: Vec<u8> = rgb
        .chunks_exact(3)
        .enumerate()
        .flat_map(|(i, p)| [p[0], p[1], p[2], (i * 37 % 256) as u8])
        .collect();
    let img = decode_bytes(&encode_png(7, 5, ExtendedColorType::Rgba8, &rgba), "<rgba>").unwrap();
    assert_eq!(img.data, want);

    let gray: Vec<u8> = (0..w * h).map(|i| (i * 7 % 256) as u8).collect();
    let gray3: Vec<f32> = gray.iter().flat_map(|&g| [f32::from(g); 3]).collect();
    let img = decode_bytes(&encode_png(7, 5, ExtendedColorType::L8, &gray), "<gray>").unwrap();
    assert_eq!(img.data, gray3);

    let la: Vec<u8> = gray.iter().flat_map(|&g| [g, 255 - g]).collect();
    let img = decode_bytes(
        &encode_png(7, 5, ExtendedColorType::La8, &la),
        "<gray-alpha>",
    )
    .unwrap();
    assert_eq!(img.data, gray3);

    // 16-bit: v / 257, so an 8-bit value expanded to 16 bits (v * 257) comes
    // back exact, and the rest scale without rounding.
    let rgb16: Vec<u16> = rgb
        .iter()
        .enumerate()
        .map(|(i, &v)| {
            if i % 2 == 0 {
                u16::from(v) * 257
            } else {
                u16::from(v) * 255 + 3
            }
        })
        .collect();
    let bytes16: Vec<u8> = rgb16.iter().flat_map(|v| v.to_ne_bytes()).collect();
    let img = decode_bytes(
        &encode_png(7, 5, ExtendedColorType::Rgb16, &bytes16),
        "<rgb16>",
    )
    .unwrap();
    for (i, (&got, &v)) in img.data.iter().zip(&rgb16).enumerate() {
        assert_eq!(got, f32::from(v) / 257.0, "value {i}");
        if i % 2 == 0 {
            assert_eq!(got, f32::from(rgb[i]), "value {i}");
        }
    }
    assert_eq!(
        decode_bytes(
            &craft_png(1, 1, 16, 2, &[], &[0, 255, 255, 0, 0, 128, 128]),
            "<max16>"
        )
        .unwrap()
        .data,
        [255.0, 0.0, f32::from(0x8080u16) / 257.0]
    );
    let la16: Vec<u8> = [1000u16, 7, 65535, 0]
        .iter()
        .flat_map(|v| v.to_ne_bytes())
        .collect();
    let img = decode_bytes(&encode_png(2, 1, ExtendedColorType::La16, &la16), "<la16>").unwrap();
    let g = 1000.0 / 257.0;
    assert_eq!(img.data, [g, g, g, 255.0, 255.0, 255.0]);

    // A palette image (hand-made: the encoder writes no palettes).
    let plte = [255, 0, 0, 0, 255, 0, 0, 0, 255, 9, 8, 7];
    let raw = [0u8, 0, 1, 2, 3, 0, 3, 2, 1, 0];
    let img = decode_bytes(&craft_png(4, 2, 8, 3, &plte, &raw), "<palette>").unwrap();
    let idx = [0usize, 1, 2, 3, 3, 2, 1, 0];
    let want: Vec<f32> = idx
        .iter()
        .flat_map(|&i| plte[3 * i..3 * i + 3].iter().map(|&v| f32::from(v)))
        .collect();
    assert_eq!(img.data, want);
}

#[test]
fn jpeg_decodes_close_to_the_source() {
    let (w, h) = (40usize, 24usize);
    let rgb = test_card(w, h);
    // Quality 100 keeps quantisation small; what is left is the colour
    // conversion and chroma handling of encoder and decoder.
    let jpg = encode_jpeg(40, 24, ExtendedColorType::Rgb8, &rgb, 100);
    let img = decode_bytes(&jpg, "<jpeg>").unwrap();
    assert_eq!((img.width, img.height), (w, h));
    let d = max_abs_diff(&img.data, &as_f32(&rgb));
    assert!(d <= 24.0, "max |decoded - source| = {d} of 255");
    let mean = img
        .data
        .iter()
        .zip(&rgb)
        .map(|(a, &b)| (a - f32::from(b)).abs())
        .sum::<f32>()
        / img.data.len() as f32;
    assert!(mean <= 3.0, "mean |decoded - source| = {mean}");

    let gray: Vec<u8> = (0..w * h).map(|i| (i % w * 6) as u8).collect();
    let jpg = encode_jpeg(40, 24, ExtendedColorType::L8, &gray, 100);
    let img = decode_bytes(&jpg, "<gray jpeg>").unwrap();
    for (i, px) in img.data.chunks_exact(3).enumerate() {
        assert!(
            px[0] == px[1] && px[1] == px[2],
            "pixel {i} not gray: {px:?}"
        );
        assert!(
            (px[0] - f32::from(gray[i])).abs() <= 4.0,
            "pixel {i}: {px:?} vs {}",
            gray[i]
        );
    }
}

// ---------------------------------------------------------------- resize

#[test]
fn resize_identity_is_exact() {
    let mut rng = Rng(7);
    for (h, w, c) in [(1usize, 1usize, 1usize), (5, 7, 3), (16, 3, 2)] {
        let src: Vec<f32> = (0..h * w * c).map(|_| rng.unit()).collect();
        assert_eq!(resize(&src, h, w, c, h, w), src, "{h}x{w}x{c}");
    }
}

#[test]
fn constant_image_stays_constant() {
    for (h, w, oh, ow) in [
        (37usize, 23usize, 11usize, 50usize),
        (9, 300, 256, 7),
        (2, 2, 5, 3),
    ] {
        let src = vec![0.7f32; h * w * 3];
        let out = resize(&src, h, w, 3, oh, ow);
        for (i, &v) in out.iter().enumerate() {
            assert!(
                (v - 0.7).abs() <= 1e-6,
                "{h}x{w} -> {oh}x{ow}: value {i} = {v}"
            );
        }
    }
}

#[test]
fn downscale_by_two_matches_hand_computed_weights() {
    // 4 -> 2: scale 2, support 2. Output 0 has centre 1, taps 0..3 at
    // distances -0.5, 0.5, 1.5 input pixels, i.e. -0.25, 0.25, 0.75 after
    // the 1/scale stretch: weights 0.75, 0.75, 0.25, normalised 3/7, 3/7,
    // 1/7. Output 1 mirrors it over taps 1..4.
    let src = [0.0f32, 1.0, 2.0, 3.0];
    let want = [5.0f32 / 7.0, 16.0 / 7.0];
    let out = resize(&src, 1, 4, 1, 1, 2);
    assert!(max_abs_diff(&out, &want) <= 1e-6, "{out:?} vs {want:?}");
    // Same along y, and with channels interleaved.
    let src2: Vec<f32> = src.iter().flat_map(|&v| [v, 10.0 * v]).collect();
    let out = resize(&src2, 4, 1, 2, 2, 1);
    let want2 = [want[0], 10.0 * want[0], want[1], 10.0 * want[1]];
    assert!(max_abs_diff(&out, &want2) <= 1e-5, "{out:?} vs {want2:?}");
}

#[test]
fn upscale_by_two_is_bilinear_with_half_pixel_centres() {
    // 2 -> 4: support 1, centres 0.25, 0.75, 1.25, 1.75; edge outputs clamp.
    let (a, b) = (1.0f32, 5.0f32);
    let want = [a, 0.75 * a + 0.25 * b, 0.25 * a + 0.75 * b, b];
    let out = resize(&[a, b], 1, 2, 1, 1, 4);
    assert!(max_abs_diff(&out, &want) <= 1e-6, "{out:?}");
    // 2 x 2 -> 4 x 4 is the outer product of the two axes.
    let src = [1.0f32, 2.0, 3.0, 4.0];
    let out = resize(&src, 2, 2, 1, 4, 4);
    let t = [(1.0f32, 0.0f32), (0.75, 0.25), (0.25, 0.75), (0.0, 1.0)];
    for (y, &(y0, y1)) in t.iter().enumerate() {
        for (x, &(x0, x1)) in t.iter().enumerate() {
            let v = y0 * (x0 * src[0] + x1 * src[1]) + y1 * (x0 * src[2] + x1 * src[3]);
            assert!(
                (out[y * 4 + x] - v).abs() <= 1e-6,
                "({y},{x}): {} vs {v}",
                out[y * 4 + x]
            );
        }
    }
}

#[test]
fn resize_rejects_bad_sizes() {
    let mut out = vec![0.0; 4];
    let e = resize_bilinear_aa(&[0.0; 5], 2, 2, 1, 2, 2, &mut out).unwrap_err();
    assert!(e.to_string().contains("5 values"), "{e}");
    let e = resize_bilinear_aa(&[], 0, 2, 1, 2, 2, &mut out).unwrap_err();
    assert!(e.to_string().contains("input height is 0"), "{e}");
    let e = resize_bilinear_aa(&[0.0; 4], 2, 2, 1, 3, 2, &mut out).unwrap_err();
    assert!(e.to_string().contains("output has 4 values"), "{e}");
}

fn rgb_of(h: usize, w: usize) -> Rgb {
    Rgb {
        width: w,
        height: h,
        data: vec![0.0; h * w * 3],
    }
}

#[test]
fn shorter_side_and_crop_offsets_follow_torchvision() {
    // (h, w, target) -> (new h, new w): the longer side is int(t * long / short).
    for ((h, w, t), want) in [
        ((375, 500, 256), (256, 341)),
        ((500, 333, 256), (384, 256)),
        ((256, 256, 256), (256, 256)),
        ((33, 17, 256), (496, 256)),
        ((214, 111, 256), (493, 256)),
        ((7, 3, 5), (11, 5)),
        ((3, 7, 5), (5, 11)),
        ((1, 9, 4), (4, 36)),
    ] {
        assert_eq!(
            resize_shorter_side(&rgb_of(h, w), t),
            want,
            "{h}x{w} -> {t}"
        );
    }
    // round((len - size) / 2) with round-half-to-even.
    for ((h, w, s), want) in [
        ((256, 341, 224), (16, 58)), // 117 / 2 = 58.5 -> 58
        ((257, 227, 224), (16, 2)),  // 16.5 -> 16, 1.5 -> 2
        ((225, 231, 224), (0, 4)),   // 0.5 -> 0, 3.5 -> 4
        ((229, 224, 224), (2, 0)),   // 2.5 -> 2
        ((224, 224, 224), (0, 0)),
        ((11, 5, 5), (3, 0)),
    ] {
        assert_eq!(center_crop_offsets(h, w, s), want, "{h}x{w} crop {s}");
    }
}

#[test]
fn apply_equals_full_resize_then_crop_then_normalise() {
    let mut rng = Rng(99);
    let mut scratch = Vec::new();
    for (h, w, r, s) in [
        (61usize, 37usize, 29usize, 23usize),
        (20, 90, 48, 48),
        (50, 50, 50, 49),
        (33, 17, 40, 31),
    ] {
        let img = Rgb {
            width: w,
            height: h,
            data: (0..h * w * 3)
                .map(|_| (rng.unit() * 255.0).floor())
                .collect(),
        };
        let p = imagenet(r, s);
        let mut out = vec![f32::NAN; s * s * 3];
        p.apply(&img, &mut out, &mut scratch).unwrap();

        let scaled: Vec<f32> = img.data.iter().map(|v| v / 255.0).collect();
        let (rh, rw) = resize_shorter_side(&img, r);
        let full = resize(&scaled, h, w, 3, rh, rw);
        let (top, left) = center_crop_offsets(rh, rw, s);
        let mut want = Vec::with_capacity(s * s * 3);
        for y in top..top + s {
            for x in left..left + s {
                for ch in 0..3 {
                    want.push((full[(y * rw + x) * 3 + ch] - p.mean[ch]) / p.std[ch]);
                }
            }
        }
        // The windowed computation does the same arithmetic per value.
        assert_eq!(out, want, "{h}x{w} resize {r} crop {s}");
    }
}

#[test]
fn bad_settings_are_all_reported() {
    let img = rgb_of(10, 10);
    let mut out = vec![0.0; 3];
    let p = Preprocess {
        resize: 4,
        size: 0,
        mean: [0.5, f32::NAN, 0.5],
        std: [0.0, -1.0, f32::INFINITY],
        fit: Fit::Crop,
    };
    let e = p.apply(&img, &mut out, &mut Vec::new()).unwrap_err();
    let problems = e.problems().join("\n");
    assert_eq!(e.problems().len(), 5, "{problems}");
    for word in ["size is 0", "mean[1]", "std[0]", "std[1]", "std[2]"] {
        assert!(problems.contains(word), "missing {word}: {problems}");
    }
    let e = imagenet(200, 224).validate().unwrap_err();
    assert!(e.to_string().contains("smaller than size 224"), "{e}");

    let p = imagenet(8, 6);
    let e = p.apply(&img, &mut out, &mut Vec::new()).unwrap_err();
    assert!(e.to_string().contains("output has 3 values"), "{e}");
    let mut out = vec![0.0; 6 * 6 * 3];
    let e = p
        .apply(&rgb_of(0, 4), &mut out, &mut Vec::new())
        .unwrap_err();
    assert!(e.to_string().contains("must not be empty"), "{e}");
    let short = Rgb {
        width: 4,
        height: 4,
        data: vec![0.0; 47],
    };
    let e = p.apply(&short, &mut out, &mut Vec::new()).unwrap_err();
    assert!(e.to_string().contains("47 values"), "{e}");
}

// ---------------------------------------------------------------- real data

fn data_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data")
}

/// Every real traffic-light photo decodes (the completeness checks must not
/// refuse real files) and preprocesses to finite values.
#[test]
fn every_traffic_light_photo_decodes() {
    let root = data_dir().join("traffic_lights");
    if !root.is_dir() {
        eprintln!("skipping every_traffic_light_photo_decodes: ../shared/data not present");
        return;
    }
    let mut stack = vec![root];
    let mut files = Vec::new();
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                stack.push(path);
            } else if path.extension().is_some_and(|e| e == "jpg") {
                files.push(path);
            }
        }
    }
    assert!(!files.is_empty());
    let p = imagenet(256, 224);
    let mut out = vec![0.0; 224 * 224 * 3];
    let mut scratch = Vec::new();
    for path in &files {
        let img = decode_file(path).unwrap_or_else(|e| panic!("{e}"));
        p.apply(&img, &mut out, &mut scratch).unwrap();
        assert!(out.iter().all(|v| v.is_finite()), "{}", path.display());
    }
    eprintln!("decoded and preprocessed {} photos", files.len());
}

// ---------------------------------------------------------------- golden

/// The `__metadata__` strings of a safetensors file (`read_tensors` drops
/// them).
fn metadata(path: &Path) -> serde_json::Map<String, Value> {
    let bytes = std::fs::read(path).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header: Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    match header.get("__metadata__") {
        Some(Value::Object(m)) => m.clone(),
        _ => panic!("{}: no __metadata__", path.display()),
    }
}

fn meta_str<'a>(m: &'a serde_json::Map<String, Value>, key: &str, file: &Path) -> &'a str {
    m.get(key)
        .and_then(Value::as_str)
        .unwrap_or_else(|| panic!("{}: metadata {key} missing", file.display()))
}

/// Three numbers from a metadata string such as "[0.485, 0.456, 0.406]".
fn triple(s: &str) -> [f32; 3] {
    let v: Vec<f32> = s
        .split(|c: char| c == ',' || c == '[' || c == ']' || c.is_whitespace())
        .filter(|t| !t.is_empty())
        .map(|t| {
            t.parse()
                .unwrap_or_else(|_| panic!("bad number {t:?} in {s:?}"))
        })
        .collect();
    v.try_into()
        .unwrap_or_else(|v: Vec<f32>| panic!("expected 3 numbers in {s:?}, got {}", v.len()))
}

/// Crop + normalise of an already resized `[rh, rw, 3]` image.
fn crop_normalise(resized: &[f32], rh: usize, rw: usize, p: &Preprocess) -> Vec<f32> {
    let s = p.size;
    let (top, left) = center_crop_offsets(rh, rw, s);
    let mut v = Vec::with_capacity(s * s * 3);
    for y in top..top + s {
        for x in left..left + s {
            for ch in 0..3 {
                v.push((resized[(y * rw + x) * 3 + ch] - p.mean[ch]) / p.std[ch]);
            }
        }
    }
    v
}

/// Largest |a - b| / max(1, |b|).
fn max_rel_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs() / y.abs().max(1.0))
        .fold(0.0, f32::max)
}

/// Largest JPEG decode difference to PIL accepted, in 0..=255 units, and
/// the largest mean absolute difference.
///
/// `image` decodes JPEG with zune-jpeg, PIL with libjpeg-turbo: both follow
/// the standard, but their IDCT rounding and chroma upsampling differ in
/// detail. Measured (image 0.25 / zune-jpeg 0.5 against Pillow 13): the
/// three golden photos differ by at most 3/255; over all 1,484 photos of
/// `traffic_lights/udacity_mit` the largest difference is 8/255 (one file;
/// 1,042 files at 3, 78 at 4, 22 at 5 to 8), 13 % of the values differ at
/// all, and the mean |diff| is 0.17/255 overall and at most 0.41/255 in
/// any one file (0.14 to 0.26 for the golden photos). The bounds are those
/// data-set maxima, rounded up: a wrong colour conversion or chroma siting
/// is off by tens and moves the mean by far more.
const JPEG_DECODE_TOL: f32 = 8.0;
const JPEG_DECODE_MEAN_TOL: f32 = 0.5;

#[test]
fn golden_preprocessing() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                // fit "pad" goldens: tests/image_pad.rs
                .is_some_and(|n| {
                    n.starts_with("preprocess_")
                        && !n.starts_with("preprocess_pad_")
                        && n.ends_with(".safetensors")
                })
        })
        .collect();
    files.sort();
    assert!(
        !files.is_empty(),
        "no tests/golden/preprocess_*.safetensors (written by tools/export_weights.py --golden)"
    );
    let data = data_dir();
    let mut scratch = Vec::new();
    for file in &files {
        let name = file.file_name().unwrap().to_string_lossy().into_owned();
        let t = read_tensors(file).unwrap_or_else(|e| panic!("{e}"));
        let m = metadata(file);
        let get = |k: &str| t.get(k).unwrap_or_else(|| panic!("{name}: no tensor {k}"));
        let (decoded, resized, image) = (get("decoded"), get("resized"), get("image"));
        let p = Preprocess {
            resize: meta_str(&m, "resize", file).parse().unwrap(),
            size: meta_str(&m, "size", file).parse().unwrap(),
            mean: triple(meta_str(&m, "mean", file)),
            std: triple(meta_str(&m, "std", file)),
            fit: Fit::Crop,
        };
        let [h, w, c] = decoded.shape[..] else {
            panic!("{name}: decoded shape {:?}", decoded.shape)
        };
        assert_eq!(c, 3, "{name}");
        let pil = Rgb {
            width: w,
            height: h,
            data: decoded.data.clone(),
        };

        // (1) Our resize of PIL's pixels against torch's.
        let (rh, rw) = resize_shorter_side(&pil, p.resize);
        assert_eq!(resized.shape, [rh, rw, 3], "{name}: resized shape");
        let scaled: Vec<f32> = pil.data.iter().map(|v| v / 255.0).collect();
        let ours = resize(&scaled, h, w, 3, rh, rw);
        let d_resize = max_abs_diff(&ours, &resized.data);
        assert!(d_resize <= 1e-5, "{name}: resize differs by {d_resize}");
        assert_eq!(image.shape, [p.size, p.size, 3], "{name}: image shape");
        let d_crop = max_rel_diff(&crop_normalise(&resized.data, rh, rw, &p), &image.data);
        assert!(
            d_crop <= 1e-5,
            "{name}: crop + normalise differs by {d_crop}"
        );
        // The whole of `apply` on PIL's pixels: resize error over std.
        let mut out = vec![0.0; p.size * p.size * 3];
        p.apply(&pil, &mut out, &mut scratch).unwrap();
        let min_std = p.std.iter().copied().fold(f32::INFINITY, f32::min);
        let d_apply = max_rel_diff(&out, &image.data);
        assert!(
            d_apply <= 1e-5 / min_std,
            "{name}: apply differs by {d_apply}"
        );

        // (2) Our decoder against PIL's pixels, then the whole pipeline.
        let source = meta_str(&m, "source", file);
        let path = match meta_str(&m, "root", file) {
            "tests/golden/images" => dir.join("images").join(source),
            "data" if data.is_dir() => data.join(source),
            "data" => {
                eprintln!("skipping {name}: ../shared/data not present");
                continue;
            }
            other => panic!("{name}: unknown root {other:?}"),
        };
        let img = decode_file(&path).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!((img.height, img.width), (h, w), "{name}: decoded size");
        let d_decode = max_abs_diff(&img.data, &pil.data);
        let mean_decode = img
            .data
            .iter()
            .zip(&pil.data)
            .map(|(a, b)| (a - b).abs())
            .sum::<f32>()
            / img.data.len() as f32;
        let is_png = path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("png"));
        // PNG is lossless: PIL and `image` must agree exactly.
        let (tol, mean_tol) = if is_png {
            (0.0, 0.0)
        } else {
            (JPEG_DECODE_TOL, JPEG_DECODE_MEAN_TOL)
        };
        assert!(
            d_decode <= tol,
            "{name}: decode differs from PIL by {d_decode} (limit {tol})"
        );
        assert!(
            mean_decode <= mean_tol,
            "{name}: mean decode difference {mean_decode} (limit {mean_tol})"
        );
        let full = p.image_file(&path).unwrap();
        // A decode difference of d/255 survives resizing (a convex
        // combination) at most as d/255 and is then divided by std.
        let tol_full = tol / 255.0 / min_std + 1e-5 / min_std;
        let d_full = max_abs_diff(&full, &image.data);
        assert!(
            d_full <= tol_full,
            "{name}: pipeline differs by {d_full} (limit {tol_full})"
        );
        eprintln!(
            "{name}: {w}x{h} {}: decode max |diff| {d_decode} / 255 (mean {mean_decode:.3}), resize {d_resize:.2e}, \
             crop {d_crop:.2e}, apply {d_apply:.2e}, pipeline {d_full:.2e}",
            if is_png { "PNG" } else { "JPEG" }
        );
    }
}

/// JPEG encode-decode of a known image through the whole pipeline gives
/// values close to the pipeline on the source pixels.
#[test]
fn pipeline_on_jpeg_bytes_tracks_source() {
    let (w, h) = (48usize, 80usize);
    let rgb = test_card(w, h);
    let jpg = encode_jpeg(48, 80, ExtendedColorType::Rgb8, &rgb, 95);
    let decoded = decode_bytes(&jpg, "<jpeg>").unwrap();
    let exact = Rgb {
        width: w,
        height: h,
        data: as_f32(&rgb),
    };
    let p = imagenet(64, 56);
    let (mut a, mut b) = (vec![0.0; 56 * 56 * 3], vec![0.0; 56 * 56 * 3]);
    let mut scratch = Vec::new();
    p.apply(&decoded, &mut a, &mut scratch).unwrap();
    p.apply(&exact, &mut b, &mut scratch).unwrap();
    let d = max_abs_diff(&a, &b);
    assert!(d <= 24.0 / 255.0 / 0.224, "pipeline on JPEG vs source: {d}");
}
