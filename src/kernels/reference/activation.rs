//! Reference activations on slices, in place, using the standard library's
//! `f32` functions. [`crate::kernels::vmath`] is tested against these.

use crate::error::{Error, Result};

/// `tanh` of every element.
pub fn tanh(x: &mut [f32]) {
    for v in x {
        *v = v.tanh();
    }
}

/// `1 / (1 + e^-x)` of every element.
pub fn sigmoid(x: &mut [f32]) {
    for v in x {
        // In f64: in f32 the three roundings of this formula already cost
        // about as much as the kernel under test is allowed.
        *v = (1.0 / (1.0 + (-f64::from(*v)).exp())) as f32;
    }
}

/// `max(x, 0)` of every element; NaN stays NaN and `-0` stays `-0`.
pub fn relu(x: &mut [f32]) {
    for v in x {
        if *v < 0.0 {
            *v = 0.0;
        }
    }
}

/// ELU with alpha 1: `x` for `x > 0`, else `expm1(x)`.
pub fn elu(x: &mut [f32]) {
    for v in x {
        // NaN fails the test and stays NaN.
        if *v <= 0.0 {
            *v = v.exp_m1();
        }
    }
}

/// `e^x` of every element.
pub fn exp(x: &mut [f32]) {
    for v in x {
        *v = v.exp();
    }
}

/// Softmax over each consecutive row of `row_len` elements, max subtracted.
///
/// Fails with [`Error::Invalid`], leaving `x` untouched, if `row_len` is 0 or
/// does not divide `x.len()`.
pub fn softmax_rows(x: &mut [f32], row_len: usize) -> Result<()> {
    // `checked_rem` is `None` for `row_len == 0`.
    if x.len().checked_rem(row_len) != Some(0) {
        return Err(Error::invalid(
            "softmax_rows",
            format!(
                "slice of {} elements does not split into rows of {row_len}",
                x.len()
            ),
        ));
    }
    for row in x.chunks_exact_mut(row_len) {
        // `f32::max` skips NaN, but a NaN element still makes its `exp`, the
        // sum and so the whole row NaN.
        let max = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        // In f64, so the reference's own rounding does not grow with the row.
        let exps: Vec<f64> = row.iter().map(|&v| f64::from(v - max).exp()).collect();
        let sum: f64 = exps.iter().sum();
        for (v, e) in row.iter_mut().zip(exps) {
            *v = (e / sum) as f32;
        }
    }
    Ok(())
}
