//! IA-TCNN forward passes with random weights at the robot's two configs:
//! batch 1 (one scene per control tick) and batch 64 (offline evaluation),
//! at 1 and 2 threads, on the fastest kernel path this CPU has; the scalar
//! path at batch 1 shows what the SIMD paths buy.
//!
//! Throughput is in elements = windows (scenes), so criterion prints
//! windows/s. Ids: `ia_tcnn/{profile}_n{N_max}/b{B}/t{threads}[/scalar]`
//! (no suffix: the fastest path, printed at start-up); `/all_valid` marks
//! scenes with every slot seen in every frame instead of a street mix (the
//! work is the same; it shows that the mask does not change the speed).
//! `xy_agent_n64_v30` is the same xy network in the agent frame (K = 7
//! neighbours) on the robot's window: 64 slots of which 30 hold an agent,
//! each seen in every frame, so 30 sequences run.
//!
//! AtteNet forward passes with random weights on the fastest kernel path, at
//! 1 and 2 threads: AtteNet-50 (width 1, units [3, 4, 6, 3], 224x224) at
//! batch 1, the robot's config, and a small net (width 0.25, one unit per
//! stage, 64x64) at batch 1 and 8 for quick checks. Throughput is in
//! elements = images. Ids: `attenet/{r50_224|w025_64}/b{B}/t{threads}`. Each
//! case prints its multiply-adds per image and, after measuring, the median
//! time per batch and the GFLOP/s it implies (2 flops per multiply-add),
//! with the process CPU time per batch (all threads): on a shared machine
//! the wall time also counts time other processes held the CPU.
//!
//! Whole crossing decisions with random weights: `CrossingPredictor::decide`
//! on a full ARCP (AtteNet-50 at 224, pose IA-TCNN N_max 40 / T_obs 25 /
//! T_pred 25, C_m 32, both modalities) with a 640x480 camera frame and a
//! window of 25 frames of 30 walking agents, at 1 and 2 threads, per fusion
//! pooling. Ids: `decide/arcp_r50_pose40_{avg|flatten}/t{threads}`. After
//! measuring, each case prints the mean share of the call's wall time per
//! stage (preprocess, motion, image, fusion) over 20 calls.

mod common;

use std::hint::black_box;
use std::time::{Duration, Instant};

use criterion::{Criterion, SamplingMode, Throughput, criterion_group, criterion_main};
use streetcross::crossing::{CrossingPredictor, Decision, Mode, Safety, Timings};
use streetcross::kernels::ThreadPool;
use streetcross::kernels::isa::Isa;
use streetcross::nets::config::{AttenetConfig, Frame, FusionPool, IaTcnnConfig};

use common::Occupancy;

/// One forward-pass bench.
struct Case {
    name: &'static str,
    config: IaTcnnConfig,
    batch: usize,
    isa: Isa,
    occupancy: Occupancy,
    suffix: &'static str,
}

fn cases() -> Vec<Case> {
    let best = Isa::detect();
    let xy = common::xy_config();
    let pose = common::pose_config();
    let xy_agent = common::xy_agent_config();
    let case = |name, config: &IaTcnnConfig, batch, isa, occupancy, suffix| Case {
        name,
        config: config.clone(),
        batch,
        isa,
        occupancy,
        suffix,
    };
    let mut cases = vec![
        case("xy_n64", &xy, 1, best, Occupancy::Realistic, ""),
        case("xy_n64", &xy, 1, best, Occupancy::Full, "/all_valid"),
        case("pose_n40", &pose, 1, best, Occupancy::Realistic, ""),
        case(
            "xy_agent_n64_v30",
            &xy_agent,
            1,
            best,
            Occupancy::Agents(30),
            "",
        ),
        case("xy_n64", &xy, 64, best, Occupancy::Realistic, ""),
    ];
    if best != Isa::Scalar {
        cases.push(case(
            "xy_n64",
            &xy,
            1,
            Isa::Scalar,
            Occupancy::Realistic,
            "/scalar",
        ));
    }
    cases
}

