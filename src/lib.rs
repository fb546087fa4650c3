//! streetcross: a CPU inference engine for autonomous street crossing.
//!
//! A robot links [`crossing::CrossingPredictor`]: tracked agents and the
//! camera image in, a fail-safe [`crossing::Verdict`] out (Cross with
//! P(cross), or Don't cross with the [`crossing::Reason`]).
//!
//! # Deciding whether to cross
//!
//! The same code as README's "Using the library" (a test keeps them equal):
//!
//! ```rust
//! use std::time::Duration;
//! use streetcross::crossing::{CrossingPredictor, Safety, Verdict};
//! use streetcross::io::image::decode_file;
//! use streetcross::scene::{AgentClass, Detection};
//!
//! fn main() -> streetcross::Result<()> {
//!     // ARCP weights (here a small test model with random weights), 2 threads.
//!     let mut robot = CrossingPredictor::load("tests/golden/arcp_avg.safetensors", 2)?;
//!     // An untrained model gives Don't cross unless allowed (here: a demo).
//!     let safety = Safety { allow_untrained: true, deadline: Some(Duration::from_millis(200)), ..Safety::default() };
//!     robot.set_safety(safety);
//!     let mut tracks = robot.tracker(64)?; // streaming window, bounded memory
//!     let camera = decode_file("tests/golden/images/scene_rgb.png")?;
//!     for tick in 0..8 {
//!         let t = tick as f64 * 0.4; // seconds, on the tracker's clock
//!         let (x, y) = (4.0 - 0.5 * t as f32, 2.0); // metres
//!         let seen = [Detection { track_id: 7, class: AgentClass::Pedestrian, x, y, v: None, yaw: None }];
//!         // Detections beyond capacity also reach the window: Don't cross.
//!         let _report = tracks.push_frame(t, &seen)?;
//!         // Never panics, never errors. The image is None when the camera is
//!         // down; the region (a Roi) is where the map puts the light, None: all.
//!         let d = robot.decide(Some(&camera), None, tracks.window()?, t);
//!         let light = d.light.as_ref().map(|l| l.state);
//!         match &d.verdict {
//!             Verdict::Cross { p_cross, .. } => println!("t={t:.1} CROSS p={p_cross:.2} {light:?}"),
//!             Verdict::DontCross { reason } => println!("t={t:.1} DON'T CROSS: {reason}"),
//!         }
//!     }
//!     Ok(())
//! }
//! ```
//!
//! [`crossing::CrossingPredictor::decide_into`] refills a decision kept
//! across ticks and allocates nothing after warm-up; a motion-only model
//! ([`crossing::CrossingPredictor::with_motion_only`]) decides while the
//! camera is down.
//!
//! # The networks
//!
//! Three networks from Radwan, Burgard and Valada, *Multimodal
//! Interaction-aware Motion Prediction for Autonomous Street Crossing*:
//! IA-TCNN (trajectories of every tracked agent), AtteNet (traffic-light
//! state) and ARCP (their fusion into Cross / Don't cross). The contract for
//! what each computes, with the tensor names and config fields, is
//! `docs/contract.md` in the repository.
//!
//! ## Predicting trajectories alone
//!
//! ```
//! use streetcross::kernels::ThreadPool;
//! use streetcross::nets::ia_tcnn::IaTcnn;
//! use streetcross::scene::window::WindowBuilder;
//! use streetcross::scene::{AgentClass, Detection, TimedDetection};
//! use streetcross::Isa;
//!
//! # fn main() -> streetcross::Result<()> {
//! let net = IaTcnn::load("weights/example/ia_tcnn_xy_eth.safetensors", Isa::selected()?)?;
//! let pool = ThreadPool::new(2)?; // the engine's own threads
//! let mut ws = net.workspace(1); // allocated once; forward allocates nothing
//!
//! // Two pedestrians walking for 8 frames at 2.5 fps, in metres.
//! let detections: Vec<TimedDetection> = (0..8)
//!     .flat_map(|f| {
//!         let t = f as f64 * 0.4;
//!         [(1, 0.5 * f as f32, 0.0), (2, 4.0, 0.4 * f as f32)].map(|(id, x, y)| TimedDetection {
//!             t,
//!             detection: Detection {
//!                 track_id: id,
//!                 class: AgentClass::Pedestrian,
//!                 x,
//!                 y,
//!                 v: None,
//!                 yaw: None,
//!             },
//!         })
//!     })
//!     .collect();
//! let cfg = net.config();
//! let window = WindowBuilder::new(cfg.n_max, cfg.t_obs, cfg.profile)?.build_latest(&detections)?;
//! let pred = net.forward(&pool, &window.data, &window.mask, &mut ws)?;
//! // pred.mean is [1, N_max, T_pred, 2]: slot 0's first predicted position.
//! assert_eq!(pred.mean.len(), cfg.n_max * cfg.t_pred * 2);
//! assert!(pred.mean[0].is_finite() && window.dropped.is_empty());
//! # Ok(())
//! # }
//! ```
//!
//! Data flows one way, each layer using only those before it: [`error`];
//! [`kernels`]; [`scene`] (detections, the window, the tracker); [`io`]
//! (files into tensors and scenes); [`nets`] (layers built from kernels);
//! [`crossing`] (the robot API); [`eval`]; [`ros2`]; the CLI on top
//! (`tests/layering.rs` keeps it so). Only `kernels` contains `unsafe` code.

pub mod crossing;
pub mod error;
pub mod eval;
pub mod io;
pub mod kernels;
pub mod nets;
pub mod random;
pub mod ros2;
pub mod scene;

pub use error::{Error, Result};
pub use kernels::Isa;
