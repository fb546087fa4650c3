//! streetcross: a CPU inference engine for autonomous street crossing.
//!
//! Three networks from Radwan, Burgard and Valada, *Multimodal
//! Interaction-aware Motion Prediction for Autonomous Street Crossing*:
//! IA-TCNN (trajectories of every tracked agent), AtteNet (traffic-light
//! state) and ARCP (their fusion into Cross / Don't cross). The contract for
//! what each computes is `SPEC.md` of the project.
//!
//! Data flows one way: [`io`] reads files into typed tensors, [`nets`] wires
//! layers built from [`kernels`], and the CLI sits on top. Only `kernels`
//! contains `unsafe` code.

pub mod error;
pub mod io;
pub mod kernels;
pub mod nets;

pub use error::{Error, Result};
pub use kernels::Isa;
