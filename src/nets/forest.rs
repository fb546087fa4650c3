//! The random forest baseline (Radwan et al., IROS 2017): a binary
//! classifier over per-object features of the tracked traffic participants
//! (`docs/contract.md#ncp-and-the-random-forest`).
//!
//! Two halves:
//! - [`tick_features`] / [`tick_features_into`]: the feature vector of one
//!   tick, computed from the robot's observation window, the agents'
//!   classes and the light reading. This is the only implementation: the
//!   trainer reads these features from the engine
//!   (`streetcross export-crossing`), so training and inference cannot
//!   drift apart.
//! - [`Forest`]: scikit-learn's `RandomForestClassifier` exported as flat
//!   node arrays, checked at load (indices in range, no cycles, bounded
//!   depth, the feature count of the config) and evaluated exactly as
//!   `predict_proba` does: `x[feature] <= threshold` goes left, P(cross) is
//!   the mean over the trees of the leaves' class-0 fractions.

use crate::error::{Error, Problems, Result};
use crate::io::weights::{TensorTaker, WeightFile};
use crate::kernels::calibrate::Selection;
use crate::kernels::isa::Isa;
use crate::nets::config::{FeatureConfig, ForestConfig, NetworkConfig, NetworkKind};
use crate::nets::layers::build_from_file;
use crate::scene::window::Window;
use crate::scene::{AgentClass, Corridor};

/// Values per tick before the objects: L light probabilities, then these.
pub const TICK_VALUES: usize = 3;

/// Values per object.
pub const OBJECT_VALUES: usize = 13;

/// The distance of an absent object, and the cap on every distance, metres:
/// far beyond any tracker's range, so "absent" reads as "far away".
pub const DISTANCE_CAP: f32 = 1000.0;

/// The deepest tree accepted; deeper files are refused at load. Fitted
/// forests stay far below (sklearn's depth grows with log2 of the samples).
pub const MAX_TREE_DEPTH: usize = 4096;

impl FeatureConfig {
    /// This config with the corridor of the crossing at hand: a forest
    /// file's `features.corridor` is a default, while a robot knows each
    /// crossing's corridor from its map.
    pub fn with_corridor(&self, corridor: Corridor) -> FeatureConfig {
        FeatureConfig { corridor, ..*self }
    }
}

/// Length of the feature vector: `L + 3 + 13 M`.
pub fn feature_count(config: &FeatureConfig) -> usize {
    config.light_classes + TICK_VALUES + OBJECT_VALUES * config.objects
}

/// The name of every feature, in vector order (for `inspect`, the trainer's
/// column names and feature importances).
pub fn feature_names(config: &FeatureConfig) -> Vec<String> {
    let mut names: Vec<String> = (0..config.light_classes)
        .map(|i| format!("light_prob_{i}"))
        .collect();
    names.extend(
        ["has_image", "agents_now", "vehicles_in_corridor"]
            .iter()
            .map(|s| s.to_string()),
    );
    for k in 0..config.objects {
        for field in OBJECT_FIELDS {
            names.push(format!("object_{k}.{field}"));
        }
    }
    names
}

/// The per-object fields, in vector order.
const OBJECT_FIELDS: [&str; OBJECT_VALUES] = [
    "present",
    "x",
    "y",
    "vx",
    "vy",
    "speed",
    "distance",
    "t_enter",
    "t_leave",
    "is_pedestrian",
    "is_cyclist",
    "is_car",
    "is_other",
];

/// One object's kinematics at the newest frame.
#[derive(Clone, Copy, Debug)]
struct Object {
    x: f32,
    y: f32,
    vx: f32,
    vy: f32,
    distance: f32,
    t_enter: f32,
    t_leave: f32,
}

/// The feature vector of one tick (`docs/contract.md#forest-features`).
///
/// `window` is in the robot frame (robot at (0, 0) facing +x); `classes`
/// holds the class of every slot (`window.n_max` entries, those of empty
/// slots unused); `light_probs` is AtteNet's softmax over `L =
/// config.light_classes` classes, `None` when the camera has no image.
pub fn tick_features(
    window: &Window,
    classes: &[AgentClass],
    light_probs: Option<&[f32]>,
    config: &FeatureConfig,
) -> Result<Vec<f32>> {
    let mut out = vec![0.0; feature_count(config)];
    tick_features_into(window, classes, light_probs, config, &mut out)?;
    Ok(out)
}

