//! Baselines with no learned weights (`docs/contract.md#probabilistic-evaluation`
//! and `#baselines`), each with the
//! same output type as IA-TCNN ([`Prediction`]):
//! - [`ConstantVelocity`]: CV, the last observed displacement held for the
//!   whole horizon; with [`ConstantVelocity::with_velocity_steps`] the
//!   `CV-k` of the evaluation tables (velocity over the last k displacements).
//! - [`CvGauss`]: CV means with an isotropic Gaussian whose sigma grows
//!   linearly with the step, `a * step` (NLL and calibration baseline);
//!   [`CvGauss::fit_a`] is the closed-form maximum-likelihood `a`.
//! - [`CvS`]: Schoeller et al. 2020, "What the constant velocity model can
//!   teach us about pedestrian motion prediction": samples that turn the CV
//!   velocity by an angle drawn from N(0, 25 degrees) (best-of-N baseline).
//!
//! and the `CV+TLR` crossing rule (cross iff the light allows it and no
//! predicted agent enters the crossing corridor within the horizon).

use crate::error::{Error, Result};
use crate::nets::ia_tcnn::Prediction;
use crate::scene::window::Window;
use crate::scene::{Corridor, Profile};

/// How a CV prediction's uncertainty grows with look-ahead time `t`:
/// `sigma(t) = at_zero + per_second * t` (metres; m/s for speed).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SigmaGrowth {
    /// Position sigma at the last observation.
    pub at_zero: f32,
    /// Growth of the position sigma per second of look-ahead.
    pub per_second: f32,
    /// Speed sigma (pose profile), constant.
    pub speed: f32,
}

impl Default for SigmaGrowth {
    /// 0.1 m at zero, +0.3 m per second, 0.3 m/s on speed: roughly the
    /// spread of pedestrian CV errors on ETH/UCY at 2.5 fps.
    fn default() -> Self {
        SigmaGrowth {
            at_zero: 0.1,
            per_second: 0.3,
            speed: 0.3,
        }
    }
}

/// Constant-velocity prediction for every slot of a [`Window`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ConstantVelocity {
    /// Predicted steps.
    pub t_pred: usize,
    /// Seconds between predicted steps (0.4 at 2.5 fps).
    pub dt: f32,
    /// How many of the last observed displacements the velocity spans: 1
    /// (the default) is the last displacement, the classic CV; `k` is
    /// `CV-k`, the velocity averaged over the last `k` displacements
    /// (fewer when the slot has fewer observed frames).
    pub velocity_steps: usize,
    /// Uncertainty model.
    pub sigma: SigmaGrowth,
}

impl ConstantVelocity {
    /// A predictor of `t_pred` steps `dt` seconds apart with the default
    /// uncertainty model.
    pub fn new(t_pred: usize, dt: f32) -> Result<Self> {
        if t_pred == 0 || !(dt.is_finite() && dt > 0.0) {
            return Err(Error::invalid(
                "constant velocity",
                format!("needs t_pred >= 1 and dt > 0, got {t_pred} and {dt}"),
            ));
        }
        Ok(ConstantVelocity {
            t_pred,
            dt,
            velocity_steps: 1,
            sigma: SigmaGrowth::default(),
        })
    }

    /// The same predictor with its velocity averaged over the last `k`
    /// observed displacements (`CV-k`; `k = 1` is CV itself).
    pub fn with_velocity_steps(self, k: usize) -> Result<Self> {
        if k == 0 {
            return Err(Error::invalid(
                "constant velocity",
                "the velocity needs at least one displacement (k >= 1), got k = 0",
            ));
        }
        Ok(ConstantVelocity {
            velocity_steps: k,
            ..self
        })
    }

    /// An output buffer for windows of `n_max` slots (pose: speed and
    /// heading too).
    pub fn output(&self, n_max: usize, profile: Profile) -> Prediction {
        let steps = n_max * self.t_pred;
        let dims = profile.mean_dims();
        Prediction {
            batch: 1,
            n_max,
            t_pred: self.t_pred,
            mean_dims: dims,
            mean: vec![0.0; steps * dims],
            sigma: vec![0.0; steps * dims],
            rho: vec![0.0; steps],
            p_valid: vec![0.0; steps],
            quat: if profile == Profile::Pose {
                vec![0.0; steps * 2]
            } else {
                Vec::new()
            },
        }
    }

