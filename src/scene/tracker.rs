//! The streaming observation window the robot loop feeds every tick.
//!
//! [`TrackerWindow`] keeps the last `t_obs` frames of the robot's tracker in
//! a ring preallocated by [`TrackerWindow::new`] (`t_obs` frames of at most
//! `max_detections` detections each) and turns them into the slot-ordered
//! IA-TCNN [`Window`] with [`WindowBuilder::build_into`]; slot order, masks,
//! dropped agents and pose features are exactly those of the batch builder
//! (`docs/contract.md#window`, and [`crate::scene::window`]). After
//! construction, neither [`push_frame`](TrackerWindow::push_frame) nor
//! [`window`](TrackerWindow::window) allocates on success (only errors
//! allocate, for their messages).
//!
//! # Frames
//! Every pushed frame is one frame of the window, with the pushed time, even
//! when it holds no detection. Times must be finite and strictly increasing
//! (until [`clear`](TrackerWindow::clear)). With fewer than `t_obs` stored
//! frames, the stored ones are the *last* frames of the window, the first
//! frames are empty and their times are extrapolated backwards at the mean
//! stored frame period (1 s with one stored frame), the rule of
//! [`WindowBuilder::build_latest`]; with no stored frame the window's times
//! are `-(t_obs - 1), ..., -1, 0`. [`Window::extrapolated_frames`] counts
//! those leading frames.
//!
//! # Capacity
//! A frame keeps its first `max_detections` detections; the others are
//! counted in [`PushReport::over_capacity`] and, while the frame is in the
//! window, in [`Window::over_capacity`], never silently lost. They are
//! still checked (finite values, not repeating a kept detection's track), so
//! a broken tracker is noticed, but they are not stored.
//!
//! # Classes
//! [`Detection::class`] is carried, not read by the window;
//! [`TrackerWindow::slot_classes`] gives, per slot of the last built
//! window, the class of that agent's newest detection in the window.
//!
//! # Example
//! ```
//! use streetcross::scene::tracker::{PushReport, TrackerWindow};
//! use streetcross::scene::{AgentClass, Detection, Profile};
//!
//! # fn main() -> streetcross::Result<()> {
//! // 4 slots, 8 frames, (x, y) features, at most 32 detections per frame.
//! let mut tracker = TrackerWindow::new(4, 8, Profile::Xy, 32)?;
//! for tick in 0..10 {
//!     let walker = Detection {
//!         track_id: 7,
//!         class: AgentClass::Pedestrian,
//!         x: 0.5 * tick as f32,
//!         y: 2.0,
//!         v: None,
//!         yaw: None,
//!     };
//!     let report = tracker.push_frame(tick as f64 * 0.4, &[walker])?;
//!     assert_eq!(report, PushReport { accepted: 1, over_capacity: 0 });
//! }
//! let window = tracker.window()?; // no allocation after the first call
//! assert_eq!(window.slots[0], Some(7));
//! assert_eq!(window.feature(0, 7), &[4.5, 2.0]); // tick 9, the newest frame
//! assert_eq!(tracker.slot_classes()[0], Some(AgentClass::Pedestrian));
//! # Ok(())
//! # }
//! ```

use crate::error::{Error, Problems, Result};
use crate::scene::window::{Window, WindowBuilder, leading_frame_times};
use crate::scene::{AgentClass, Detection, Profile, TimedDetection};

/// The `what` of every error this module returns.
const WHAT: &str = "tracker";

/// What happened to a pushed frame. Detections over capacity are also
/// carried into the built [`Window::over_capacity`], so a decision on the
/// window knows of them even when this report is dropped.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[must_use = "detections over capacity are agents the network will not see"]
pub struct PushReport {
    /// Detections kept: the first `max_detections` of the frame.
    pub accepted: usize,
    /// Detections beyond the per-frame capacity, not stored.
    pub over_capacity: usize,
}