/// [`tick_features`] into `out` (`feature_count(config)` values); allocates
/// nothing.
pub fn tick_features_into(
    window: &Window,
    classes: &[AgentClass],
    light_probs: Option<&[f32]>,
    config: &FeatureConfig,
    out: &mut [f32],
) -> Result<()> {
    check_inputs(window, classes, light_probs, config, out.len())?;
    let l = config.light_classes;
    match light_probs {
        Some(p) => {
            out[..l].copy_from_slice(p);
            out[l] = 1.0;
        }
        None => out[..=l].fill(0.0),
    }
    let newest = window.t_obs - 1;
    let now = window.frame_times[newest];
    let seen_now = (0..window.n_max).filter(|&s| window.valid(s, newest));
    out[l + 1] = seen_now.clone().count() as f32;
    out[l + 2] = seen_now
        .filter(|&s| matches!(classes[s], AgentClass::Car | AgentClass::Cyclist))
        .filter(|&s| {
            let p = window.feature(s, newest);
            config.corridor.contains(p[0], p[1])
        })
        .count() as f32;

    // The M objects by (entry time, distance, slot), chosen by repeated
    // scans so that nothing is allocated: M and N_max are small.
    let mut previous: Option<(f32, f32, usize)> = None;
    for k in 0..config.objects {
        let base = l + TICK_VALUES + k * OBJECT_VALUES;
        let dst = &mut out[base..base + OBJECT_VALUES];
        let mut best: Option<((f32, f32, usize), Object)> = None;
        for slot in 0..window.n_max {
            let Some(o) = object(window, slot, now, config) else {
                continue;
            };
            let key = (o.t_enter, o.distance, slot);
            let after_previous = previous.is_none_or(|p| before(p, key));
            if after_previous && best.is_none_or(|(b, _)| before(key, b)) {
                best = Some((key, o));
            }
        }
        match best {
            Some((key, o)) => {
                previous = Some(key);
                let class = classes[key.2];
                dst[..9].copy_from_slice(&[
                    1.0,
                    o.x,
                    o.y,
                    o.vx,
                    o.vy,
                    o.vx.hypot(o.vy),
                    o.distance,
                    o.t_enter,
                    o.t_leave,
                ]);
                for (d, c) in dst[9..].iter_mut().zip(AgentClass::ALL) {
                    *d = if c == class { 1.0 } else { 0.0 };
                }
            }
            None => {
                dst.fill(0.0);
                dst[6] = DISTANCE_CAP;
                dst[7] = config.horizon;
                dst[8] = config.horizon;
            }
        }
    }
    if let Some(i) = out.iter().position(|v| !v.is_finite()) {
        return Err(Error::invalid(
            "forest features",
            format!("feature {i} is not finite (the window holds values too large)"),
        ));
    }
    Ok(())
}

/// Lexicographic order of (entry time, distance, slot).
fn before(a: (f32, f32, usize), b: (f32, f32, usize)) -> bool {
    a.0.total_cmp(&b.0)
        .then(a.1.total_cmp(&b.1))
        .then(a.2.cmp(&b.2))
        .is_lt()
}

fn check_inputs(
    window: &Window,
    classes: &[AgentClass],
    light_probs: Option<&[f32]>,
    config: &FeatureConfig,
    out_len: usize,
) -> Result<()> {
    let mut problems = Problems::new();
    let cells = window.n_max * window.t_obs;
    if window.t_obs == 0
        || window.features < 2
        || window.mask.len() != cells
        || window.data.len() != cells * window.features
        || window.frame_times.len() != window.t_obs
    {
        problems.push(format!(
            "window: {} slots x {} frames x {} features needs {} mask values, {} data values \
             and {} frame times, got {}, {} and {}",
            window.n_max,
            window.t_obs,
            window.features,
            cells,
            cells * window.features,
            window.t_obs,
            window.mask.len(),
            window.data.len(),
            window.frame_times.len()
        ));
    }
    if window.frame_times.iter().any(|t| !t.is_finite()) {
        problems.push("window: frame times must be finite");
    }
    if classes.len() != window.n_max {
        problems.push(format!(
            "classes: {} given, the window has {} slots",
            classes.len(),
            window.n_max
        ));
    }
    if let Some(p) = light_probs {
        if p.len() != config.light_classes {
            problems.push(format!(
                "light_probs: {} values, the features hold {} light classes",
                p.len(),
                config.light_classes
            ));
        }
        if p.iter().any(|v| !v.is_finite()) {
            problems.push("light_probs: non-finite values");
        }
    }
    if out_len != feature_count(config) {
        problems.push(format!(
            "output: {out_len} values, the features are {}",
            feature_count(config)
        ));
    }
    problems.into_result("forest features")
}

