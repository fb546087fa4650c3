//! The IA-TCNN observation window: tracked detections into slot-ordered
//! `[n_max, t_obs, F]` features plus a `[n_max, t_obs]` validity mask
//! (`docs/contract.md#window`).
//!
//! Positions are kept in the caller's frame, exactly as given; normalisation
//! by `origin` and `input_scale` happens downstream, when the input tensor is
//! assembled.
//!
//! # Slots
//! Every track with at least one detection in the window's frames is an
//! agent. Agents are ordered by the first frame in which they are detected,
//! ties by the smaller track id. The first `n_max` get slots `0..n_max`; the
//! rest are listed, in the same order, in [`Window::dropped`]. Unused slots
//! are `None` with an all-zero mask row.
//!
//! # Frames
//! A detection belongs to the frame whose time is nearest to its `t`, if that
//! distance is at most [`WindowBuilder::time_tolerance`] (on an exact tie,
//! the earlier frame). Detections that belong to no frame are ignored.
//!
//! # Pose features
//! With [`Profile::Pose`], the features are `(x, y, v, qw, qz)` with
//! `qw = cos(yaw / 2)`, `qz = sin(yaw / 2)`. A detection's own `v` and `yaw`
//! are used as given. When missing, they are derived from that track's
//! positions inside the window. The difference used at an observed frame is
//! the backward difference to the track's previous observed frame; at its
//! first observed frame, the forward difference to its next one. The time
//! step is the difference of the two *frame* times (not the detections' own
//! `t`).
//! - missing `v`: `|(dx, dy)| / dt`; `0` for a track seen in one frame only.
//! - missing `yaw`: `atan2(dy, dx)` of that difference. Where the difference
//!   is zero (the agent stands still), the heading of the nearest earlier
//!   nonzero difference of the track is kept; if there is none, the nearest
//!   later one; a track that never moves, or is seen once, has yaw `0`.
//!
//! Every feature at a masked-out position is `0`.
//!
//! # Errors
//! One [`Error::Invalid`](crate::Error::Invalid) (what: `"window"`) lists every problem at once:
//! each detection with a non-finite `t`, `x`, `y`, `v` or `yaw` (checked for
//! every detection, also those outside the window), each detection that
//! duplicates an earlier one of the same track in the same frame, and frame
//! times that are not exactly `t_obs` finite, strictly ascending values.

use crate::error::{Problems, Result};
use crate::scene::{Profile, TimedDetection};

/// The `what` of every error this module returns.
const WHAT: &str = "window";

/// A slot-ordered observation window, the IA-TCNN input for one scene.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Window {
    /// Number of agent slots.
    pub n_max: usize,
    /// Number of observed frames.
    pub t_obs: usize,
    /// Features per agent and frame: 2 `(x, y)` or 5 `(x, y, v, qw, qz)`.
    pub features: usize,
    /// `[n_max, t_obs, features]`, zeros where the mask is 0.
    pub data: Vec<f32>,
    /// `[n_max, t_obs]`, 1.0 where the slot's agent was detected in that frame.
    pub mask: Vec<f32>,
    /// Track id in each slot (`None` = empty slot).
    pub slots: Vec<Option<u64>>,
    /// Track ids that did not fit in `n_max` slots, in the slot order they
    /// would have had.
    pub dropped: Vec<u64>,
    /// The `t_obs` frame times used, ascending.
    pub frame_times: Vec<f64>,
    /// Leading frames whose times were extrapolated, not observed (a
    /// window of fewer frames than `t_obs`); their spacing says nothing
    /// about the tracker's frame rate.
    pub extrapolated_frames: usize,
    /// Detections that were never stored, so appear in no slot and not in
    /// `dropped`: the most any one frame of the window had beyond the
    /// tracker's per-frame capacity (a lower bound on the agents missing;
    /// 0 for windows built from a list of detections).
    pub over_capacity: usize,
}