/// The last `t_obs` tracker frames, in bounded preallocated memory, and the
/// IA-TCNN [`Window`] built from them. See the [module docs](self).
#[derive(Clone, Debug)]
pub struct TrackerWindow {
    builder: WindowBuilder,
    max_detections: usize,
    /// `t_obs` frames of `max_detections` detections, frame `k` at
    /// `k * max_detections`.
    ring: Vec<Detection>,
    /// Detections stored per ring frame.
    counts: Vec<usize>,
    /// Time of each ring frame.
    times: Vec<f64>,
    /// Detections over capacity of each ring frame.
    over: Vec<usize>,
    /// Ring index of the oldest stored frame.
    oldest: usize,
    /// Number of stored frames, at most `t_obs`.
    stored: usize,
    /// `(track_id, index)` of a pushed frame's kept detections, for the
    /// duplicate check.
    seen: Vec<(u64, usize)>,
    /// The stored detections flattened for the builder, oldest frame first.
    flat: Vec<TimedDetection>,
    /// The `t_obs` frame times handed to the builder.
    frame_times: Vec<f64>,
    /// `(track_id, age, class)` of every stored detection (age 0 = newest
    /// frame), sorted to find each slot's newest class.
    classes: Vec<(u64, usize, AgentClass)>,
    window: Window,
    slot_classes: Vec<Option<AgentClass>>,
    /// Whether `window` and `slot_classes` are built from the stored frames.
    fresh: bool,
}

impl TrackerWindow {
    /// Keeps the last `t_obs` frames; each frame holds at most
    /// `max_detections` (capacity allocated once, here). `n_max`, `t_obs`
    /// and `max_detections` must be at least 1; every problem is listed in
    /// one [`Error::Invalid`] (what: `"tracker"`).
    pub fn new(
        n_max: usize,
        t_obs: usize,
        profile: Profile,
        max_detections: usize,
    ) -> Result<Self> {
        let mut problems = Problems::new();
        let builder = match WindowBuilder::new(n_max, t_obs, profile) {
            Ok(b) => Some(b),
            Err(e) => {
                for p in e.problems() {
                    problems.push(p.clone());
                }
                None
            }
        };
        if max_detections == 0 {
            problems.push("max_detections must be at least 1, got 0");
        }
        let total = t_obs.checked_mul(max_detections);
        if total.is_none() {
            problems.push(format!(
                "{t_obs} frames x {max_detections} detections do not fit in memory"
            ));
        }
        let (Some(mut builder), Some(total), true) = (builder, total, problems.is_empty()) else {
            // `problems` is not empty here; the fallback only avoids a panic.
            return problems
                .into_result(WHAT)
                .and(Err(Error::invalid(WHAT, "invalid shape")));
        };
        // Each detection carries exactly its frame's time.
        builder.time_tolerance = 0.0;
        let features = builder.features();
        let cells = n_max * t_obs;

        let blank = Detection {
            track_id: 0,
            class: AgentClass::Other,
            x: 0.0,
            y: 0.0,
            v: None,
            yaw: None,
        };
        let mut ring = reserve(total, "frame ring")?;
        ring.resize(total, blank);
        let mut counts = reserve(t_obs, "frame counts")?;
        counts.resize(t_obs, 0);
        let mut times = reserve(t_obs, "frame times")?;
        times.resize(t_obs, 0.0);
        let mut over = reserve(t_obs, "over-capacity counts")?;
        over.resize(t_obs, 0);
        // The window's vectors at the largest size `build_into` can need
        // (`slots` and `dropped` hold up to one entry per stored detection
        // while it works), so even the first build allocates nothing.
        let window = Window {
            data: reserve(cells * features, "window data")?,
            mask: reserve(cells, "window mask")?,
            slots: reserve(total.max(n_max), "window slots")?,
            dropped: reserve(total, "window dropped")?,
            frame_times: reserve(t_obs, "window frame times")?,
            ..Window::default()
        };
        Ok(TrackerWindow {
            builder,
            max_detections,
            ring,
            counts,
            times,
            over,
            oldest: 0,
            stored: 0,
            seen: reserve(max_detections, "duplicate check")?,
            flat: reserve(total, "flattened detections")?,
            frame_times: reserve(t_obs, "frame times")?,
            classes: reserve(total, "slot classes")?,
            window,
            slot_classes: reserve(n_max, "slot classes")?,
            fresh: false,
        })
    }