/// The kinematics of `slot` at the newest frame time `now`, `None` for a
/// slot never observed in the window.
fn object(window: &Window, slot: usize, now: f64, config: &FeatureConfig) -> Option<Object> {
    let mut seen = (0..window.t_obs).rev().filter(|&t| window.valid(slot, t));
    let last = seen.next()?;
    let p = window.feature(slot, last);
    let t_last = window.frame_times[last];
    let (vx, vy) = match seen.next() {
        Some(prev) => {
            let q = window.feature(slot, prev);
            let dt = (t_last - window.frame_times[prev]) as f32;
            if dt > 0.0 {
                ((p[0] - q[0]) / dt, (p[1] - q[1]) / dt)
            } else {
                (0.0, 0.0)
            }
        }
        None => (0.0, 0.0),
    };
    // Held at constant velocity from its last observation to now (no
    // change when it was seen in the newest frame).
    let age = (now - t_last) as f32;
    let (x, y) = (p[0] + vx * age, p[1] + vy * age);
    let (t_enter, t_leave) = corridor_times(x, y, vx, vy, config);
    Some(Object {
        x,
        y,
        vx,
        vy,
        distance: x.hypot(y).min(DISTANCE_CAP),
        t_enter,
        t_leave,
    })
}

/// When an agent at (x, y) moving at (vx, vy) enters and leaves the
/// corridor grown by the margin, capped at the horizon; (horizon, horizon)
/// when it never does within it. Inside now: entry 0.
fn corridor_times(x: f32, y: f32, vx: f32, vy: f32, config: &FeatureConfig) -> (f32, f32) {
    let c = &config.corridor;
    let m = config.margin;
    let h = config.horizon;
    let (x0, x1) = slab(x, vx, c.x_min - m, c.x_max + m);
    let (y0, y1) = slab(y, vy, c.y_min - m, c.y_max + m);
    let enter = x0.max(y0).max(0.0);
    let leave = x1.min(y1);
    if leave < enter || enter >= h {
        return (h, h);
    }
    (enter, leave.min(h))
}

/// The time interval in which `p + v t` lies in `[lo, hi]`: unbounded when
/// it stands inside, empty when it stands outside.
fn slab(p: f32, v: f32, lo: f32, hi: f32) -> (f32, f32) {
    if v == 0.0 {
        if (lo..=hi).contains(&p) {
            (f32::NEG_INFINITY, f32::INFINITY)
        } else {
            (f32::INFINITY, f32::NEG_INFINITY)
        }
    } else {
        let (a, b) = ((lo - p) / v, (hi - p) / v);
        (a.min(b), a.max(b))
    }
}

/// A loaded random forest.
#[derive(Clone, Debug)]
pub struct Forest {
    config: ForestConfig,
    /// `[nodes]` the feature a node tests; `None` at a leaf.
    feature: Vec<Option<u32>>,
    threshold: Vec<f32>,
    left: Vec<u32>,
    right: Vec<u32>,
    p_cross: Vec<f32>,
    roots: Vec<u32>,
    depth: usize,
    leaves: usize,
}

impl Forest {
    /// Loads a forest weight file.
    pub fn load(path: impl AsRef<std::path::Path>) -> Result<Forest> {
        Forest::from_weights(&WeightFile::open(path.as_ref())?)
    }

    /// Builds a forest from an opened weight file; every problem is
    /// reported together.
    pub fn from_weights(file: &WeightFile) -> Result<Forest> {
        let pick = |c| match c {
            NetworkConfig::Forest(c) => Some(c),
            _ => None,
        };
        build_from_file(
            file,
            Isa::Scalar,
            Selection::Rule,
            NetworkKind::Forest,
            pick,
            |c, _, _, take| Forest::build(c, take),
        )
    }