impl Window {
    /// Features of `slot` at `frame` (`features` values).
    pub fn feature(&self, slot: usize, frame: usize) -> &[f32] {
        let base = (slot * self.t_obs + frame) * self.features;
        &self.data[base..base + self.features]
    }

    /// Whether the agent in `slot` was detected at `frame`.
    pub fn valid(&self, slot: usize, frame: usize) -> bool {
        self.mask[slot * self.t_obs + frame] != 0.0
    }
}

/// Builds [`Window`]s of a fixed shape from tracked detections.
#[derive(Clone, Copy, Debug)]
pub struct WindowBuilder {
    /// Number of agent slots, at least 1.
    pub n_max: usize,
    /// Number of observed frames, at least 1.
    pub t_obs: usize,
    /// The features: `(x, y)` or `(x, y, v, qw, qz)`.
    pub profile: Profile,
    /// Largest distance in seconds between a detection's `t` and the time of
    /// the frame it belongs to; finite and non-negative.
    pub time_tolerance: f64,
}

impl WindowBuilder {
    /// A builder for `n_max` slots and `t_obs` frames (both at least 1), with
    /// `time_tolerance` 1e-6 s.
    pub fn new(n_max: usize, t_obs: usize, profile: Profile) -> Result<Self> {
        let b = WindowBuilder {
            n_max,
            t_obs,
            profile,
            time_tolerance: 1e-6,
        };
        let mut problems = Problems::new();
        b.check_shape(&mut problems);
        problems.into_result(WHAT)?;
        Ok(b)
    }

    /// Features per agent and frame: 2 for `xy`, 5 for `pose`.
    pub fn features(&self) -> usize {
        self.profile.features()
    }

    /// Window over the given frame times (ascending, exactly `t_obs` of
    /// them); a detection belongs to the frame whose time is within
    /// `time_tolerance` of its `t`.
    pub fn build(&self, detections: &[TimedDetection], frame_times: &[f64]) -> Result<Window> {
        let mut out = Window::default();
        self.build_into(detections, frame_times, &mut out)?;
        Ok(out)
    }

    /// Window over the last `t_obs` distinct detection times.
    ///
    /// Detection times closer than `time_tolerance` to a later one count as
    /// the same frame, whose time is the latest of them. With fewer than
    /// `t_obs` distinct times, the available frames are the *last* ones of
    /// the window and the first frames are empty; their times are
    /// extrapolated backwards at the mean frame period (1 s when fewer than
    /// two frames exist; a window without detections ends at time 0).
    pub fn build_latest(&self, detections: &[TimedDetection]) -> Result<Window> {
        let mut problems = Problems::new();
        self.check_shape(&mut problems);
        problems.into_result(WHAT)?;

        let mut times: Vec<f64> = detections
            .iter()
            .map(|d| d.t)
            .filter(|t| t.is_finite())
            .collect();
        times.sort_unstable_by(|a, b| b.total_cmp(a));
        // Distinct frames, newest first.
        let mut frames: Vec<f64> = Vec::with_capacity(self.t_obs);
        for t in times {
            if frames.len() == self.t_obs {
                break;
            }
            match frames.last() {
                Some(&last) if last - t <= self.time_tolerance => {}
                _ => frames.push(t),
            }
        }
        frames.reverse();
        if frames.len() < self.t_obs {
            let mut all = Vec::with_capacity(self.t_obs);
            let (first, last) = (frames.first().copied(), frames.last().copied());
            leading_frame_times(self.t_obs, frames.len(), first.zip(last), &mut all);
            all.extend_from_slice(&frames);
            let extrapolated = self.t_obs - frames.len();
            frames = all;
            let mut w = self.build(detections, &frames)?;
            w.extrapolated_frames = extrapolated;
            return Ok(w);
        }
        self.build(detections, &frames)
    }

