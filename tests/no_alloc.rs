//! After the first call, an IA-TCNN (scene or agent frame) or AtteNet
//! forward pass allocates nothing on the heap: a counting global allocator
//! watches every thread (the pool's workers too) while the network runs.
//! One test in this binary, so no other test allocates at the same time.

mod common;

use common::{first_of_batch, isas_to_test, read_io};
use streetcross::crossing::{CrossingPredictor, Decision, Mode, Safety};
use streetcross::io::image::Rgb;
use streetcross::kernels::ThreadPool;
use streetcross::nets::attenet::Attenet;
use streetcross::nets::ia_tcnn::IaTcnn;
use streetcross::scene::{AgentClass, Detection};

#[path = "common/counting_alloc.rs"]
mod counting_alloc;

use counting_alloc::{Counting, TRIALS, fewest_allocations_during};

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn forward_allocates_nothing_after_the_first_call() {
    // (case, calls per trial): the agent frame's robot case runs 90
    // full-size sequences at batch 3, too slow on the scalar path for 50.
    for (case, calls) in [
        ("ia_tcnn_xy_full", 50),
        ("ia_tcnn_pose", 50),
        ("ia_drestcnn_xy", 50),
        ("ia_linconv_pose", 50),
        // The agent frame: the robot's 64 slots (30 valid), pose, and a
        // batch whose third window is empty.
        ("ia_tcnn_xy_agent_full", 5),
        ("ia_tcnn_pose_agent", 50),
        ("ia_drestcnn_xy_agent", 50),
        // The uncertainty floor in both frames.
        ("ia_tcnn_pose_floor", 50),
        ("ia_tcnn_xy_agent_floor", 50),
    ] {
        let io = read_io(&format!("{case}.io.safetensors"));
        for isa in isas_to_test() {
            let net = IaTcnn::load(common::golden(&format!("{case}.safetensors")), isa).unwrap();
            for threads in [1, 2] {
                let pool = ThreadPool::new(threads).unwrap();
                for batch in [1, 3] {
                    let window = first_of_batch(&io["window"], batch);
                    let mask = first_of_batch(&io["mask"], batch);
                    let mut ws = net.workspace(batch);
                    net.forward(&pool, &window, &mask, &mut ws).unwrap();

                    let n = fewest_allocations_during(|_| {
                        for _ in 0..calls {
                            let p = net.forward(&pool, &window, &mask, &mut ws).unwrap();
                            std::hint::black_box(p);
                        }
                    });
                    assert_eq!(
                        n, 0,
                        "{case} [{isa}, {threads} threads, B={batch}]: {n} allocations in {calls} calls (fewest of {TRIALS} runs)"
                    );
                }
            }
        }
    }
    for case in ["attenet_small", "attenet_deep"] {
        let io = read_io(&format!("{case}.io.safetensors"));
        for isa in isas_to_test() {
            let net = Attenet::load(common::golden(&format!("{case}.safetensors")), isa).unwrap();
            for threads in [1, 2] {
                let pool = ThreadPool::new(threads).unwrap();
                for batch in [1, 2] {
                    let image = first_of_batch(&io["image"], batch);
                    let mut ws = net.workspace(batch);
                    net.forward(&pool, &image, &mut ws).unwrap();

                    let n = fewest_allocations_during(|_| {
                        for _ in 0..10 {
                            std::hint::black_box(net.forward(&pool, &image, &mut ws).unwrap());
                        }
                    });
                    assert_eq!(
                        n, 0,
                        "{case} [{isa}, {threads} threads, B={batch}]: {n} allocations in 10 calls (fewest of {TRIALS} runs)"
                    );
                }
            }
        }
    }
    // A robot loop: push a frame, take the window, decide; camera up, then
    // down (the motion-only fallback).
    // Every fail-safe check runs on this path: the model's frame interval is
    // not stated (goldens), so the spacing check is the only one skipped;
    // the deadline is set but generous.
    let mut robot = CrossingPredictor::load(common::golden("arcp_avg.safetensors"), 2)
        .unwrap()
        .with_motion_only(common::golden("arcp_motion_fallback.safetensors"))
        .unwrap()
        .with_safety(Safety {
            allow_untrained: true,
            deadline: Some(std::time::Duration::from_secs(60)),
            ..Safety::default()
        });
    let mut tracks = robot.tracker(16).unwrap();
    let image = Rgb {
        width: 80,
        height: 60,
        data: (0..80 * 60 * 3).map(|i| (i % 255) as f32).collect(),
    };
    let mut frame = Vec::with_capacity(8);
    let mut tick = |tracks: &mut streetcross::scene::tracker::TrackerWindow, k: usize| {
        let t = k as f64 * 0.4;
        frame.clear();
        // Four agents fill the model's four slots: none dropped.
        frame.extend((0..4u64).map(|id| Detection {
            track_id: id,
            class: AgentClass::Pedestrian,
            x: id as f32 + 0.3 * t as f32,
            y: 2.0,
            v: None,
            yaw: None,
        }));
        let report = tracks.push_frame(t, &frame).unwrap();
        assert_eq!(report.over_capacity, 0);
        t
    };
    let mut d = Decision::default();
    for k in 0..10 {
        let t = tick(&mut tracks, k);
        let camera = (k % 2 == 0).then_some(&image);
        robot.decide_into(camera, None, tracks.window().unwrap(), t, &mut d);
    }
    let n = fewest_allocations_during(|trial| {
        for k in 10 + 50 * trial..60 + 50 * trial {
            let t = tick(&mut tracks, k);
            let camera = (k % 2 == 0).then_some(&image);
            robot.decide_into(camera, None, tracks.window().unwrap(), t, &mut d);
            assert!(
                matches!(d.mode, Mode::Full | Mode::MotionOnly),
                "{}",
                d.verdict
            );
        }
    });
    assert_eq!(
        n, 0,
        "robot loop: {n} allocations in 50 ticks (fewest of {TRIALS} runs)"
    );

    // The counter itself works: a Vec allocates.
    let n = fewest_allocations_during(|_| drop(std::hint::black_box(vec![1u8; 64])));
    assert!(n > 0, "the counting allocator counts nothing");
}
