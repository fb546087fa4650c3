//! Compute kernels: the only home of `unsafe` in the crate.
//!
//! Every fast kernel has a naive scalar reference in [`reference`] that the
//! tests compare it against, and runs on the path chosen by [`Isa`].

pub mod isa;
pub mod simd;

pub use isa::Isa;
