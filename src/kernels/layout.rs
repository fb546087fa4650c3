//! Where a kernel's operands live in their buffers: batches of time-major
//! sequences ([`SeqLayout`], the Conv1D family) and of bordered NHWC images
//! ([`ImageLayout`], the Conv2D family). Below every kernel and the thread
//! pool, which cuts output buffers along these layouts.

use std::ops::Range;

/// Where a batch of time-major sequences lives in one buffer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SeqLayout {
    /// Sequences.
    pub batch: usize,
    /// Steps per sequence.
    pub len: usize,
    /// Values per step.
    pub channels: usize,
    /// Zero rows before each sequence.
    pub pad: usize,
}

impl SeqLayout {
    /// A dense layout without padding rows.
    pub fn dense(batch: usize, len: usize, channels: usize) -> Self {
        SeqLayout {
            batch,
            len,
            channels,
            pad: 0,
        }
    }

    /// Elements from one sequence's start to the next.
    pub fn batch_stride(&self) -> usize {
        (self.pad + self.len) * self.channels
    }

    /// Elements the whole buffer needs.
    pub fn buffer_len(&self) -> usize {
        self.batch * self.batch_stride()
    }

    /// Index of value `c` at step `t` of sequence `b`.
    pub fn index(&self, b: usize, t: usize, c: usize) -> usize {
        b * self.batch_stride() + (self.pad + t) * self.channels + c
    }

    /// Range of the `channels` values at step `t` of sequence `b`.
    pub fn row(&self, b: usize, t: usize) -> Range<usize> {
        let start = self.index(b, t, 0);
        start..start + self.channels
    }
}

/// Where a batch of NHWC images lives in one buffer: each image is
/// `(h + 2 border) x (w + 2 border)` pixels of `c` channels, the border zero.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ImageLayout {
    /// Images.
    pub batch: usize,
    /// Height without the border.
    pub h: usize,
    /// Width without the border.
    pub w: usize,
    /// Channels.
    pub c: usize,
    /// Zero pixels around each image.
    pub border: usize,
}

impl ImageLayout {
    /// A dense layout (no border).
    pub fn dense(batch: usize, h: usize, w: usize, c: usize) -> Self {
        ImageLayout {
            batch,
            h,
            w,
            c,
            border: 0,
        }
    }

    /// A layout with a zero border of `border` pixels.
    pub fn bordered(batch: usize, h: usize, w: usize, c: usize, border: usize) -> Self {
        ImageLayout {
            batch,
            h,
            w,
            c,
            border,
        }
    }

    /// Elements from one pixel row to the next.
    pub fn row_stride(&self) -> usize {
        (self.w + 2 * self.border) * self.c
    }

    /// Elements from one image to the next.
    pub fn image_stride(&self) -> usize {
        (self.h + 2 * self.border) * self.row_stride()
    }

    /// Elements the whole buffer needs.
    pub fn buffer_len(&self) -> usize {
        self.batch * self.image_stride()
    }

    /// Index of channel `ch` of pixel `(y, x)` of image `b` (border excluded).
    pub fn index(&self, b: usize, y: usize, x: usize, ch: usize) -> usize {
        b * self.image_stride()
            + (y + self.border) * self.row_stride()
            + (x + self.border) * self.c
            + ch
    }

    /// Range of pixel `(y, x)`'s channels.
    pub fn pixel(&self, b: usize, y: usize, x: usize) -> Range<usize> {
        let start = self.index(b, y, x, 0);
        start..start + self.c
    }
}
