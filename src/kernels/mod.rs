//! Compute kernels: the only home of `unsafe` in the crate.
//!
//! Every fast kernel has a naive scalar reference in [`reference`](mod@reference) that the
//! tests compare it against, and runs on the path chosen by [`Isa`]: the
//! weights are packed for one path at load time and the packed data records
//! which.

pub mod algorithm;
pub mod buffer;
pub mod calibrate;
pub mod conv1d;
pub mod conv2d;
pub mod isa;
pub mod layout;
pub mod parallel;
pub mod pool;
pub mod reference;
pub mod simd;
pub mod tile;
pub mod toom_conv1d;
pub mod vmath;
pub mod winograd;

pub use buffer::AlignedBuffer;
pub use isa::Isa;
pub use parallel::ThreadPool;
