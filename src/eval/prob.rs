//! Probabilistic metrics of a trajectory forecast
//! (`docs/contract.md#probabilistic-evaluation`), on the same scored agents
//! as ADE / FDE.
//!
//! # What is reported
//! - `minADE_20` / `minFDE_20`: [`SAMPLES`] (20) trajectories per agent,
//!   the smallest ADE of the 20 and, separately, the smallest FDE.
//!   - Gaussian forecasts (IA-TCNN, CV-Gauss): per trajectory one
//!     `z ~ N(0, I2)` shared by every step, position at step t
//!     `= mean_t + L_t z` with `L_t` the Cholesky factor of step t's
//!     covariance `[[sx^2, rho sx sy], [rho sx sy, sy^2]]`, i.e.
//!     `L = [[sx, 0], [rho sy, sy sqrt(1 - rho^2)]]`. (The head gives no
//!     correlation across steps; one z per trajectory gives smooth paths.)
//!   - CV-S ([`Forecast::Turned`]): per trajectory one `z ~ N(0, 1)`, the
//!     mean trajectory turned about the last observed position by
//!     `z * 25` degrees.
//! - `NLL`: mean over agents and steps of `-log N(truth; mean, cov)`, nats
//!   (Gaussian forecasts only).
//! - Calibration: the share of true positions (over agents and steps) whose
//!   Mahalanobis distance is at most 1 and at most 2 (Gaussian forecasts
//!   only). A calibrated 2-D Gaussian gives `1 - exp(-1/2)` = 39.3 % and
//!   `1 - exp(-2)` = 86.5 %.
//!
//! A point forecast (CV, CV-k) has none of these: they are `None` (printed
//! `-`, JSON `null`).
//!
//! # Random numbers
//! [`SplitMix64`] (Steele, Lea, Flood 2014) with Box-Muller normals. Each
//! scored agent draws from its own stream, seeded from [`SAMPLE_SEED`], the
//! index of its window in the evaluated list and its track id
//! ([`agent_stream`]); draws are taken in sample order. So the figures do
//! not depend on the thread count, the batch size or the order in which
//! windows are scored, and two runs give the same numbers bit for bit.

use crate::nets::baselines::turn_about;
use crate::random::SplitMix64;
use crate::random::mix;

/// Trajectories drawn per agent for `minADE_20` / `minFDE_20`.
pub const SAMPLES: usize = 20;

/// The seed every agent's stream derives from ([`agent_stream`]).
pub const SAMPLE_SEED: u64 = 0x5354_5245_4554_0020;

/// The stream of the agent `track_id` in window `window` (its index in
/// the evaluated window list), from [`SAMPLE_SEED`].
pub fn agent_stream(window: u64, track_id: u64) -> SplitMix64 {
    SplitMix64::new(mix(mix(SAMPLE_SEED ^ window) ^ track_id))
}

/// A bivariate Gaussian over positions: mean, standard deviations and
/// correlation (IA-TCNN's per-step head output).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Gaussian2 {
    /// Mean `(x, y)`.
    pub mean: [f64; 2],
    /// Standard deviations `(sigma_x, sigma_y)`, >= 0.
    pub sigma: [f64; 2],
    /// Correlation of x and y, in (-1, 1).
    pub rho: f64,
}

impl Gaussian2 {
    /// The Gaussian of one predicted step (f32 head values).
    pub fn new(mean: [f32; 2], sigma: [f32; 2], rho: f32) -> Self {
        Gaussian2 {
            mean: mean.map(f64::from),
            sigma: sigma.map(f64::from),
            rho: f64::from(rho),
        }
    }

    /// Squared Mahalanobis distance of `p` from the mean.
    pub fn mahalanobis_sq(&self, p: [f64; 2]) -> f64 {
        let zx = (p[0] - self.mean[0]) / self.sigma[0];
        let zy = (p[1] - self.mean[1]) / self.sigma[1];
        (zx * zx - 2.0 * self.rho * zx * zy + zy * zy) / (1.0 - self.rho * self.rho)
    }

