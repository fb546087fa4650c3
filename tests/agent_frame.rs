//! IA-TCNN in the agent frame (`frame: "agent"`, SPEC section 1) on
//! random-weight networks, without the PyTorch goldens:
//! - each ego's prediction is the scene-frame network's prediction on the
//!   ego's view (built here with the test's own f64 geometry), turned back;
//! - turning and shifting every input turns and shifts every output;
//! - renumbering the slots renumbers the outputs;
//! - with K = 0 an agent's prediction does not depend on the others;
//! - empty slots, an all-empty window and batches, and ARCP's G.
//!
//! Every kernel path this CPU has, one and two threads.

mod common;

use std::collections::BTreeMap;

use common::{SplitMix64, assert_close, isas_to_test};
use serde_json::{Map, Value, json};
use streetcross::Isa;
use streetcross::io::tensor::Tensor;
use streetcross::io::weights::WeightFile;
use streetcross::kernels::ThreadPool;
use streetcross::nets::arcp::{Arcp, ArcpInputs};
use streetcross::nets::ia_tcnn::{IaTcnn, Prediction, Trace};
use streetcross::nets::random_weights;

const TOL: f32 = 1e-4;

/// An agent-frame IA-TCNN config, small enough for quick tests.
fn agent_config(pose: bool, n_max: usize, k: usize) -> Map<String, Value> {
    let v = json!({
        "format_version": 1, "network": "ia_tcnn", "variant": "ia_tcnn",
        "profile": if pose { "pose" } else { "xy" },
        "n_max": n_max, "t_obs": 8, "t_pred": 6, "kernel": 5, "filters": 16,
        "origin": "centroid", "input_scale": 0.5, "residual_base": "constant_velocity",
        "frame": "agent", "neighbours": k,
    });
    match v {
        Value::Object(m) => m,
        _ => unreachable!(),
    }
}

fn net_of(config: &Map<String, Value>, isa: Isa, seed: u64) -> IaTcnn {
    let file = random_weights(config, seed).unwrap();
    IaTcnn::from_weights(&file, isa).unwrap()
}

/// `[B, N, T_obs, F]` and `[B, N, T_obs]` of walking agents, with gaps,
/// late starts, one slot with a single valid frame, one standing agent and
/// empty slots, unless `moving_only`: then every agent moves and has at
/// least two valid frames (what a turned copy must keep: a standing agent
/// keeps heading 0 whatever the turn). NaN where the mask is 0.
fn scenes(
    pose: bool,
    batch: usize,
    n: usize,
    t_obs: usize,
    moving_only: bool,
    rng: &mut SplitMix64,
) -> (Vec<f32>, Vec<f32>) {
    let f = if pose { 5 } else { 2 };
    let mut window = vec![f32::NAN; batch * n * t_obs * f];
    let mut mask = vec![0.0; batch * n * t_obs];
    for b in 0..batch {
        for slot in 0..n {
            let empty = !moving_only && slot % 4 == 3;
            if empty {
                continue;
            }
            let start = if moving_only {
                0
            } else {
                rng.range(0, t_obs / 2)
            };
            let single = !moving_only && slot == 1;
            let standing = !moving_only && slot == 2;
            let (mut x, mut y) = (8.0 * rng.signed_unit(), 8.0 * rng.signed_unit());
            let mut yaw = 3.0 * rng.signed_unit();
            let speed = if standing {
                0.0
            } else {
                0.6 + 0.5 * rng.signed_unit()
            };
            for t in 0..t_obs {
                yaw += 0.2 * rng.signed_unit();
                x += speed * 0.4 * yaw.cos();
                y += speed * 0.4 * yaw.sin();
                let skip = t < start
                    || (single && t + 1 != t_obs)
                    || (!moving_only && t > start && t + 1 < t_obs && rng.signed_unit() > 0.8);
                if skip {
                    continue;
                }
                let m = (b * n + slot) * t_obs + t;
                mask[m] = 1.0;
                let obs = &mut window[m * f..(m + 1) * f];
                obs[0] = x;
                obs[1] = y;
                if pose {
                    obs[2] = speed;
                    obs[3] = (yaw / 2.0).cos();
                    obs[4] = (yaw / 2.0).sin();
                }
            }
        }
    }
    (window, mask)
}

