//! [`AlignedBuffer`]: an `f32` buffer whose first value starts a cache line.
//!
//! The kernels load and store whole 64-byte vectors (AVX-512). From a
//! `Vec<f32>`, whose heap block is only 16-byte aligned, nearly every such
//! access straddles two cache lines, and on the two-thread path two items
//! writing neighbouring channel panels share the straddled line. Packed
//! weights and the networks' activation buffers live in this type instead;
//! with channel counts a multiple of 16, every pixel, panel and vector they
//! index then starts on a line. Alignment changes speed only: every kernel
//! still takes any `&[f32]`.

use std::fmt;
use std::ops::{Deref, DerefMut};

/// Floats per cache line.
const LINE_FLOATS: usize = 16;

/// One cache line of floats, the unit the buffer allocates in.
#[derive(Clone, Copy)]
#[repr(C, align(64))]
struct Line([f32; LINE_FLOATS]);

// SAFETY: `Line` is `repr(C)` around 16 `f32` (64 bytes, alignment 64, so no
// padding); all-zero bytes are 16 zeros, a valid value.
unsafe impl bytemuck::Zeroable for Line {}
// SAFETY: as above, and every bit pattern of 16 `f32` is a valid `Line`.
unsafe impl bytemuck::Pod for Line {}

/// A fixed-length, zero-initialised, cache-line-aligned `f32` buffer that
/// derefs to `[f32]`.
#[derive(Clone, Default)]
pub struct AlignedBuffer {
    lines: Vec<Line>,
    len: usize,
}

impl AlignedBuffer {
    /// `len` zeros.
    pub fn zeros(len: usize) -> Self {
        AlignedBuffer {
            lines: vec![Line([0.0; LINE_FLOATS]); len.div_ceil(LINE_FLOATS)],
            len,
        }
    }

    /// A copy of `values`.
    pub fn from_slice(values: &[f32]) -> Self {
        let mut buf = AlignedBuffer::zeros(values.len());
        buf.copy_from_slice(values);
        buf
    }
}

impl Deref for AlignedBuffer {
    type Target = [f32];

    fn deref(&self) -> &[f32] {
        &bytemuck::cast_slice(&self.lines)[..self.len]
    }
}

impl DerefMut for AlignedBuffer {
    fn deref_mut(&mut self) -> &mut [f32] {
        &mut bytemuck::cast_slice_mut(&mut self.lines)[..self.len]
    }
}

impl fmt::Debug for AlignedBuffer {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("AlignedBuffer")
            .field("len", &self.len)
            .finish()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn starts_on_a_cache_line_and_holds_exactly_len_values() {
        for len in [0, 1, 15, 16, 17, 1000] {
            let mut buf = AlignedBuffer::zeros(len);
            assert_eq!(buf.len(), len);
            assert_eq!(buf.as_ptr() as usize % 64, 0, "len {len}");
            assert!(buf.iter().all(|&v| v == 0.0));
            for (i, v) in buf.iter_mut().enumerate() {
                *v = i as f32;
            }
            let copy = buf.clone();
            assert_eq!(&copy[..], &buf[..]);
            assert_eq!(copy.as_ptr() as usize % 64, 0);
        }
        let values = [1.0, 2.0, 3.0];
        assert_eq!(&AlignedBuffer::from_slice(&values)[..], &values);
    }
}