    pub(crate) fn build(config: ForestConfig, take: &mut TensorTaker<'_>) -> Option<Forest> {
        let nodes = match take.shape_of("forest.feature") {
            Some([n]) => *n,
            _ => 1,
        };
        let feature = take.get_i32("forest.feature", &[nodes]);
        let threshold = take.get("forest.threshold", &[nodes]);
        let left = take.get_i32("forest.left", &[nodes]);
        let right = take.get_i32("forest.right", &[nodes]);
        let p_cross = take.get("forest.p_cross", &[nodes]);
        let roots = take.get_i32("forest.roots", &[config.trees]);
        let (feature, threshold, left, right, p_cross, roots) =
            (feature?, threshold?, left?, right?, p_cross?, roots?);
        let n_features = feature_count(&config.features);
        let mut problems = Vec::new();
        let index = |v: i32| usize::try_from(v).ok().filter(|&i| i < nodes);
        let mut nodes_feature = Vec::with_capacity(nodes);
        let (mut lefts, mut rights) = (vec![0u32; nodes], vec![0u32; nodes]);
        let mut leaves = 0;
        for i in 0..nodes {
            match feature[i] {
                -1 => {
                    leaves += 1;
                    nodes_feature.push(None);
                    if left[i] != -1 || right[i] != -1 {
                        problems.push(format!(
                            "forest: leaf {i} has children {} and {} (a leaf's are -1)",
                            left[i], right[i]
                        ));
                    }
                    if !(0.0..=1.0).contains(&p_cross[i]) {
                        problems.push(format!(
                            "forest: leaf {i} has p_cross {}, outside [0, 1]",
                            p_cross[i]
                        ));
                    }
                }
                f if usize::try_from(f).is_ok_and(|f| f < n_features) => {
                    nodes_feature.push(Some(f as u32));
                    match (index(left[i]), index(right[i])) {
                        (Some(l), Some(r)) => {
                            lefts[i] = l as u32;
                            rights[i] = r as u32;
                        }
                        _ => problems.push(format!(
                            "forest: node {i} has children {} and {}, not node indices in 0..{nodes}",
                            left[i], right[i]
                        )),
                    }
                }
                f => {
                    nodes_feature.push(None);
                    problems.push(format!(
                        "forest: node {i} tests feature {f}, but the features are 0..{n_features} \
                         (or -1 at a leaf)"
                    ));
                }
            }
        }
        let mut root_nodes = Vec::with_capacity(roots.len());
        for (t, &r) in roots.iter().enumerate() {
            match index(r) {
                Some(r) => root_nodes.push(r as u32),
                None => problems.push(format!(
                    "forest: tree {t} has root {r}, not a node index in 0..{nodes}"
                )),
            }
        }
        let mut depth = 0;
        if problems.is_empty() {
            match tree_depth(&nodes_feature, &lefts, &rights, &root_nodes) {
                Ok(d) => depth = d,
                Err(p) => problems.push(p),
            }
        }
        if !problems.is_empty() {
            for p in problems {
                take.problem(p);
            }
            return None;
        }
        Some(Forest {
            config,
            feature: nodes_feature,
            threshold: threshold.to_vec(),
            left: lefts,
            right: rights,
            p_cross: p_cross.to_vec(),
            roots: root_nodes,
            depth,
            leaves,
        })
    }

    /// The forest's config.
    pub fn config(&self) -> &ForestConfig {
        &self.config
    }

    /// How its feature vector is computed.
    pub fn features(&self) -> &FeatureConfig {
        &self.config.features
    }

    /// Length of the feature vector.
    pub fn feature_count(&self) -> usize {
        feature_count(&self.config.features)
    }

    /// Number of trees.
    pub fn trees(&self) -> usize {
        self.roots.len()
    }

    /// Number of nodes over all trees.
    pub fn nodes(&self) -> usize {
        self.feature.len()
    }

    /// Number of leaves over all trees.
    pub fn leaves(&self) -> usize {
        self.leaves
    }

    /// Depth of the deepest tree (a lone leaf has depth 0).
    pub fn depth(&self) -> usize {
        self.depth
    }

    /// P(cross) of one feature vector: the mean of the trees' leaf
    /// fractions (sklearn's `predict_proba[:, 0]`).
    pub fn predict(&self, features: &[f32]) -> Result<f32> {
        if features.len() != self.feature_count() {
            return Err(Error::invalid(
                "forest input",
                format!(
                    "{} features, the forest reads {}",
                    features.len(),
                    self.feature_count()
                ),
            ));
        }
        if let Some(i) = features.iter().position(|v| !v.is_finite()) {
            return Err(Error::invalid(
                "forest input",
                format!("feature {i} is not finite"),
            ));
        }
        // Summed in f64 as sklearn averages its trees' probabilities.
        let mut sum = 0.0f64;
        for &root in &self.roots {
            let mut node = root as usize;
            // Load checks that every path ends in a leaf within `depth`.
            while let Some(f) = self.feature[node] {
                node = if features[f as usize] <= self.threshold[node] {
                    self.left[node] as usize
                } else {
                    self.right[node] as usize
                };
            }
            sum += f64::from(self.p_cross[node]);
        }
        Ok((sum / self.roots.len() as f64) as f32)
    }

    /// [`predict`](Self::predict) for `features [B, feature_count]` into
    /// `p_cross [B]`.
    pub fn predict_batch(&self, features: &[f32], p_cross: &mut [f32]) -> Result<()> {
        let n = self.feature_count();
        if features.len() != p_cross.len() * n {
            return Err(Error::invalid(
                "forest input",
                format!(
                    "{} values for {} scenes of {n} features",
                    features.len(),
                    p_cross.len()
                ),
            ));
        }
        for (row, p) in features.chunks_exact(n).zip(p_cross.iter_mut()) {
            *p = self.predict(row)?;
        }
        Ok(())
    }