    /// Adds a frame at time `t` (seconds), dropping the oldest stored frame
    /// once `t_obs` are stored. Allocates nothing on success.
    ///
    /// The frame is rejected whole, with one [`Error::Invalid`] (what:
    /// `"tracker"`) listing every problem and the window unchanged, when `t`
    /// is non-finite or not after the last accepted time (`"duplicate
    /// timestamp"`, `"out of order: t=.. after .."`), when a detection has a
    /// non-finite `x`, `y`, `v` or `yaw` (naming its index and track id), or
    /// when a track appears twice in the frame.
    pub fn push_frame(&mut self, t: f64, detections: &[Detection]) -> Result<PushReport> {
        let kept = detections.len().min(self.max_detections);
        let mut problems = Problems::new();
        if !t.is_finite() {
            problems.push(format!("non-finite timestamp t={t}"));
        } else if let Some(last) = self.latest_time() {
            if t == last {
                problems.push(format!(
                    "duplicate timestamp t={t}: the last accepted frame has the same time"
                ));
            } else if t < last {
                problems.push(format!("out of order: t={t} after {last}"));
            }
        }
        for (i, d) in detections.iter().enumerate() {
            check_finite(i, d, &mut problems);
        }
        self.check_duplicates(detections, kept, &mut problems);
        problems.into_result(WHAT)?;

        let t_obs = self.builder.t_obs;
        let slot = if self.stored < t_obs {
            self.stored += 1;
            (self.oldest + self.stored - 1) % t_obs
        } else {
            let s = self.oldest;
            self.oldest = (self.oldest + 1) % t_obs;
            s
        };
        let base = slot * self.max_detections;
        self.ring[base..base + kept].copy_from_slice(&detections[..kept]);
        self.counts[slot] = kept;
        self.times[slot] = t;
        self.over[slot] = detections.len() - kept;
        self.fresh = false;
        Ok(PushReport {
            accepted: kept,
            over_capacity: detections.len() - kept,
        })
    }

    /// The slot-ordered window over the stored frames, built into an internal
    /// [`Window`] with [`WindowBuilder::build_into`] (rebuilt only when frames
    /// changed since the last call). With fewer than `t_obs` stored frames
    /// the first frames are empty (see the [module docs](self)). No
    /// allocation after construction.
    ///
    /// Fails only when the builder refuses the frame times, e.g. extrapolated
    /// times that overflow `f64`; the built window and
    /// [`slot_classes`](Self::slot_classes) are then empty.
    pub fn window(&mut self) -> Result<&Window> {
        if !self.fresh {
            self.rebuild()?;
            self.fresh = true;
        }
        Ok(&self.window)
    }

    /// Class of the agent in each slot of the last built window (`None` for
    /// empty slots): the class of its newest detection in the window. Empty
    /// before the first successful [`window`](Self::window) call.
    pub fn slot_classes(&self) -> &[Option<AgentClass>] {
        &self.slot_classes
    }

    /// Time of the newest stored frame, `None` when none is stored.
    pub fn latest_time(&self) -> Option<f64> {
        (self.stored > 0).then(|| self.times[self.ring_index(self.stored - 1)])
    }

    /// Number of stored frames, at most `t_obs`.
    pub fn frames(&self) -> usize {
        self.stored
    }

    /// Forgets every stored frame; the next frame may have any finite time
    /// and the next [`window`](Self::window) is empty. Allocates and frees
    /// nothing.
    pub fn clear(&mut self) {
        self.stored = 0;
        self.oldest = 0;
        self.fresh = false;
    }

    /// Number of agent slots.
    pub fn n_max(&self) -> usize {
        self.builder.n_max
    }

    /// Number of frames kept and observed.
    pub fn t_obs(&self) -> usize {
        self.builder.t_obs
    }

    /// The window's features: `(x, y)` or `(x, y, v, qw, qz)`.
    pub fn profile(&self) -> Profile {
        self.builder.profile
    }

    /// Most detections a frame keeps.
    pub fn max_detections(&self) -> usize {
        self.max_detections
    }

    /// Ring index of the `k`-th stored frame, oldest first.
    fn ring_index(&self, k: usize) -> usize {
        (self.oldest + k) % self.builder.t_obs
    }