    /// `-log N(p; mean, cov)` in nats:
    /// `log(2 pi) + log(sx sy sqrt(1 - rho^2)) + mahalanobis^2 / 2`.
    pub fn nll(&self, p: [f64; 2]) -> f64 {
        let log_det_half =
            self.sigma[0].ln() + self.sigma[1].ln() + 0.5 * (1.0 - self.rho * self.rho).ln();
        std::f64::consts::TAU.ln() + log_det_half + 0.5 * self.mahalanobis_sq(p)
    }

    /// `mean + L z` with `L` the covariance's Cholesky factor.
    pub fn sample(&self, z: (f64, f64)) -> [f64; 2] {
        let [sx, sy] = self.sigma;
        let r = self.rho;
        [
            self.mean[0] + sx * z.0,
            self.mean[1] + sy * (r * z.0 + (1.0 - r * r).max(0.0).sqrt() * z.1),
        ]
    }
}

/// What distribution, if any, a model's forecast gives.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ForecastKind {
    /// A single trajectory (CV, CV-k): no probabilistic metrics.
    Point,
    /// A bivariate Gaussian per step (IA-TCNN, CV-Gauss): every metric.
    Gaussian,
    /// CV-S: the mean turned by an angle ~ N(0, sigma) radians; best-of-N
    /// only.
    Turned {
        /// Standard deviation of the turn, radians.
        angle_sigma_rad: f64,
    },
}

/// One scored agent's forecast beyond its mean trajectory.
#[derive(Clone, Copy, Debug)]
pub enum Forecast<'a> {
    /// No distribution.
    Point,
    /// Per step `(sigma_x, sigma_y)` and `rho`, as long as the mean.
    Gaussian {
        /// Standard deviations per step.
        sigma: &'a [[f32; 2]],
        /// Correlations per step.
        rho: &'a [f32],
    },
    /// The mean turned about `origin` (the last observed position).
    Turned {
        /// Centre of the turn.
        origin: [f32; 2],
        /// Standard deviation of the turn, radians.
        angle_sigma_rad: f64,
    },
}

/// The smallest ADE and the smallest FDE over `n` sampled trajectories;
/// `sample(j, out)` writes trajectory `j` (as long as `truth`) into `out`.
pub fn best_of(
    n: usize,
    truth: &[[f32; 2]],
    mut sample: impl FnMut(usize, &mut [[f64; 2]]),
) -> (f64, f64) {
    let mut buf = vec![[0.0f64; 2]; truth.len()];
    let (mut best_ade, mut best_fde) = (f64::INFINITY, f64::INFINITY);
    for j in 0..n {
        sample(j, &mut buf);
        let mut sum = 0.0;
        let mut last = 0.0;
        for (p, t) in buf.iter().zip(truth) {
            last = (p[0] - f64::from(t[0])).hypot(p[1] - f64::from(t[1]));
            sum += last;
        }
        best_ade = best_ade.min(sum / truth.len() as f64);
        best_fde = best_fde.min(last);
    }
    (best_ade, best_fde)
}

/// Running sums of the probabilistic metrics over scored agents.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ProbSums {
    /// Agents with sampled trajectories.
    pub sampled: usize,
    /// Sum of the agents' minADE.
    pub min_ade: f64,
    /// Sum of the agents' minFDE.
    pub min_fde: f64,
    /// (agent, step) pairs with a Gaussian.
    pub steps: usize,
    /// Sum of their NLL.
    pub nll: f64,
    /// Of those, truths within Mahalanobis distance 1.
    pub within_1: usize,
    /// Of those, truths within Mahalanobis distance 2.
    pub within_2: usize,
}