    /// Predicts every slot of `window` into `out` (made by [`output`](Self::output)).
    ///
    /// Step `k` (1-based) lies `k * dt` after the window's last frame. A
    /// slot's velocity is the finite difference of its last two observed
    /// positions; with [`velocity_steps`](Self::velocity_steps) `k > 1`,
    /// of its last observed position and the one `k` observed frames
    /// earlier (or its first observed one), over their time difference: the
    /// sum of the last `k` displacements over their total duration, which
    /// is their mean velocity when frames are evenly spaced. With one
    /// observation, the given speed and heading (pose) or zero. Empty slots
    /// get `p_valid = 0`, observed ones 1; `rho = 0`.
    pub fn predict(&self, window: &Window, out: &mut Prediction) -> Result<()> {
        let f = window.features;
        let pose = f == 5;
        if out.n_max != window.n_max
            || out.t_pred != self.t_pred
            || out.mean_dims != if pose { 3 } else { 2 }
        {
            return Err(Error::invalid(
                "constant velocity",
                "output buffer was made for another window shape",
            ));
        }
        let Some(&now) = window.frame_times.last() else {
            return Err(Error::invalid("constant velocity", "window has no frames"));
        };
        let dims = out.mean_dims;
        for slot in 0..window.n_max {
            let mut seen = (0..window.t_obs).rev().filter(|&t| window.valid(slot, t));
            let base = slot * self.t_pred;
            let Some(last) = seen.next() else {
                for k in 0..self.t_pred {
                    let o = base + k;
                    out.mean[o * dims..(o + 1) * dims].fill(0.0);
                    out.sigma[o * dims..(o + 1) * dims].fill(self.sigma.at_zero);
                    out.rho[o] = 0.0;
                    out.p_valid[o] = 0.0;
                    if pose {
                        out.quat[o * 2..o * 2 + 2].copy_from_slice(&[1.0, 0.0]);
                    }
                }
                continue;
            };
            let p = window.feature(slot, last);
            let (x, y) = (p[0], p[1]);
            let t_last = window.frame_times[last];
            let (vx, vy) = match seen.take(self.velocity_steps).last() {
                Some(prev) => {
                    let q = window.feature(slot, prev);
                    let dt = (t_last - window.frame_times[prev]) as f32;
                    ((x - q[0]) / dt, (y - q[1]) / dt)
                }
                None if pose => {
                    // qw = cos(yaw/2), qz = sin(yaw/2) -> heading yaw.
                    let yaw = 2.0 * p[4].atan2(p[3]);
                    (p[2] * yaw.cos(), p[2] * yaw.sin())
                }
                None => (0.0, 0.0),
            };
            let speed = (vx * vx + vy * vy).sqrt();
            let half_yaw = if speed > 0.0 {
                vy.atan2(vx) / 2.0
            } else if pose {
                p[4].atan2(p[3])
            } else {
                0.0
            };
            for k in 0..self.t_pred {
                let ahead = (now - t_last) as f32 + (k + 1) as f32 * self.dt;
                let o = base + k;
                let mean = &mut out.mean[o * dims..(o + 1) * dims];
                mean[0] = x + vx * ahead;
                mean[1] = y + vy * ahead;
                let s = self.sigma.at_zero + self.sigma.per_second * ahead;
                let sigma = &mut out.sigma[o * dims..(o + 1) * dims];
                sigma[0] = s;
                sigma[1] = s;
                if pose {
                    mean[2] = speed;
                    sigma[2] = self.sigma.speed;
                    out.quat[o * 2] = half_yaw.cos();
                    out.quat[o * 2 + 1] = half_yaw.sin();
                }
                out.rho[o] = 0.0;
                out.p_valid[o] = 1.0;
            }
        }
        Ok(())
    }
}