    /// Same as [`build`](Self::build), but writes into `out`, reusing its
    /// vectors: once they have grown to the scene's size, no allocation
    /// happens. On error every vector of `out` is left empty (capacity
    /// kept), so a stale window cannot pass for a fresh one.
    pub fn build_into(
        &self,
        detections: &[TimedDetection],
        frame_times: &[f64],
        out: &mut Window,
    ) -> Result<()> {
        out.extrapolated_frames = 0;
        out.over_capacity = 0;
        let result = self.fill(detections, frame_times, out);
        if result.is_err() {
            out.data.clear();
            out.mask.clear();
            out.slots.clear();
            out.dropped.clear();
            out.frame_times.clear();
        }
        result
    }

    /// Problems with the builder's own fields.
    fn check_shape(&self, problems: &mut Problems) {
        if self.n_max == 0 {
            problems.push("n_max must be at least 1, got 0");
        }
        if self.t_obs == 0 {
            problems.push("t_obs must be at least 1, got 0");
        }
        if !(self.time_tolerance.is_finite() && self.time_tolerance >= 0.0) {
            problems.push(format!(
                "time_tolerance must be finite and non-negative, got {}",
                self.time_tolerance
            ));
        }
        if self
            .n_max
            .checked_mul(self.t_obs)
            .and_then(|n| n.checked_mul(self.features()))
            .is_none()
        {
            problems.push(format!(
                "window of {} slots x {} frames does not fit in memory",
                self.n_max, self.t_obs
            ));
        }
    }

    /// Problems with the frame times.
    fn check_frame_times(&self, frame_times: &[f64], problems: &mut Problems) {
        if frame_times.len() != self.t_obs {
            problems.push(format!(
                "frame_times has {} values, t_obs is {}",
                frame_times.len(),
                self.t_obs
            ));
        }
        for (i, &t) in frame_times.iter().enumerate() {
            if !t.is_finite() {
                problems.push(format!("frame_times[{i}] = {t} is not finite"));
            }
        }
        for (i, w) in frame_times.windows(2).enumerate() {
            if w[0].is_finite() && w[1].is_finite() && w[1] <= w[0] {
                problems.push(format!(
                    "frame_times[{}] = {} is not after frame_times[{i}] = {}",
                    i + 1,
                    w[1],
                    w[0]
                ));
            }
        }
    }