impl ProbSums {
    /// Adds one scored agent: its mean trajectory, its truth (same length,
    /// at least 1 step), its forecast and its random stream
    /// ([`agent_stream`]).
    pub fn add(
        &mut self,
        mean: &[[f32; 2]],
        truth: &[[f32; 2]],
        forecast: Forecast<'_>,
        rng: &mut SplitMix64,
    ) {
        assert!(
            mean.len() == truth.len() && !truth.is_empty(),
            "ProbSums::add needs equally long, non-empty trajectories"
        );
        match forecast {
            Forecast::Point => {}
            Forecast::Gaussian { sigma, rho } => {
                assert!(sigma.len() == mean.len() && rho.len() == mean.len());
                let g: Vec<Gaussian2> = (0..mean.len())
                    .map(|t| Gaussian2::new(mean[t], sigma[t], rho[t]))
                    .collect();
                for (g, t) in g.iter().zip(truth) {
                    let p = [f64::from(t[0]), f64::from(t[1])];
                    let m2 = g.mahalanobis_sq(p);
                    self.nll += g.nll(p);
                    self.steps += 1;
                    self.within_1 += usize::from(m2 <= 1.0);
                    self.within_2 += usize::from(m2 <= 4.0);
                }
                let (a, f) = best_of(SAMPLES, truth, |_, out| {
                    let z = rng.normal_pair();
                    for (o, g) in out.iter_mut().zip(&g) {
                        *o = g.sample(z);
                    }
                });
                self.add_best(a, f);
            }
            Forecast::Turned {
                origin,
                angle_sigma_rad,
            } => {
                let (a, f) = best_of(SAMPLES, truth, |_, out| {
                    turn_about(origin, mean, rng.normal_pair().0 * angle_sigma_rad, out);
                });
                self.add_best(a, f);
            }
        }
    }

    fn add_best(&mut self, min_ade: f64, min_fde: f64) {
        self.sampled += 1;
        self.min_ade += min_ade;
        self.min_fde += min_fde;
    }

    /// The means; `None` where nothing was added.
    pub fn metrics(&self) -> ProbMetrics {
        let per = |sum: f64, n: usize| (n > 0).then(|| sum / n as f64);
        ProbMetrics {
            min_ade_20: per(self.min_ade, self.sampled),
            min_fde_20: per(self.min_fde, self.sampled),
            nll: per(self.nll, self.steps),
            calib_1sigma: per(self.within_1 as f64, self.steps),
            calib_2sigma: per(self.within_2 as f64, self.steps),
        }
    }
}

/// The probabilistic figures of one evaluation; `None` where the model
/// gives no distribution ([module docs](self)).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ProbMetrics {
    /// Mean over agents of the best ADE of [`SAMPLES`] trajectories, metres.
    pub min_ade_20: Option<f64>,
    /// Mean over agents of the best FDE of [`SAMPLES`] trajectories, metres.
    pub min_fde_20: Option<f64>,
    /// Mean negative log-likelihood of the true positions, nats.
    pub nll: Option<f64>,
    /// Share of true positions within Mahalanobis distance 1 (0..=1).
    pub calib_1sigma: Option<f64>,
    /// Share of true positions within Mahalanobis distance 2 (0..=1).
    pub calib_2sigma: Option<f64>,
}

impl ProbMetrics {
    /// Each field's mean over `all` (every entry weighing the same), or
    /// `None` when any entry lacks it or `all` is empty.
    pub fn mean(all: &[ProbMetrics]) -> ProbMetrics {
        let avg = |f: fn(&ProbMetrics) -> Option<f64>| -> Option<f64> {
            let v: Option<Vec<f64>> = all.iter().map(f).collect();
            v.filter(|v| !v.is_empty())
                .map(|v| v.iter().sum::<f64>() / v.len() as f64)
        };
        ProbMetrics {
            min_ade_20: avg(|m| m.min_ade_20),
            min_fde_20: avg(|m| m.min_fde_20),
            nll: avg(|m| m.nll),
            calib_1sigma: avg(|m| m.calib_1sigma),
            calib_2sigma: avg(|m| m.calib_2sigma),
        }
    }
}