/// Pose profile: every slot's predicted speed and heading become its last
/// observed speed and heading features (`v`, `qw`, `qz`), so a
/// constant-velocity baseline holds what was last measured (DUT's CV).
pub fn hold_observed_speed_heading(window: &Window, pred: &mut Prediction) {
    if window.features != 5 || pred.mean_dims != 3 {
        return;
    }
    for slot in 0..window.n_max.min(pred.n_max) {
        let Some(last) = (0..window.t_obs).rev().find(|&t| window.valid(slot, t)) else {
            continue;
        };
        let f = window.feature(slot, last);
        for k in 0..pred.t_pred {
            let o = slot * pred.t_pred + k;
            pred.mean[o * pred.mean_dims + 2] = f[2];
            pred.quat[o * 2] = f[3];
            pred.quat[o * 2 + 1] = f[4];
        }
    }
}

/// `CV-Gauss`: the [`ConstantVelocity`] means with an isotropic Gaussian
/// of sigma `a * step` at predicted step `step = 1..=t_pred` (`rho = 0`),
/// the baseline of record for NLL and calibration
/// (`docs/contract.md#probabilistic-evaluation`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CvGauss {
    /// The predictor of the means.
    pub cv: ConstantVelocity,
    /// Sigma growth per predicted step, metres ([`fit_a`](Self::fit_a)).
    pub a: f32,
}

impl CvGauss {
    /// CV means from `cv` with sigma `a * step`; `a` finite and > 0.
    pub fn new(cv: ConstantVelocity, a: f32) -> Result<Self> {
        if !(a.is_finite() && a > 0.0) {
            return Err(Error::invalid(
                "cv-gauss",
                format!("the sigma growth a must be finite and > 0, got {a}"),
            ));
        }
        Ok(CvGauss { cv, a })
    }

    /// The maximum-likelihood `a` of errors `(d2, step)`: `d2` the squared
    /// distance between the CV mean and the truth at 1-based predicted step
    /// `step`. For an isotropic 2-D Gaussian of sigma `a * step` the
    /// log-likelihood is maximal at `a^2 = mean(d2 / (2 step^2))` over all
    /// given errors. `None` without errors, with a step of 0, or when that
    /// mean is not finite and positive.
    pub fn fit_a(errors: impl IntoIterator<Item = (f64, usize)>) -> Option<f64> {
        let (mut sum, mut n) = (0.0f64, 0usize);
        for (d2, step) in errors {
            if step == 0 {
                return None;
            }
            let s = step as f64;
            sum += d2 / (2.0 * s * s);
            n += 1;
        }
        let a2 = sum / n as f64;
        (n > 0 && a2.is_finite() && a2 > 0.0).then(|| a2.sqrt())
    }

    /// An output buffer for windows of `n_max` slots.
    pub fn output(&self, n_max: usize, profile: Profile) -> Prediction {
        self.cv.output(n_max, profile)
    }

    /// Predicts every slot of `window` into `out`: the CV prediction, then
    /// the position sigmas `a * step` and `rho = 0` (a pose slot keeps CV's
    /// speed sigma).
    pub fn predict(&self, window: &Window, out: &mut Prediction) -> Result<()> {
        self.cv.predict(window, out)?;
        let dims = out.mean_dims;
        for slot in 0..out.n_max {
            for k in 0..out.t_pred {
                let o = slot * out.t_pred + k;
                let s = self.a * (k + 1) as f32;
                out.sigma[o * dims] = s;
                out.sigma[o * dims + 1] = s;
                out.rho[o] = 0.0;
            }
        }
        Ok(())
    }
}

/// The angle spread of [`CvS`], degrees (Schoeller et al. 2020).
pub const CV_S_ANGLE_SIGMA_DEG: f32 = 25.0;