fn bench_ia_tcnn(c: &mut Criterion) {
    eprintln!("fastest kernel path: {}", Isa::detect());
    let pools: Vec<ThreadPool> = [1, 2]
        .into_iter()
        .map(|t| ThreadPool::new(t).expect("thread pool"))
        .collect();
    let mut group = c.benchmark_group("ia_tcnn");
    for (i, case) in cases().iter().enumerate() {
        let net = common::random_net(&case.config, case.isa, 1);
        let (window, mask) =
            common::random_inputs(&case.config, case.batch, case.occupancy, 1000 + i as u64);
        let (macs, dense) = net.macs_per_scene();
        let per = match case.config.frame {
            Frame::Scene => "scene",
            Frame::Agent => "agent",
        };
        eprintln!(
            "{}/b{}: {macs} multiply-adds per {per} ({dense} as a dense conv)",
            case.name, case.batch
        );
        let mut ws = net.workspace(case.batch);
        let prediction = net
            .forward(&pools[0], &window, &mask, &mut ws)
            .expect("valid inputs");
        assert!(
            prediction
                .mean
                .iter()
                .chain(&prediction.sigma)
                .all(|v| v.is_finite()),
            "{}: non-finite prediction",
            case.name
        );
        group.throughput(Throughput::Elements(case.batch as u64));
        // A batch of 64 takes tens of milliseconds: the same iteration count
        // per sample keeps 20 samples within the measurement time.
        group.sampling_mode(if case.batch > 1 {
            SamplingMode::Flat
        } else {
            SamplingMode::Auto
        });
        for pool in &pools {
            let id = format!(
                "{}/b{}/t{}{}",
                case.name,
                case.batch,
                pool.threads(),
                case.suffix
            );
            group.bench_function(id, |bench| {
                bench.iter(|| {
                    let p = net
                        .forward(pool, black_box(&window), black_box(&mask), &mut ws)
                        .expect("valid inputs");
                    black_box(p);
                })
            });
        }
    }
    group.finish();
}

/// One AtteNet config, benched at each of `batches`.
struct AttenetCase {
    name: &'static str,
    config: AttenetConfig,
    batches: &'static [usize],
    /// A forward pass takes ~100 ms: 10 samples of equal iteration counts
    /// over 5 s instead of the shared settings.
    long: bool,
}

fn attenet_cases() -> Vec<AttenetCase> {
    vec![
        AttenetCase {
            name: "r50_224",
            config: common::attenet50_config(),
            batches: &[1],
            long: true,
        },
        AttenetCase {
            name: "w025_64",
            config: common::small_attenet_config(),
            batches: &[1, 8],
            long: false,
        },
    ]
}

/// One sample of the routine: wall seconds per iteration, and the process
/// CPU seconds (every thread) and iterations of the whole sample.
struct Sample {
    wall_per_iter: f64,
    cpu: Option<f64>,
    iters: u64,
}

/// CPU time of this process so far (user + system, all threads) from
/// `/proc/self/stat`, in 10 ms ticks; `None` off Linux.
fn process_cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the parenthesised command name; utime and stime are the
    // 14th and 15th fields of the line, the 12th and 13th after it.
    let mut rest = stat.get(stat.rfind(')')? + 2..)?.split(' ');
    let utime: f64 = rest.nth(11)?.parse().ok()?;
    let stime: f64 = rest.next()?.parse().ok()?;
    Some((utime + stime) / 100.0)
}