fn run(net: &IaTcnn, pool: &ThreadPool, window: &[f32], mask: &[f32]) -> (Prediction, Trace) {
    let batch = mask.len() / (net.config().n_max * net.config().t_obs);
    let mut ws = net.workspace(batch);
    let mut trace = Trace::default();
    let p = net
        .forward_traced(pool, window, mask, &mut ws, &mut trace)
        .unwrap()
        .clone();
    let fast = net.forward(pool, window, mask, &mut ws).unwrap().clone();
    for ((name, got), want) in outputs(&fast).into_iter().zip(outputs(&p).map(|o| o.1)) {
        assert_close(&format!("untraced {name}"), got, want, TOL);
    }
    (p, trace)
}

fn outputs(p: &Prediction) -> [(&'static str, &[f32]); 5] {
    [
        ("mean", &p.mean),
        ("sigma", &p.sigma),
        ("rho", &p.rho),
        ("p_valid", &p.p_valid),
        ("quat", &p.quat),
    ]
}

/// A rigid motion of the plane in f64: turn by `angle`, then shift.
#[derive(Clone, Copy)]
struct Motion {
    /// The angle itself, not only its cos and sin: half of it turns
    /// quaternions, and SPEC halves the heading as it is (no wrapping).
    angle: f64,
    cos: f64,
    sin: f64,
    shift: [f64; 2],
}

impl Motion {
    fn new(angle: f64, shift: [f64; 2]) -> Self {
        Motion {
            angle,
            cos: angle.cos(),
            sin: angle.sin(),
            shift,
        }
    }

    /// The motion that undoes "turn by `angle` about the origin, then shift
    /// to `origin`": the ego frame at `origin` facing `angle`.
    fn into_frame(origin: [f32; 2], angle: f64) -> Self {
        let (c, s) = (angle.cos(), angle.sin());
        let (x, y) = (f64::from(origin[0]), f64::from(origin[1]));
        Motion {
            angle: -angle,
            cos: c,
            sin: -s,
            shift: [-(c * x + s * y), s * x - c * y],
        }
    }

    fn point(&self, p: [f32; 2]) -> [f32; 2] {
        let (x, y) = (f64::from(p[0]), f64::from(p[1]));
        [
            (self.cos * x - self.sin * y + self.shift[0]) as f32,
            (self.sin * x + self.cos * y + self.shift[1]) as f32,
        ]
    }

    /// A heading quaternion (qw, qz) turned by the motion's angle.
    fn quat(&self, q: [f32; 2]) -> [f32; 2] {
        let half = self.angle / 2.0;
        let (c, s) = (half.cos(), half.sin());
        let (w, z) = (f64::from(q[0]), f64::from(q[1]));
        [(w * c - z * s) as f32, (z * c + w * s) as f32]
    }

    /// `(sigma_x, sigma_y, rho)` of a covariance turned by the motion.
    fn gaussian(&self, sx: f32, sy: f32, rho: f32) -> (f32, f32, f32) {
        let (sx, sy, r) = (f64::from(sx), f64::from(sy), f64::from(rho));
        let (c, s) = (self.cos, self.sin);
        let (a, d, b) = (sx * sx, sy * sy, r * sx * sy);
        let xx = c * c * a - 2.0 * c * s * b + s * s * d;
        let yy = s * s * a + 2.0 * c * s * b + c * c * d;
        let xy = c * s * (a - d) + (c * c - s * s) * b;
        (
            xx.sqrt() as f32,
            yy.sqrt() as f32,
            (xy / (xx * yy).sqrt()) as f32,
        )
    }

    /// Every position (and quaternion) of a window moved.
    fn window(&self, window: &[f32], mask: &[f32], f: usize) -> Vec<f32> {
        let mut out = window.to_vec();
        for (i, &m) in mask.iter().enumerate() {
            if m == 1.0 {
                let obs = &mut out[i * f..(i + 1) * f];
                let p = self.point([obs[0], obs[1]]);
                obs[..2].copy_from_slice(&p);
                if f == 5 {
                    let q = self.quat([obs[3], obs[4]]);
                    obs[3..5].copy_from_slice(&q);
                }
            }
        }
        out
    }

    /// Every predicted Gaussian and quaternion of `slots` moved.
    fn prediction(&self, p: &Prediction, slots: impl Iterator<Item = usize>) -> Prediction {
        let mut out = p.clone();
        let d = p.mean_dims;
        for i in slots.flat_map(|s| s * p.t_pred..(s + 1) * p.t_pred) {
            let m = self.point([p.mean[i * d], p.mean[i * d + 1]]);
            out.mean[i * d..i * d + 2].copy_from_slice(&m);
            let (sx, sy, r) = self.gaussian(p.sigma[i * d], p.sigma[i * d + 1], p.rho[i]);
            out.sigma[i * d] = sx;
            out.sigma[i * d + 1] = sy;
            out.rho[i] = r;
            if !p.quat.is_empty() {
                let q = self.quat([p.quat[i * 2], p.quat[i * 2 + 1]]);
                out.quat[i * 2..i * 2 + 2].copy_from_slice(&q);
            }
        }
        out
    }
}

fn assert_predictions_close(what: &str, got: &Prediction, want: &Prediction) {
    for ((name, g), (_, w)) in outputs(got).into_iter().zip(outputs(want)) {
        assert_close(&format!("{what} {name}"), g, w, TOL);
    }
}

/// The scene-frame twin of an agent-frame config: `K + 1` slots, robot
/// origin (the caller hands it the ego's view, already in the ego frame).
fn scene_twin(config: &Map<String, Value>) -> Map<String, Value> {
    let mut twin = config.clone();
    twin.remove("frame");
    twin.remove("neighbours");
    let k = config["neighbours"].as_u64().unwrap();
    twin.insert("n_max".into(), json!(k + 1));
    twin.insert("origin".into(), json!("robot"));
    twin
}

/// The scene-frame twin network: the agent network's convs, and its head
/// as slot 0's rows of a `(K + 1) * P` head (the other slots' rows zero).
fn scene_twin_net(config: &Map<String, Value>, agent_file: WeightFile, isa: Isa) -> IaTcnn {
    let twin = scene_twin(config);
    let slots = twin["n_max"].as_u64().unwrap() as usize;
    let mut tensors: BTreeMap<String, Tensor> = agent_file.into_tensors();
    for name in ["head.weight", "head.bias"] {
        let t = tensors.get_mut(name).unwrap();
        t.shape[0] *= slots;
        t.data.resize(t.data.len() * slots, 0.0);
    }
    let file = WeightFile::from_tensors("<twin>", twin, tensors).unwrap();
    IaTcnn::from_weights(&file, isa).unwrap()
}

/// Heading of ego `slot` and the slots of its `k` nearest neighbours, by
/// the test's own reading of SPEC: xy from the last two valid frames
/// (0 below `min_step`), pose from the yaw; neighbours by f64 squared
/// distance between last valid positions, ties to the lower slot.
fn ego_of(
    scene: &[f32],
    scene_mask: &[f32],
    (n, t_obs, f, k): (usize, usize, usize, usize),
    slot: usize,
    min_step: f32,
) -> Option<(f64, Vec<usize>)> {
    let valid = |j: usize| -> Vec<usize> {
        (0..t_obs)
            .filter(|&t| scene_mask[j * t_obs + t] == 1.0)
            .collect()
    };
    let at = |j: usize, t: usize| &scene[(j * t_obs + t) * f..(j * t_obs + t + 1) * f];
    let frames = valid(slot);
    let &last = frames.last()?;
    let heading = if f == 5 {
        2.0 * f64::from(at(slot, last)[4]).atan2(f64::from(at(slot, last)[3]))
    } else if frames.len() >= 2 {
        let prev = frames[frames.len() - 2];
        let dx = at(slot, last)[0] - at(slot, prev)[0];
        let dy = at(slot, last)[1] - at(slot, prev)[1];
        if (dx * dx + dy * dy).sqrt() >= min_step {
            f64::from(dy).atan2(f64::from(dx))
        } else {
            0.0
        }
    } else {
        0.0
    };
    let p = at(slot, last);
    let mut others: Vec<(f64, usize)> = (0..n)
        .filter(|&j| j != slot)
        .filter_map(|j| {
            let &lj = valid(j).last()?;
            let q = at(j, lj);
            let dx = f64::from(q[0]) - f64::from(p[0]);
            let dy = f64::from(q[1]) - f64::from(p[1]);
            Some((dx * dx + dy * dy, j))
        })
        .collect();
    others.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    Some((heading, others.iter().take(k).map(|o| o.1).collect()))
}

#[test]
fn each_ego_is_the_scene_network_on_its_own_view() {
    for pose in [false, true] {
        let (n, k) = (6, 3);
        let config = agent_config(pose, n, k);
        let (t_obs, f) = (8, if pose { 5 } else { 2 });
        let mut rng = SplitMix64::new(if pose { 11 } else { 12 });
        let (window, mask) = scenes(pose, 2, n, t_obs, false, &mut rng);
        for isa in isas_to_test() {
            let agent = net_of(&config, isa, 5);
            let twin = scene_twin_net(&config, random_weights(&config, 5).unwrap(), isa);
            for threads in [1, 2] {
                let pool = ThreadPool::new(threads).unwrap();
                let what = format!("pose {pose} [{isa}, {threads} thread(s)]");
                let (pred, trace) = run(&agent, &pool, &window, &mask);
                let (_, ego_trace) = trace.get("trace.ego").unwrap();
                let (_, neighbour_trace) = trace.get("trace.neighbours").unwrap();
                let (input_shape, input_trace) = trace.get("trace.input").unwrap();
                assert_eq!(input_shape, [2 * n, 14, (k + 1) * (f + 1)], "{what}");
                let per_ego = input_shape[1] * input_shape[2];
                for b in 0..2 {
                    let scene = &window[b * n * t_obs * f..(b + 1) * n * t_obs * f];
                    let scene_mask = &mask[b * n * t_obs..(b + 1) * n * t_obs];
                    for slot in 0..n {
                        let e = b * n + slot;
                        let what = format!("{what} window {b} slot {slot}");
                        let Some((heading, near)) =
                            ego_of(scene, scene_mask, (n, t_obs, f, k), slot, 0.01)
                        else {
                            assert_eq!(&ego_trace[e * 3..e * 3 + 3], [0.0; 3], "{what}");
                            assert!(neighbour_trace[e * k..(e + 1) * k] == [-1.0; 3]);
                            assert!(
                                input_trace[e * per_ego..(e + 1) * per_ego]
                                    .iter()
                                    .all(|&v| v == 0.0)
                            );
                            continue;
                        };
                        let want: Vec<f32> = (0..k)
                            .map(|i| near.get(i).map_or(-1.0, |&j| j as f32))
                            .collect();
                        assert_eq!(&neighbour_trace[e * k..(e + 1) * k], &want[..], "{what}");
                        let origin = [ego_trace[e * 3], ego_trace[e * 3 + 1]];
                        assert_close(
                            &format!("{what} heading"),
                            &[ego_trace[e * 3 + 2]],
                            &[heading as f32],
                            TOL,
                        );
                        // The ego's view in its frame: ego first, then the
                        // neighbours nearest first, missing ones masked.
                        let to_ego = Motion::into_frame(origin, heading);
                        let mut view = vec![f32::NAN; (k + 1) * t_obs * f];
                        let mut view_mask = vec![0.0; (k + 1) * t_obs];
                        for (i, &j) in std::iter::once(&slot).chain(&near).enumerate() {
                            let rows = j * t_obs..(j + 1) * t_obs;
                            view_mask[i * t_obs..(i + 1) * t_obs]
                                .copy_from_slice(&scene_mask[rows.clone()]);
                            view[i * t_obs * f..(i + 1) * t_obs * f]
                                .copy_from_slice(&scene[rows.start * f..rows.end * f]);
                        }
                        let view = to_ego.window(&view, &view_mask, f);
                        let (twin_pred, twin_trace) = run(&twin, &pool, &view, &view_mask);
                        assert_close(
                            &format!("{what} input"),
                            &input_trace[e * per_ego..(e + 1) * per_ego],
                            twin_trace.get("trace.input").unwrap().1,
                            TOL,
                        );
                        // Slot 0 of the twin, back in the caller's frame.
                        let back = Motion::new(heading, [origin[0].into(), origin[1].into()]);
                        let want = back.prediction(&twin_pred, 0..1);
                        let mut got = pred.clone();
                        let steps = got.t_pred;
                        let d = got.mean_dims;
                        let cut = |p: &Prediction, at: usize| Prediction {
                            mean: p.mean[at * steps * d..(at + 1) * steps * d].to_vec(),
                            sigma: p.sigma[at * steps * d..(at + 1) * steps * d].to_vec(),
                            rho: p.rho[at * steps..(at + 1) * steps].to_vec(),
                            p_valid: p.p_valid[at * steps..(at + 1) * steps].to_vec(),
                            quat: if pose {
                                p.quat[at * steps * 2..(at + 1) * steps * 2].to_vec()
                            } else {
                                Vec::new()
                            },
                            ..p.clone()
                        };
                        got = cut(&got, e);
                        assert_predictions_close(&what, &got, &cut(&want, 0));
                    }
                }
            }
        }
    }
}

#[test]
fn turning_and_shifting_the_inputs_turns_and_shifts_the_outputs() {
    for pose in [false, true] {
        let n = 7;
        let config = agent_config(pose, n, 3);
        let f = if pose { 5 } else { 2 };
        let mut rng = SplitMix64::new(21);
        // Pose headings come from the yaw, so there every kind of slot
        // turns with the scene; xy only moving agents'.
        let (window, mask) = scenes(pose, 2, n, 8, !pose, &mut rng);
        let motion = Motion::new(2.1, [13.0, -4.5]);
        let moved = motion.window(&window, &mask, f);
        let pool = ThreadPool::new(2).unwrap();
        for isa in isas_to_test() {
            let net = net_of(&config, isa, 7);
            let (pred, _) = run(&net, &pool, &window, &mask);
            let (got, _) = run(&net, &pool, &moved, &mask);
            // Slots with no valid frame keep their fixed outputs.
            let seen = (0..2 * n).filter(|&e| mask[e * 8..(e + 1) * 8].contains(&1.0));
            let want = motion.prediction(&pred, seen);
            assert_predictions_close(&format!("pose {pose} [{isa}]"), &got, &want);
        }
    }
}

#[test]
fn renumbering_the_slots_renumbers_the_outputs() {
    for pose in [false, true] {
        let n = 8;
        let config = agent_config(pose, n, 3);
        let (t_obs, f) = (8, if pose { 5 } else { 2 });
        let mut rng = SplitMix64::new(31);
        let (window, mask) = scenes(pose, 1, n, t_obs, false, &mut rng);
        let order = [5, 2, 7, 0, 3, 6, 1, 4];
        let mut w2 = window.clone();
        let mut m2 = mask.clone();
        for (new, &old) in order.iter().enumerate() {
            w2[new * t_obs * f..(new + 1) * t_obs * f]
                .copy_from_slice(&window[old * t_obs * f..(old + 1) * t_obs * f]);
            m2[new * t_obs..(new + 1) * t_obs]
                .copy_from_slice(&mask[old * t_obs..(old + 1) * t_obs]);
        }
        let pool = ThreadPool::new(1).unwrap();
        for isa in isas_to_test() {
            let net = net_of(&config, isa, 9);
            let (pred, _) = run(&net, &pool, &window, &mask);
            let (got, _) = run(&net, &pool, &w2, &m2);
            let per = |v: &[f32], new: usize| {
                let w = v.len() / n;
                v[order[new] * w..(order[new] + 1) * w].to_vec()
            };
            for ((name, g), (_, p)) in outputs(&got).into_iter().zip(outputs(&pred)) {
                let want: Vec<f32> = (0..n).flat_map(|s| per(p, s)).collect();
                assert_close(&format!("pose {pose} [{isa}] {name}"), g, &want, TOL);
            }
        }
    }
}

#[test]
fn without_neighbours_an_agent_sees_only_itself() {
    let n = 5;
    let config = agent_config(false, n, 0);
    let t_obs = 8;
    let mut rng = SplitMix64::new(41);
    let (window, mask) = scenes(false, 1, n, t_obs, false, &mut rng);
    let pool = ThreadPool::new(2).unwrap();
    for isa in isas_to_test() {
        let net = net_of(&config, isa, 3);
        let (pred, trace) = run(&net, &pool, &window, &mask);
        assert_eq!(trace.get("trace.neighbours").unwrap().0, [n, 0]);
        for slot in 0..n {
            let mut alone = vec![0.0; mask.len()];
            alone[slot * t_obs..(slot + 1) * t_obs]
                .copy_from_slice(&mask[slot * t_obs..(slot + 1) * t_obs]);
            let (got, _) = run(&net, &pool, &window, &alone);
            for ((name, g), (_, p)) in outputs(&got).into_iter().zip(outputs(&pred)) {
                let w = p.len() / n;
                let at = slot * w..(slot + 1) * w;
                assert_close(
                    &format!("[{isa}] slot {slot} {name}"),
                    &g[at.clone()],
                    &p[at],
                    TOL,
                );
            }
        }
    }
}

#[test]
fn empty_slots_empty_windows_and_batches() {
    for pose in [false, true] {
        let n = 6;
        let config = agent_config(pose, n, 2);
        let (t_obs, f) = (8, if pose { 5 } else { 2 });
        let mut rng = SplitMix64::new(51);
        let (mut window, mut mask) = scenes(pose, 3, n, t_obs, false, &mut rng);
        // Window 2 has no agent at all.
        mask[2 * n * t_obs..].fill(0.0);
        window[2 * n * t_obs * f..].fill(f32::NAN);
        for isa in isas_to_test() {
            let net = net_of(&config, isa, 13);
            for threads in [1, 2] {
                let pool = ThreadPool::new(threads).unwrap();
                let what = format!("pose {pose} [{isa}, {threads} thread(s)]");
                let mut ws = net.workspace(3);
                let pred = net.forward(&pool, &window, &mask, &mut ws).unwrap().clone();
                let egos = (0..3 * n)
                    .filter(|&e| mask[e * t_obs..(e + 1) * t_obs].contains(&1.0))
                    .count();
                assert_eq!(ws.sequences(), egos, "{what}");
                let g = ws.fusion_input().to_vec();
                for b in 0..3 {
                    let one = |v: &[f32]| v[b * v.len() / 3..(b + 1) * v.len() / 3].to_vec();
                    let mut ws1 = net.workspace(1);
                    let single = net
                        .forward(&pool, &one(&window), &one(&mask), &mut ws1)
                        .unwrap();
                    for ((name, got), (_, want)) in outputs(single).into_iter().zip(outputs(&pred))
                    {
                        assert_close(&format!("{what} window {b} {name}"), got, &one(want), TOL);
                    }
                    assert_close(
                        &format!("{what} window {b} G"),
                        ws1.fusion_input(),
                        &one(&g),
                        TOL,
                    );
                }
                let steps = pred.t_pred;
                let d = pred.mean_dims;
                for e in (0..3 * n).filter(|&e| !mask[e * t_obs..(e + 1) * t_obs].contains(&1.0)) {
                    let s = e * steps..(e + 1) * steps;
                    assert!(pred.mean[s.start * d..s.end * d].iter().all(|&v| v == 0.0));
                    assert!(pred.sigma[s.start * d..s.end * d].iter().all(|&v| v == 1.0));
                    assert!(pred.rho[s.clone()].iter().all(|&v| v == 0.0));
                    assert!(pred.p_valid[s.clone()].iter().all(|&v| v == 0.0));
                    if pose {
                        assert!(
                            pred.quat[s.start * 2..s.end * 2]
                                .chunks(2)
                                .all(|q| q == [1.0, 0.0])
                        );
                    }
                }
                // Every other slot: sigma > 0, |rho| < 1, unit quaternions.
                assert!(
                    pred.sigma.iter().all(|&v| v > 0.0 && v.is_finite()),
                    "{what}"
                );
                assert!(pred.rho.iter().all(|&v| v.abs() <= 1.0), "{what}");
                for q in pred.quat.chunks(2) {
                    assert!((q[0].hypot(q[1]) - 1.0).abs() < 1e-5, "{what}: {q:?}");
                }
            }
        }
    }
}

#[test]
fn arcp_fuses_an_agent_frame_tcnn() {
    let tcnn = agent_config(false, 6, 3);
    let config = json!({"format_version": 1, "network": "arcp", "modalities": ["motion"],
                        "tcnn": tcnn, "motion_h": 2, "motion_w": 2, "motion_channels": 4});
    let Value::Object(config) = config else {
        unreachable!()
    };
    let file = random_weights(&config, 17).unwrap();
    let mut rng = SplitMix64::new(61);
    let (window, mask) = scenes(false, 2, 6, 8, false, &mut rng);
    let pool = ThreadPool::new(2).unwrap();
    for isa in isas_to_test() {
        let arcp = Arcp::from_weights(&file, isa).unwrap();
        let mut ws = arcp.workspace(2);
        let mut trace = Trace::default();
        let inputs = ArcpInputs {
            window: Some(&window),
            mask: Some(&mask),
            image: None,
        };
        let out = arcp
            .forward_traced(&pool, inputs, &mut ws, &mut trace)
            .unwrap();
        assert!(out.p_cross.iter().all(|p| (0.0..=1.0).contains(p)));
        let pred = out.trajectories.unwrap().clone();
        // G: the caller-frame outputs normalised about each window's
        // centroid of last positions, times p_valid.
        let (_, g) = trace.get("trace.g").unwrap();
        let mut want = Vec::new();
        for b in 0..2 {
            let mut centre = [0.0f64; 2];
            let mut count = 0;
            for slot in 0..6 {
                let rows = (b * 6 + slot) * 8..(b * 6 + slot + 1) * 8;
                if let Some(t) = rows.clone().rev().find(|&i| mask[i] == 1.0) {
                    centre[0] += f64::from(window[t * 2]);
                    centre[1] += f64::from(window[t * 2 + 1]);
                    count += 1;
                }
            }
            let centre = centre.map(|c| (c / count as f64) as f32);
            for i in b * 6 * 6..(b + 1) * 6 * 6 {
                let p = pred.p_valid[i];
                want.extend(
                    [
                        (pred.mean[i * 2] - centre[0]) * 0.5,
                        (pred.mean[i * 2 + 1] - centre[1]) * 0.5,
                        pred.sigma[i * 2] * 0.5,
                        pred.sigma[i * 2 + 1] * 0.5,
                        pred.rho[i],
                    ]
                    .map(|v| v * p),
                );
            }
        }
        assert_close(&format!("[{isa}] G"), g, &want, TOL);
    }
}

#[test]
fn tensors_of_the_other_frame_are_refused_with_every_shape_named() {
    let agent = agent_config(false, 6, 3);
    let mut scene = agent.clone();
    scene.remove("frame");
    // Scene weights under an agent config, and agent weights under a scene
    // config: the first conv's input channels and the head differ.
    for (config, weights_of) in [(&agent, &scene), (&scene, &agent)] {
        let tensors = random_weights(weights_of, 1).unwrap().into_tensors();
        let file = WeightFile::from_tensors("<mixed>", config.clone(), tensors).unwrap();
        let err = IaTcnn::from_weights(&file, Isa::Scalar)
            .unwrap_err()
            .to_string();
        for needle in [
            "tensor blocks.0.convs.0.weight: shape",
            "tensor head.weight: shape",
            "tensor head.bias: shape",
        ] {
            assert!(err.contains(needle), "{needle:?} not in {err}");
        }
    }
}