/// `CV-S` (Schoeller et al. 2020): the [`ConstantVelocity`] mean for the
/// single-prediction figures, and for best-of-N samples that each turn the
/// CV velocity by one angle drawn from N(0, `angle_sigma_deg`) for the
/// whole horizon: the mean trajectory rotated about the agent's last
/// observed position.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CvS {
    /// The predictor of the means.
    pub cv: ConstantVelocity,
    /// Standard deviation of the turn, degrees.
    pub angle_sigma_deg: f32,
}

impl CvS {
    /// CV-S around `cv` with the published 25 degree spread.
    pub fn new(cv: ConstantVelocity) -> Self {
        CvS {
            cv,
            angle_sigma_deg: CV_S_ANGLE_SIGMA_DEG,
        }
    }

    /// The turn's standard deviation in radians.
    pub fn angle_sigma_rad(&self) -> f64 {
        f64::from(self.angle_sigma_deg).to_radians()
    }

    /// An output buffer for windows of `n_max` slots.
    pub fn output(&self, n_max: usize, profile: Profile) -> Prediction {
        self.cv.output(n_max, profile)
    }

    /// The means: exactly the CV prediction.
    pub fn predict(&self, window: &Window, out: &mut Prediction) -> Result<()> {
        self.cv.predict(window, out)
    }

    /// One sample: `mean` (one slot's predicted positions) turned about
    /// `origin` (its last observed position) by `z * angle_sigma` radians,
    /// `z` a standard normal draw; written to `out` (same length as `mean`).
    pub fn sample(&self, origin: [f32; 2], mean: &[[f32; 2]], z: f64, out: &mut [[f64; 2]]) {
        turn_about(origin, mean, z * self.angle_sigma_rad(), out);
    }
}

/// `path` turned about `origin` by `angle` radians (counter-clockwise),
/// written to `out` (as long as `path`), in f64.
pub fn turn_about(origin: [f32; 2], path: &[[f32; 2]], angle: f64, out: &mut [[f64; 2]]) {
    let (s, c) = angle.sin_cos();
    let (ox, oy) = (f64::from(origin[0]), f64::from(origin[1]));
    for (m, o) in path.iter().zip(out.iter_mut()) {
        let (dx, dy) = (f64::from(m[0]) - ox, f64::from(m[1]) - oy);
        *o = [ox + c * dx - s * dy, oy + s * dx + c * dy];
    }
}

/// The `CV+TLR` rule: cross iff the light allows it and no predicted agent
/// enters the corridor within the horizon.
#[derive(Clone, Debug, PartialEq)]
pub struct CvTlrRule {
    /// The crossing corridor.
    pub corridor: Corridor,
    /// Seconds ahead that must stay clear.
    pub horizon: f32,
    /// Light states that allow crossing (`docs/contract.md#baselines`: green, or off).
    pub allowed_lights: Vec<String>,
    /// A predicted agent counts when its `p_valid` is at least this.
    pub min_p_valid: f32,
}

impl Default for CvTlrRule {
    fn default() -> Self {
        CvTlrRule {
            corridor: Corridor::default(),
            horizon: 4.8,
            allowed_lights: vec!["green".into(), "off".into()],
            min_p_valid: 0.5,
        }
    }
}

/// A rule's verdict.
#[derive(Clone, Debug, PartialEq)]
pub struct RuleDecision {
    /// Whether to cross.
    pub cross: bool,
    /// Why, in words.
    pub reason: String,
}

