//! Helpers shared by the integration tests.
#![allow(dead_code)]

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::{Command, Output};

use streetcross::Isa;
use streetcross::io::tensor::Tensor;
use streetcross::kernels::conv2d::ImageLayout;
use streetcross::kernels::reference::conv2d::Image;

pub use streetcross::random::SplitMix64;

/// Runs the `streetcross` binary with `args` from the crate's root.
pub fn streetcross(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_streetcross"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("the binary runs")
}

/// A run's stdout then stderr, as text.
pub fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// Path of a file in `tests/golden/`.
pub fn golden(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/golden")
        .join(name)
}

/// The kernel paths to test: every path this CPU runs. Paths it cannot run
/// are named on stderr so a skipped path is visible, never a silent pass.
pub fn isas_to_test() -> Vec<Isa> {
    for isa in Isa::ALL {
        if !isa.is_available() {
            eprintln!("skipping kernel path {isa}: this CPU lacks it");
        }
    }
    Isa::available()
}

/// The fp32 golden tolerance (`docs/contract.md#golden-files-and-tolerance`):
/// |got - want| <= tol * max(1, |want|).
/// Returns the worst violation ratio (<= 1 passes) and where it happened.
pub fn worst_error(got: &[f32], want: &[f32], tol: f32) -> (f32, usize) {
    assert_eq!(got.len(), want.len(), "length mismatch");
    let mut worst = (0.0f32, 0usize);
    for (i, (&g, &w)) in got.iter().zip(want).enumerate() {
        let ratio = if g.is_nan() || w.is_nan() {
            if g.is_nan() && w.is_nan() {
                0.0
            } else {
                f32::INFINITY
            }
        } else {
            (g - w).abs() / (tol * w.abs().max(1.0))
        };
        if ratio > worst.0 {
            worst = (ratio, i);
        }
    }
    worst
}

/// Asserts `got` is within the golden tolerance of `want`, naming `what`.
pub fn assert_close(what: &str, got: &[f32], want: &[f32], tol: f32) {
    let (ratio, at) = worst_error(got, want, tol);
    assert!(
        ratio <= 1.0,
        "{what}: element {at} is {} but the reference says {} (|diff| = {:.3e}, {ratio:.2}x the tolerance {tol:e})",
        got[at],
        want[at],
        (got[at] - want[at]).abs()
    );
}

/// The first `n` of `batch` equal slices of `data` (the first n scenes).
pub fn first_of_batch(t: &Tensor, n: usize) -> Vec<f32> {
    let per = t.data.len() / t.shape[0];
    t.data[..n * per].to_vec()
}

/// Reads a golden IO file.
pub fn read_io(name: &str) -> BTreeMap<String, Tensor> {
    streetcross::io::tensor_file::read_tensors(&golden(name))
        .unwrap_or_else(|e| panic!("{name}: {e}"))
}

/// A batch of random images in `layout`, values `offset + U[-1, 1)`, every
/// border element set to `border` (zero where a kernel reads it as padding,
/// NaN where it must not read it at all), and the same images dense for the
/// reference.
pub fn random_images(
    layout: ImageLayout,
    offset: f32,
    border: f32,
    rng: &mut SplitMix64,
) -> (Vec<f32>, Vec<Image>) {
    let mut buf = vec![border; layout.buffer_len()];
    let mut images = Vec::new();
    for b in 0..layout.batch {
        let mut data = Vec::with_capacity(layout.h * layout.w * layout.c);
        for y in 0..layout.h {
            for x in 0..layout.w {
                for v in &mut buf[layout.pixel(b, y, x)] {
                    *v = offset + rng.signed_unit();
                    data.push(*v);
                }
            }
        }
        images.push(Image {
            h: layout.h,
            w: layout.w,
            c: layout.c,
            data,
        });
    }
    (buf, images)
}

/// What every output element holds before a kernel runs: a NaN with a
/// payload no arithmetic produces, compared by bits.
pub const SENTINEL: f32 = f32::from_bits(0x7fc0_5eed);

/// Sentinel elements after the end of each output layout.
pub const GUARD: usize = 19;

/// An output buffer for `layout`: all sentinel, with a guard past the end.
pub fn poisoned(layout: ImageLayout) -> Vec<f32> {
    vec![SENTINEL; layout.buffer_len() + GUARD]
}

/// Every element of `buf` outside `layout`'s interior (the border and the
/// guard) still holds the sentinel.
pub fn assert_border_untouched(what: &str, buf: &[f32], layout: ImageLayout) {
    let mut inside = vec![false; buf.len()];
    for b in 0..layout.batch {
        for y in 0..layout.h {
            for x in 0..layout.w {
                inside[layout.pixel(b, y, x)].fill(true);
            }
        }
    }
    for (i, v) in buf.iter().enumerate() {
        assert!(
            inside[i] || v.to_bits() == SENTINEL.to_bits(),
            "{what}: element {i} outside the interior of {layout:?} (buffer {}) was overwritten with {v}",
            buf.len()
        );
    }
}

/// The traffic-light photos (`../shared/data/traffic_lights/udacity_mit`,
/// not shipped), or `None` after saying so: tests on them then pass.
pub fn light_photos() -> Option<PathBuf> {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/traffic_lights/udacity_mit");
    if streetcross::eval::lights::locate(&dir).is_ok() {
        Some(dir)
    } else {
        println!(
            "skipping: traffic-light photos not found under {} (they are not shipped)",
            dir.display()
        );
        None
    }
}
