//! NHWC Conv2D and pooling, the obvious way, on dense `[H, W, C]` images.

use crate::kernels::conv2d::Conv2dShape;

/// One dense NHWC image.
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    /// Height.
    pub h: usize,
    /// Width.
    pub w: usize,
    /// Channels.
    pub c: usize,
    /// `[h][w][c]`.
    pub data: Vec<f32>,
}

impl Image {
    /// Value at `(y, x, ch)`.
    pub fn at(&self, y: usize, x: usize, ch: usize) -> f32 {
        self.data[(y * self.w + x) * self.c + ch]
    }
}

/// Zero-padded convolution with PyTorch `weight [c_out, c_in, kh, kw]`,
/// optional bias; accumulates in f64.
pub fn conv2d(shape: Conv2dShape, input: &Image, weight: &[f32], bias: Option<&[f32]>) -> Image {
    let (oh, ow) = shape.out_size(input.h, input.w).expect("kernel fits");
    assert_eq!(input.c, shape.c_in);
    let mut data = vec![0.0f32; oh * ow * shape.c_out];
    for oy in 0..oh {
        for ox in 0..ow {
            for o in 0..shape.c_out {
                let mut acc = bias.map_or(0.0, |b| b[o] as f64);
                for ky in 0..shape.kh {
                    for kx in 0..shape.kw {
                        let iy = (oy * shape.stride + ky) as isize - shape.pad as isize;
                        let ix = (ox * shape.stride + kx) as isize - shape.pad as isize;
                        if iy < 0 || ix < 0 || iy >= input.h as isize || ix >= input.w as isize {
                            continue;
                        }
                        for i in 0..shape.c_in {
                            let w = weight[((o * shape.c_in + i) * shape.kh + ky) * shape.kw + kx];
                            acc += w as f64 * input.at(iy as usize, ix as usize, i) as f64;
                        }
                    }
                }
                data[(oy * ow + ox) * shape.c_out + o] = acc as f32;
            }
        }
    }
    Image {
        h: oh,
        w: ow,
        c: shape.c_out,
        data,
    }
}

/// 3x3 max-pool, stride 2, padding 1, padding never selected (PyTorch).
pub fn max_pool_3x3_s2(input: &Image) -> Image {
    let (oh, ow) = (input.h.div_ceil(2), input.w.div_ceil(2));
    let mut data = vec![f32::NEG_INFINITY; oh * ow * input.c];
    for oy in 0..oh {
        for ox in 0..ow {
            for ch in 0..input.c {
                let mut m = f32::NEG_INFINITY;
                for dy in 0..3 {
                    for dx in 0..3 {
                        let (y, x) = ((2 * oy + dy) as isize - 1, (2 * ox + dx) as isize - 1);
                        if y >= 0 && x >= 0 && (y as usize) < input.h && (x as usize) < input.w {
                            m = m.max(input.at(y as usize, x as usize, ch));
                        }
                    }
                }
                data[(oy * ow + ox) * input.c + ch] = m;
            }
        }
    }
    Image {
        h: oh,
        w: ow,
        c: input.c,
        data,
    }
}

/// Mean over all pixels, per channel.
pub fn global_avg_pool(input: &Image) -> Vec<f32> {
    (0..input.c)
        .map(|ch| {
            let mut s = 0.0f64;
            for y in 0..input.h {
                for x in 0..input.w {
                    s += input.at(y, x, ch) as f64;
                }
            }
            (s / (input.h * input.w) as f64) as f32
        })
        .collect()
}