    /// Records every track repeated within `detections`: among the kept
    /// ones, and each over-capacity detection repeating a kept track.
    /// Over-capacity detections are not compared among themselves (they are
    /// not stored), which keeps the check allocation-free.
    fn check_duplicates(&mut self, detections: &[Detection], kept: usize, problems: &mut Problems) {
        let seen = &mut self.seen;
        seen.clear();
        seen.extend(
            detections[..kept]
                .iter()
                .enumerate()
                .map(|(i, d)| (d.track_id, i)),
        );
        seen.sort_unstable();
        let mut run = 0;
        for k in 1..seen.len() {
            let ((id, first), (other, i)) = (seen[run], seen[k]);
            if id == other {
                problems.push(format!(
                    "detection {i} (track {id}): duplicate track, already detection {first} of this frame"
                ));
            } else {
                run = k;
            }
        }
        for (i, d) in detections.iter().enumerate().skip(kept) {
            let k = seen.partition_point(|&(id, _)| id < d.track_id);
            if let Some(&(id, first)) = seen.get(k).filter(|e| e.0 == d.track_id) {
                problems.push(format!(
                    "detection {i} (track {id}): duplicate track, already detection {first} of this frame"
                ));
            }
        }
    }

    /// Builds `window` and `slot_classes` from the stored frames.
    fn rebuild(&mut self) -> Result<()> {
        let (t_obs, cap) = (self.builder.t_obs, self.max_detections);
        self.fill_frame_times();
        self.flat.clear();
        self.classes.clear();
        for k in 0..self.stored {
            let r = self.ring_index(k);
            let t = self.times[r];
            let frame = &self.ring[r * cap..r * cap + self.counts[r]];
            let age = self.stored - 1 - k;
            self.flat.extend(
                frame
                    .iter()
                    .map(|&detection| TimedDetection { t, detection }),
            );
            self.classes
                .extend(frame.iter().map(|d| (d.track_id, age, d.class)));
        }
        debug_assert_eq!(self.frame_times.len(), t_obs);

        self.slot_classes.clear();
        self.builder
            .build_into(&self.flat, &self.frame_times, &mut self.window)?;
        self.window.extrapolated_frames = t_obs - self.stored;
        self.window.over_capacity = (0..self.stored)
            .map(|k| self.over[self.ring_index(k)])
            .max()
            .unwrap_or(0);
        // Per track, the newest detection comes first.
        self.classes.sort_unstable();
        let classes = &self.classes;
        self.slot_classes
            .extend(self.window.slots.iter().map(|slot| {
                let id = (*slot)?;
                let k = classes.partition_point(|e| e.0 < id);
                classes.get(k).filter(|e| e.0 == id).map(|e| e.2)
            }));
        Ok(())
    }

    /// The window's frame times: the stored ones, preceded by the missing
    /// leading ones as [`WindowBuilder::build_latest`] extrapolates them.
    fn fill_frame_times(&mut self) {
        let (t_obs, stored) = (self.builder.t_obs, self.stored);
        self.frame_times.clear();
        let known = (stored > 0).then(|| {
            (
                self.times[self.ring_index(0)],
                self.times[self.ring_index(stored - 1)],
            )
        });
        leading_frame_times(t_obs, stored, known, &mut self.frame_times);
        for k in 0..stored {
            let t = self.times[self.ring_index(k)];
            self.frame_times.push(t);
        }
    }
}

/// Records the non-finite fields of detection `i`.
fn check_finite(i: usize, d: &Detection, problems: &mut Problems) {
    let fields = [
        ("x", Some(d.x)),
        ("y", Some(d.y)),
        ("v", d.v),
        ("yaw", d.yaw),
    ];
    if fields.iter().all(|(_, v)| v.is_none_or(f32::is_finite)) {
        return;
    }
    let bad: Vec<String> = fields
        .iter()
        .filter_map(|&(name, v)| {
            v.filter(|v| !v.is_finite())
                .map(|v| format!("{name} = {v}"))
        })
        .collect();
    problems.push(format!(
        "detection {i} (track {}): non-finite {}",
        d.track_id,
        bad.join(", ")
    ));
}

/// An empty vector with room for exactly `n` values, or an error naming
/// `what` if the memory cannot be had.
fn reserve<T>(n: usize, what: &str) -> Result<Vec<T>> {
    let mut v = Vec::new();
    v.try_reserve_exact(n).map_err(|e| {
        Error::invalid(
            WHAT,
            format!("cannot allocate the {what} ({n} values): {e}"),
        )
    })?;
    Ok(v)
}
