//! streetcross: a CPU inference engine for autonomous street crossing.
//!
//! Three networks from Radwan, Burgard and Valada, *Multimodal
//! Interaction-aware Motion Prediction for Autonomous Street Crossing*:
//! IA-TCNN (trajectories of every tracked agent), AtteNet (traffic-light
//! state) and ARCP (their fusion into Cross / Don't cross). The contract for
//! what each computes is `SPEC.md` of the project.
//!
//! # Predicting trajectories
//!
//! ```
//! use streetcross::kernels::ThreadPool;
//! use streetcross::nets::ia_tcnn::IaTcnn;
//! use streetcross::nets::window::{Detection, WindowBuilder};
//! use streetcross::Isa;
//!
//! # fn main() -> streetcross::Result<()> {
//! let net = IaTcnn::load("weights/example/ia_tcnn_xy_eth.safetensors", Isa::selected()?)?;
//! let pool = ThreadPool::new(2)?; // the engine's own threads
//! let mut ws = net.workspace(1); // allocated once; forward allocates nothing
//!
//! // Two pedestrians walking for 8 frames at 2.5 fps, in metres.
//! let detections: Vec<Detection> = (0..8)
//!     .flat_map(|f| {
//!         let t = f as f64 * 0.4;
//!         [(1, 0.5 * f as f32, 0.0), (2, 4.0, 0.4 * f as f32)].map(|(id, x, y)| Detection {
//!             t,
//!             track_id: id,
//!             x,
//!             y,
//!             v: None,
//!             yaw: None,
//!         })
//!     })
//!     .collect();
//! let cfg = net.config();
//! let window = WindowBuilder::new(cfg.n_max, cfg.t_obs, false)?.build_latest(&detections)?;
//! let pred = net.forward(&pool, &window.data, &window.mask, &mut ws)?;
//! // pred.mean is [1, N_max, T_pred, 2]: slot 0's first predicted position.
//! assert_eq!(pred.mean.len(), cfg.n_max * cfg.t_pred * 2);
//! assert!(pred.mean[0].is_finite() && window.dropped.is_empty());
//! # Ok(())
//! # }
//! ```
//!
//! Data flows one way: [`io`] reads files into typed tensors, [`nets`] wires
//! layers built from [`kernels`], and the CLI sits on top. Only `kernels`
//! contains `unsafe` code.

pub mod crossing;
pub mod error;
pub mod eval;
pub mod io;
pub mod kernels;
pub mod nets;

pub use error::{Error, Result};
pub use kernels::Isa;
