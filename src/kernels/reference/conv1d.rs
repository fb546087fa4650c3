//! Causal dilated Conv1D and linear layers, the obvious way.

use crate::kernels::conv1d::Conv1dShape;

/// Causal dilated 1-D convolution over a time-major sequence.
///
/// `input` is `[len, c_in]`, `weight` is PyTorch's Conv1d layout
/// `[c_out, c_in, k]`, `bias` is `[c_out]`; the result is `[len, c_out]` with
/// `out[t][o] = bias[o] + sum_{j,i} weight[o][i][j] * input[t - (k-1-j)*d][i]`,
/// where steps before 0 are zero. Accumulates in f64.
pub fn causal_conv1d(
    shape: Conv1dShape,
    input: &[f32],
    weight: &[f32],
    bias: &[f32],
    len: usize,
) -> Vec<f32> {
    let Conv1dShape {
        c_in,
        c_out,
        kernel,
        dilation,
    } = shape;
    assert_eq!(input.len(), len * c_in, "input shape");
    assert_eq!(weight.len(), c_out * c_in * kernel, "weight shape");
    assert_eq!(bias.len(), c_out, "bias shape");
    let mut out = vec![0.0f32; len * c_out];
    for t in 0..len {
        for o in 0..c_out {
            let mut acc = bias[o] as f64;
            for j in 0..kernel {
                let shift = (kernel - 1 - j) * dilation;
                if shift > t {
                    continue;
                }
                let src = t - shift;
                for i in 0..c_in {
                    acc +=
                        weight[(o * c_in + i) * kernel + j] as f64 * input[src * c_in + i] as f64;
                }
            }
            out[t * c_out + o] = acc as f32;
        }
    }
    out
}

/// Linear layer over rows: `input [rows, c_in]`, PyTorch `weight [c_out, c_in]`.
pub fn linear(
    input: &[f32],
    weight: &[f32],
    bias: &[f32],
    rows: usize,
    c_in: usize,
    c_out: usize,
) -> Vec<f32> {
    causal_conv1d(Conv1dShape::linear(c_in, c_out), input, weight, bias, rows)
}

/// Multiply-adds a causal conv over `len` steps really needs, counting only
/// taps whose source step is in `[0, valid_len)` (before 0 is the causal
/// padding; from `valid_len` on the input is known to be zero).
pub fn causal_conv1d_macs(shape: Conv1dShape, len: usize, valid_len: usize) -> u64 {
    let mut taps = 0u64;
    for t in 0..len {
        for j in 0..shape.kernel {
            let shift = shape.shift(j);
            if shift <= t && t - shift < valid_len {
                taps += 1;
            }
        }
    }
    taps * (shape.c_in * shape.c_out) as u64
}