    /// The whole build; `out` may be left half-written on error.
    fn fill(
        &self,
        detections: &[TimedDetection],
        frame_times: &[f64],
        out: &mut Window,
    ) -> Result<()> {
        let mut problems = Problems::new();
        self.check_shape(&mut problems);
        self.check_frame_times(frame_times, &mut problems);
        let frames_ok = problems.is_empty();
        for (i, d) in detections.iter().enumerate() {
            check_detection(i, d, &mut problems);
        }

        let tol = self.time_tolerance;
        let frame = |j: u64| -> Option<usize> {
            let d = &detections[j as usize];
            if finite(d) {
                frame_of(d.t, frame_times, tol)
            } else {
                None
            }
        };

        // Scratch, held in `out.dropped` until the slots are filled: indices
        // of the detections inside the window, sorted by (track, frame, index).
        let order = &mut out.dropped;
        order.clear();
        if frames_ok {
            order.extend((0..detections.len() as u64).filter(|&j| frame(j).is_some()));
        }
        order.sort_unstable_by_key(|&j| (detections[j as usize].detection.track_id, frame(j), j));

        // Duplicates: same track and frame as the run's first detection.
        let mut run = 0;
        for k in 1..order.len() {
            let (a, b) = (order[run], order[k]);
            let (da, db) = (&detections[a as usize], &detections[b as usize]);
            if da.detection.track_id == db.detection.track_id && frame(a) == frame(b) {
                let f = frame(b).unwrap_or(0);
                problems.push(format!(
                    "detection {b} (track {}): duplicate of detection {a} in frame {f} (t = {})",
                    db.detection.track_id, frame_times[f]
                ));
            } else {
                run = k;
            }
        }
        problems.into_result(WHAT)?;

        // Agents in slot order: by first frame, then track id. Within a
        // track the order is by frame, so a track's first entry holds its
        // first frame; tracks come in ascending id.
        let slots = &mut out.slots;
        slots.clear();
        for f in 0..self.t_obs {
            let mut prev: Option<u64> = None;
            for &j in order.iter() {
                let id = detections[j as usize].detection.track_id;
                if prev != Some(id) {
                    prev = Some(id);
                    if frame(j) == Some(f) {
                        slots.push(Some(id));
                    }
                }
            }
        }

        let (n, t_obs, nf) = (self.n_max, self.t_obs, self.features());
        out.n_max = n;
        out.t_obs = t_obs;
        out.features = nf;
        out.data.clear();
        out.data.resize(n * t_obs * nf, 0.0);
        out.mask.clear();
        out.mask.resize(n * t_obs, 0.0);
        let kept = slots.len().min(n);
        for (r, slot) in slots.iter().take(kept).enumerate() {
            let Some(id) = *slot else { continue };
            let start = order.partition_point(|&j| detections[j as usize].detection.track_id < id);
            for &j in order[start..]
                .iter()
                .take_while(|&&j| detections[j as usize].detection.track_id == id)
            {
                let d = &detections[j as usize].detection;
                let Some(f) = frame(j) else { continue };
                out.mask[r * t_obs + f] = 1.0;
                let px = &mut out.data[(r * t_obs + f) * nf..(r * t_obs + f + 1) * nf];
                px[0] = d.x;
                px[1] = d.y;
                if self.profile == Profile::Pose {
                    // NaN marks a value still to derive; inputs are finite.
                    px[2] = d.v.unwrap_or(f32::NAN);
                    match d.yaw {
                        Some(yaw) => {
                            let half = f64::from(yaw) / 2.0;
                            px[3] = half.cos() as f32;
                            px[4] = half.sin() as f32;
                        }
                        None => px[3] = f32::NAN,
                    }
                }
            }
        }

        out.dropped.clear();
        out.dropped
            .extend(out.slots.iter().skip(n).map(|s| s.unwrap_or_default()));
        out.slots.truncate(n);
        out.slots.resize(n, None);
        out.frame_times.clear();
        out.frame_times.extend_from_slice(frame_times);

        if self.profile == Profile::Pose {
            for r in 0..kept {
                derive_pose(out, r);
            }
        }
        Ok(())
    }
}

/// Whether every value of `timed` is finite.
fn finite(timed: &TimedDetection) -> bool {
    let d = &timed.detection;
    timed.t.is_finite()
        && d.x.is_finite()
        && d.y.is_finite()
        && d.v.is_none_or(f32::is_finite)
        && d.yaw.is_none_or(f32::is_finite)
}

/// Records the non-finite fields of detection `i`.
fn check_detection(i: usize, timed: &TimedDetection, problems: &mut Problems) {
    if finite(timed) {
        return;
    }
    let mut bad = Vec::new();
    if !timed.t.is_finite() {
        bad.push(format!("t = {}", timed.t));
    }
    let d = &timed.detection;
    for (name, v) in [
        ("x", Some(d.x)),
        ("y", Some(d.y)),
        ("v", d.v),
        ("yaw", d.yaw),
    ] {
        if let Some(v) = v.filter(|v| !v.is_finite()) {
            bad.push(format!("{name} = {v}"));
        }
    }
    problems.push(format!(
        "detection {i} (track {}): non-finite {}",
        d.track_id,
        bad.join(", ")
    ));
}

/// The frame nearest to `t` within `tol`; the earlier one on a tie.
fn frame_of(t: f64, frame_times: &[f64], tol: f64) -> Option<usize> {
    let i = frame_times.partition_point(|&ft| ft < t);
    let after = frame_times.get(i).map(|&ft| (i, ft - t));
    let before = i.checked_sub(1).map(|k| (k, t - frame_times[k]));
    let best = match (before, after) {
        (Some(b), Some(a)) => {
            if a.1 < b.1 {
                a
            } else {
                b
            }
        }
        (Some(b), None) => b,
        (None, Some(a)) => a,
        (None, None) => return None,
    };
    (best.1 <= tol).then_some(best.0)
}

