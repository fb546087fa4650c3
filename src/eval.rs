//! Evaluations of the models on data.
//!
//! Trajectories: every protocol is a source of windows
//! ([`trajectory::TrajectoryWindow`]) that one evaluator scores
//! ([`trajectory::evaluate`], over a [`trajectory::Predictor`] for every
//! model and baseline):
//! - [`eth_ucy`]: the Social-GAN ETH/UCY protocol on the shipped test
//!   scenes, and the window tensors of any split for a trainer;
//! - [`datasets`]: L-CAS, DUT (own splits, the `pose` profile) and any
//!   TrajNet++ file, and the window tensors a trainer learns from.
//!
//! The probabilistic metrics are in [`prob`], the names every evaluation
//! shares (splits, data sets) in [`data`]. The crossing decision is scored
//! by [`crossing`] (benchmarks from DUT or the simulated intersections of
//! [`scenarios`]), the traffic-light classifier by [`lights`].
//!
//! Imports run one way: `data` and `prob` are leaves; `trajectory` uses
//! them; the protocols (`eth_ucy`, `datasets`) use `trajectory`, and
//! `eth_ucy` writes its tensors with `datasets`' window file;
//! `crossing` uses `datasets` and `trajectory`; `scenarios` uses all of
//! them.

pub mod crossing;
pub mod data;
pub mod datasets;
pub mod eth_ucy;
pub mod lights;
pub mod prob;
pub mod scenarios;
pub mod trajectory;
