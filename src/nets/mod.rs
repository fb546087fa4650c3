//! Networks wired from kernels: configs, IA-TCNN, the window builder.
#![forbid(unsafe_code)]

pub mod config;
pub mod window;
pub mod ia_tcnn;
