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

mod common;

use std::hint::black_box;

use criterion::{Criterion, SamplingMode, Throughput, criterion_group, criterion_main};
use streetcross::kernels::ThreadPool;
use streetcross::kernels::isa::Isa;
use streetcross::nets::config::IaTcnnConfig;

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
        eprintln!(
            "{}/b{}: {macs} multiply-adds per scene ({dense} as a dense conv)",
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

criterion_group! {
    name = nets;
    config = common::criterion();
    targets = bench_ia_tcnn
}
criterion_main!(nets);