impl CvTlrRule {
    /// Decides from the light state and scene `b` of a prediction whose
    /// steps are `dt` seconds apart (positions in the robot's frame).
    pub fn decide(&self, light: &str, pred: &Prediction, b: usize, dt: f32) -> RuleDecision {
        if !self.allowed_lights.iter().any(|l| l == light) {
            return RuleDecision {
                cross: false,
                reason: format!("light is {light}"),
            };
        }
        let dims = pred.mean_dims;
        let steps = ((self.horizon / dt).floor() as usize).min(pred.t_pred);
        for slot in 0..pred.n_max {
            for k in 0..steps {
                let o = (b * pred.n_max + slot) * pred.t_pred + k;
                if pred.p_valid[o] < self.min_p_valid {
                    continue;
                }
                let (x, y) = (pred.mean[o * dims], pred.mean[o * dims + 1]);
                if !(x.is_finite() && y.is_finite()) {
                    return RuleDecision {
                        cross: false,
                        reason: format!("slot {slot}: non-finite prediction"),
                    };
                }
                if self.corridor.contains(x, y) {
                    return RuleDecision {
                        cross: false,
                        reason: format!(
                            "slot {slot} is predicted in the corridor at +{:.1} s ({x:.1}, {y:.1})",
                            (k + 1) as f32 * dt
                        ),
                    };
                }
            }
        }
        RuleDecision {
            cross: true,
            reason: format!(
                "light is {light} and the corridor stays clear for {:.1} s",
                steps as f32 * dt
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::window::WindowBuilder;
    use crate::scene::{AgentClass, Detection, TimedDetection};

    fn walk(id: u64, x0: f32, y0: f32, vx: f32, vy: f32, frames: usize) -> Vec<TimedDetection> {
        (0..frames)
            .map(|f| TimedDetection {
                t: f as f64 * 0.4,
                detection: Detection {
                    track_id: id,
                    class: AgentClass::Pedestrian,
                    x: x0 + vx * 0.4 * f as f32,
                    y: y0 + vy * 0.4 * f as f32,
                    v: None,
                    yaw: None,
                },
            })
            .collect()
    }

    #[test]
    fn straight_walkers_are_extrapolated_exactly() {
        let mut dets = walk(1, 0.0, 5.0, 1.0, 0.0, 8);
        dets.extend(walk(2, 3.0, -2.0, 0.0, 0.5, 8));
        let window = WindowBuilder::new(4, 8, Profile::Xy)
            .unwrap()
            .build_latest(&dets)
            .unwrap();
        let cv = ConstantVelocity::new(12, 0.4).unwrap();
        let mut out = cv.output(4, Profile::Xy);
        cv.predict(&window, &mut out).unwrap();
        // Slot 0 is track 1 (first seen at t=0; tie broken by id).
        let at = |slot: usize, k: usize| {
            let o = slot * 12 + k;
            (out.mean[o * 2], out.mean[o * 2 + 1])
        };
        let (x, y) = at(0, 11);
        assert!(
            (x - (2.8 + 12.0 * 0.4)).abs() < 1e-4 && (y - 5.0).abs() < 1e-5,
            "{x} {y}"
        );
        let (x, y) = at(1, 0);
        assert!(
            (x - 3.0).abs() < 1e-5 && (y - (-2.0 + 0.5 * 3.2)).abs() < 1e-4,
            "{x} {y}"
        );
        assert_eq!(out.p_valid[2 * 12], 0.0, "empty slot");
        assert!(out.sigma[11 * 2] > out.sigma[0], "sigma grows");
    }

    #[test]
    fn rule_blocks_on_red_and_on_corridor_entry() {
        let rule = CvTlrRule::default();
        // One agent walking into the corridor (y from -3 towards +).
        let dets = walk(7, 5.0, -3.0, 0.0, 1.0, 8);
        let window = WindowBuilder::new(2, 8, Profile::Xy)
            .unwrap()
            .build_latest(&dets)
            .unwrap();
        let cv = ConstantVelocity::new(12, 0.4).unwrap();
        let mut out = cv.output(2, Profile::Xy);
        cv.predict(&window, &mut out).unwrap();
        let red = rule.decide("red", &out, 0, 0.4);
        assert!(!red.cross && red.reason.contains("red"));
        let green = rule.decide("green", &out, 0, 0.4);
        assert!(
            !green.cross && green.reason.contains("corridor"),
            "{}",
            green.reason
        );
        // Walking away: clear.
        let dets = walk(7, 5.0, -3.0, 0.0, -1.0, 8);
        let window = WindowBuilder::new(2, 8, Profile::Xy)
            .unwrap()
            .build_latest(&dets)
            .unwrap();
        cv.predict(&window, &mut out).unwrap();
        let clear = rule.decide("off", &out, 0, 0.4);
        assert!(clear.cross, "{}", clear.reason);
    }
}