/// Criterion's median over the last `samples` samples (the measurement
/// follows the warm-up), and the mean process CPU seconds per iteration
/// over them.
fn measured(all: &[Sample], samples: usize) -> Option<(f64, Option<f64>)> {
    let last = all.get(all.len().checked_sub(samples)?..)?;
    let mut wall: Vec<f64> = last.iter().map(|s| s.wall_per_iter).collect();
    wall.sort_by(f64::total_cmp);
    let n = wall.len();
    let median = (n > 0).then(|| (wall[(n - 1) / 2] + wall[n / 2]) / 2.0)?;
    let cpu: Option<f64> = last.iter().map(|s| s.cpu).sum();
    let iters: u64 = last.iter().map(|s| s.iters).sum();
    Some((median, cpu.map(|c| c / iters as f64)))
}

fn bench_attenet(c: &mut Criterion) {
    let isa = Isa::detect();
    eprintln!("attenet kernel path: {isa}");
    let pools: Vec<ThreadPool> = [1, 2]
        .into_iter()
        .map(|t| ThreadPool::new(t).expect("thread pool"))
        .collect();
    let mut group = c.benchmark_group("attenet");
    for case in attenet_cases() {
        let net = common::random_attenet(&case.config, isa, 2);
        let macs = net.macs_per_image();
        eprintln!(
            "attenet/{}: {macs} multiply-adds per image ({:.3} GFLOP)",
            case.name,
            2.0 * macs as f64 / 1e9
        );
        let samples = if case.long { 10 } else { 20 };
        group.sample_size(samples);
        if case.long {
            group
                .measurement_time(Duration::from_secs(5))
                .sampling_mode(SamplingMode::Flat);
        } else {
            group
                .measurement_time(Duration::from_secs(3))
                .sampling_mode(SamplingMode::Auto);
        }
        for &batch in case.batches {
            let image = common::random_image(&case.config, batch, 2000 + batch as u64);
            let mut ws = net.workspace(batch);
            let out = net
                .forward(&pools[0], &image, &mut ws)
                .expect("valid inputs");
            assert!(
                out.probs
                    .iter()
                    .chain(&out.logits)
                    .chain(&out.features)
                    .all(|v| v.is_finite()),
                "attenet/{}/b{batch}: non-finite output",
                case.name
            );
            let max_abs = |v: &[f32]| v.iter().fold(0.0f32, |m, x| m.max(x.abs()));
            eprintln!(
                "attenet/{}/b{batch}: max |logit| {:.3}, max |F5| {:.3}, probs[0] {:?}",
                case.name,
                max_abs(&out.logits),
                max_abs(&out.features),
                &out.probs[..out.classes.len()]
            );
            group.throughput(Throughput::Elements(batch as u64));
            for pool in &pools {
                let id = format!("{}/b{batch}/t{}", case.name, pool.threads());
                let mut all: Vec<Sample> = Vec::new();
                group.bench_function(&id, |bench| {
                    bench.iter_custom(|iters| {
                        let cpu = process_cpu_seconds();
                        let start = Instant::now();
                        for _ in 0..iters {
                            let out = net
                                .forward(pool, black_box(&image), &mut ws)
                                .expect("valid inputs");
                            black_box(out);
                        }
                        let elapsed = start.elapsed();
                        all.push(Sample {
                            wall_per_iter: elapsed.as_secs_f64() / iters as f64,
                            cpu: process_cpu_seconds().zip(cpu).map(|(b, a)| b - a),
                            iters,
                        });
                        elapsed
                    })
                });
                // Nothing measured when the filter skips this id.
                if let Some((median, cpu)) = measured(&all, samples) {
                    let flops = 2.0 * (macs * batch as u64) as f64;
                    let cpu = cpu.map_or(String::new(), |c| {
                        format!(
                            "; process CPU {:.3} ms per batch, {:.1} GFLOP per CPU-second",
                            c * 1e3,
                            flops / c / 1e9
                        )
                    });
                    eprintln!(
                        "attenet/{id}: median {:.3} ms per batch, {:.1} GFLOP/s{cpu}",
                        median * 1e3,
                        flops / median / 1e9
                    );
                }
            }
        }
    }
    group.finish();
}

/// Calls averaged for the stage shares printed after each decide case.
const SHARE_CALLS: usize = 20;