/// Fills the NaN-marked speeds and headings of slot `r` from its positions.
fn derive_pose(w: &mut Window, r: usize) {
    for f in 0..w.t_obs {
        if w.mask[r * w.t_obs + f] == 0.0 {
            continue;
        }
        let b = (r * w.t_obs + f) * w.features;
        if w.data[b + 2].is_nan() {
            w.data[b + 2] = Track { w, r }.speed(f);
        }
        if w.data[b + 3].is_nan() {
            let half = Track { w, r }.heading(f) / 2.0;
            w.data[b + 3] = half.cos() as f32;
            w.data[b + 4] = half.sin() as f32;
        }
    }
}

/// One slot's observed positions, for finite differences.
struct Track<'a> {
    w: &'a Window,
    r: usize,
}

impl Track<'_> {
    fn seen(&self, f: usize) -> bool {
        self.w.mask[self.r * self.w.t_obs + f] != 0.0
    }

    fn prev(&self, f: usize) -> Option<usize> {
        (0..f).rev().find(|&g| self.seen(g))
    }

    fn next(&self, f: usize) -> Option<usize> {
        (f + 1..self.w.t_obs).find(|&g| self.seen(g))
    }

    /// The frames of the difference used at `f`: (earlier, later).
    fn pair(&self, f: usize) -> Option<(usize, usize)> {
        self.prev(f)
            .map(|p| (p, f))
            .or_else(|| self.next(f).map(|n| (f, n)))
    }

    fn delta(&self, (a, b): (usize, usize)) -> (f64, f64) {
        let pos = |f: usize| {
            let i = (self.r * self.w.t_obs + f) * self.w.features;
            (f64::from(self.w.data[i]), f64::from(self.w.data[i + 1]))
        };
        let (pa, pb) = (pos(a), pos(b));
        (pb.0 - pa.0, pb.1 - pa.1)
    }

    /// `atan2(dy, dx)` of a nonzero difference.
    fn direction(&self, p: (usize, usize)) -> Option<f64> {
        let (dx, dy) = self.delta(p);
        (dx != 0.0 || dy != 0.0).then(|| dy.atan2(dx))
    }

    fn speed(&self, f: usize) -> f32 {
        match self.pair(f) {
            Some(p) => {
                let (dx, dy) = self.delta(p);
                let dt = self.w.frame_times[p.1] - self.w.frame_times[p.0];
                (dx.hypot(dy) / dt) as f32
            }
            None => 0.0,
        }
    }

    /// Heading at `f`: its own difference's direction, else the nearest
    /// earlier nonzero one, else the nearest later one, else 0.
    fn heading(&self, f: usize) -> f64 {
        let Some(own) = self.pair(f) else {
            return 0.0;
        };
        if let Some(h) = self.direction(own) {
            return h;
        }
        let mut b = own.0;
        while let Some(a) = self.prev(b) {
            if let Some(h) = self.direction((a, b)) {
                return h;
            }
            b = a;
        }
        let mut a = own.1;
        while let Some(n) = self.next(a) {
            if let Some(h) = self.direction((a, n)) {
                return h;
            }
            a = n;
        }
        0.0
    }
}

/// Appends the times of the frames a window of `t_obs` lacks before its
/// `stored` known ones (oldest and newest in `known`): extrapolated
/// backwards at the known frames' mean period, 1 s when only one is known;
/// with none known, all `t_obs` times `-(t_obs - 1) ..= 0`.
pub(crate) fn leading_frame_times(
    t_obs: usize,
    stored: usize,
    known: Option<(f64, f64)>,
    out: &mut Vec<f64>,
) {
    let Some((first, last)) = known.filter(|_| stored > 0) else {
        out.extend((0..t_obs).map(|i| i as f64 - (t_obs - 1) as f64));
        return;
    };
    let period = if stored == 1 {
        1.0
    } else {
        (last - first) / (stored - 1) as f64
    };
    let missing = t_obs.saturating_sub(stored);
    out.extend((0..missing).map(|i| first - period * (missing - i) as f64));
}