    /// Cross iff P(cross) >= the config's threshold.
    pub fn decide(&self, p_cross: f32) -> bool {
        p_cross >= self.config.threshold
    }
}

/// The depth of the deepest tree, after checking that the nodes reachable
/// from the roots hold no cycle (an iterative depth-first search, so a
/// hostile file can neither loop nor overflow the stack) and that no path
/// is longer than [`MAX_TREE_DEPTH`].
fn tree_depth(
    feature: &[Option<u32>],
    left: &[u32],
    right: &[u32],
    roots: &[u32],
) -> std::result::Result<usize, String> {
    const UNSEEN: u8 = 0;
    const OPEN: u8 = 1;
    const DONE: u8 = 2;
    let n = feature.len();
    let mut state = vec![UNSEEN; n];
    // Height of a finished node: edges on its longest path to a leaf.
    let mut height = vec![0usize; n];
    let mut stack: Vec<(usize, u8)> = Vec::new();
    let mut deepest = 0;
    for &root in roots {
        let root = root as usize;
        if state[root] == UNSEEN {
            stack.push((root, 0));
            state[root] = OPEN;
        }
        while let Some(top) = stack.last_mut() {
            let (node, next) = *top;
            if feature[node].is_none() {
                state[node] = DONE;
                stack.pop();
                continue;
            }
            if next < 2 {
                top.1 += 1;
                let child = if next == 0 { left[node] } else { right[node] } as usize;
                match state[child] {
                    UNSEEN => {
                        state[child] = OPEN;
                        stack.push((child, 0));
                    }
                    OPEN => {
                        return Err(format!(
                            "forest: node {node} leads back to node {child}: the trees hold a cycle"
                        ));
                    }
                    _ => {}
                }
                if stack.len() > MAX_TREE_DEPTH + 1 {
                    return Err(format!(
                        "forest: a tree is deeper than {MAX_TREE_DEPTH} levels"
                    ));
                }
                continue;
            }
            height[node] = 1 + height[left[node] as usize].max(height[right[node] as usize]);
            if height[node] > MAX_TREE_DEPTH {
                return Err(format!(
                    "forest: a tree is deeper than {MAX_TREE_DEPTH} levels"
                ));
            }
            state[node] = DONE;
            stack.pop();
        }
        deepest = deepest.max(height[root]);
    }
    Ok(deepest)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> FeatureConfig {
        FeatureConfig::default()
    }

    #[test]
    fn corridor_times_of_a_car_crossing_the_strip() {
        // Default corridor x 0..12, y -1..1, margin 1.5: y in -2.5..2.5.
        // A car at (5, -12.5) at 5 m/s along +y enters at 2 s, leaves at 3 s.
        let (enter, leave) = corridor_times(5.0, -12.5, 0.0, 5.0, &config());
        assert!((enter - 2.0).abs() < 1e-6 && (leave - 3.0).abs() < 1e-6);
        // Driving away: never.
        assert_eq!(
            corridor_times(5.0, -12.5, 0.0, -5.0, &config()),
            (10.0, 10.0)
        );
        // Standing inside: entry 0, never leaves: the horizon.
        assert_eq!(corridor_times(5.0, 0.0, 0.0, 0.0, &config()), (0.0, 10.0));
        // Entering after the horizon: never within it.
        assert_eq!(
            corridor_times(5.0, -102.5, 0.0, 5.0, &config()),
            (10.0, 10.0)
        );
    }

    #[test]
    fn depth_and_cycles() {
        // 0 -> (1, 2), 2 -> (3, 4); leaves 1, 3, 4.
        let f = [Some(0), None, Some(1), None, None];
        let l = [1, 0, 3, 0, 0];
        let r = [2, 0, 4, 0, 0];
        assert_eq!(tree_depth(&f, &l, &r, &[0]), Ok(2));
        assert_eq!(tree_depth(&f, &l, &r, &[0, 2, 4]), Ok(2));
        // 2's right child back to 0.
        let r = [2, 0, 0, 0, 0];
        let err = tree_depth(&f, &l, &r, &[0]).unwrap_err();
        assert!(err.contains("cycle"), "{err}");
        // Shared subtrees (a DAG) are no cycle.
        let r = [2, 0, 3, 0, 0];
        assert_eq!(tree_depth(&f, &l, &r, &[0]), Ok(2));
    }
}