fn bench_decide(c: &mut Criterion) {
    match Isa::selected() {
        Ok(isa) => eprintln!("decide kernel path: {isa}"),
        Err(e) => eprintln!("decide kernel path: {e}"),
    }
    let mut group = c.benchmark_group("decide");
    // A decision takes ~100 ms: 10 samples of equal iteration counts.
    group
        .sample_size(10)
        .measurement_time(Duration::from_secs(8))
        .sampling_mode(SamplingMode::Flat)
        .throughput(Throughput::Elements(1));
    let image = common::random_rgb(640, 480, 3000);
    for pool in FusionPool::ALL {
        let name = format!("arcp_r50_pose40_{}", pool.name());
        // Built lazily: the flatten file is ~1 GB to generate, serialise
        // and pack, wasted when the filter skips every id of the case.
        let mut bytes: Option<Vec<u8>> = None;
        for threads in [1, 2] {
            let id = format!("{name}/t{threads}");
            let mut robot: Option<(CrossingPredictor, common::WindowAt)> = None;
            group.bench_function(&id, |bench| {
                // Criterion calls this once per warm-up and sample: build
                // and check once.
                let (robot, scene) = robot.get_or_insert_with(|| {
                    let bytes = bytes.get_or_insert_with(|| common::random_arcp_bytes(pool, 3));
                    // Random weights: allowed to decide, so that the whole path runs.
                    let mut robot = CrossingPredictor::from_bytes(bytes, threads)
                        .expect("valid ARCP bytes")
                        .with_safety(Safety {
                            allow_untrained: true,
                            ..Safety::default()
                        });
                    let scene = common::WindowAt::walking(&robot, 30, 25, 3001);
                    let d = robot.decide(Some(&image), None, &scene.window, scene.now);
                    assert_eq!(d.mode, Mode::Full, "{id}: {}", d.verdict);
                    let p = d.p_cross().expect("the model ran");
                    assert!(p.is_finite(), "{id}: p_cross {p}");
                    eprintln!(
                        "decide/{id}: p_cross {p:.4}, light {:?}, {} agents in the window; {}",
                        d.light.as_ref().map(|l| l.state),
                        scene.window.slots.iter().flatten().count(),
                        d.verdict
                    );
                    (robot, scene)
                });
                // The robot loop's path: one decision kept across calls.
                let mut d = Decision::default();
                bench.iter(|| {
                    robot.decide_into(
                        Some(black_box(&image)),
                        None,
                        &scene.window,
                        scene.now,
                        &mut d,
                    );
                    black_box(d.p_cross())
                })
            });
            // Nothing built when the filter skips this id.
            if let Some((robot, scene)) = robot.as_mut() {
                let mut sum = Timings::default();
                for _ in 0..SHARE_CALLS {
                    let t = robot
                        .decide(Some(&image), None, &scene.window, scene.now)
                        .timings;
                    sum.preprocess += t.preprocess;
                    sum.motion += t.motion;
                    sum.image += t.image;
                    sum.fusion += t.fusion;
                    sum.total += t.total;
                }
                let total = sum.total.as_secs_f64();
                let share = |d: Duration| 100.0 * d.as_secs_f64() / total;
                let stages = sum.preprocess + sum.motion + sum.image + sum.fusion;
                eprintln!(
                    "decide/{id}: mean {:.3} ms over {SHARE_CALLS} calls; preprocess {:.1}%, \
                     motion {:.1}%, image {:.1}%, fusion {:.1}%, other {:.1}%",
                    1e3 * total / SHARE_CALLS as f64,
                    share(sum.preprocess),
                    share(sum.motion),
                    share(sum.image),
                    share(sum.fusion),
                    share(sum.total.saturating_sub(stages)),
                );
            }
        }
    }
    group.finish();
}

criterion_group! {
    name = nets;
    config = common::criterion();
    targets = bench_ia_tcnn, bench_attenet, bench_decide
}
criterion_main!(nets);
