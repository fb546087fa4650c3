//! After warm-up, the robot loop's tick (push a frame, build the window)
//! allocates nothing on the heap: a counting global allocator watches 1000
//! ticks. One test in this binary, so no other test allocates at the same
//! time.

use streetcross::scene::tracker::TrackerWindow;
use streetcross::scene::{AgentClass, Detection, Profile};

#[path = "common/counting_alloc.rs"]
mod counting_alloc;

use counting_alloc::{Counting, TRIALS, fewest_allocations_during};

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Fills `frame` with tick `tick`'s detections and returns how many: a
/// changing crowd of up to 20 tracks, more than the 16 a frame keeps and
/// more than the 6 slots, with and without measured speed and heading.
fn scene(tick: usize, frame: &mut [Detection; 20]) -> usize {
    let mut n = 0;
    for id in 0..20u64 {
        let phase = (tick as u64 / 3 + id * 5) % 11;
        if phase < 9 {
            frame[n] = Detection {
                track_id: id,
                class: AgentClass::ALL[(id % 4) as usize],
                x: id as f32 + 0.1 * tick as f32,
                y: (tick % 17) as f32 * 0.3 - id as f32,
                v: (id % 3 == 0).then_some(1.5),
                yaw: (id % 2 == 0).then_some(0.25 * id as f32),
            };
            n += 1;
        }
    }
    n
}

#[test]
fn push_and_window_allocate_nothing_after_warm_up() {
    let mut tr = TrackerWindow::new(6, 8, Profile::Pose, 16).unwrap();
    let mut frame = [Detection {
        track_id: 0,
        class: AgentClass::Pedestrian,
        x: 0.0,
        y: 0.0,
        v: None,
        yaw: None,
    }; 20];
    // Warm-up: a full window, built once.
    for tick in 0..8 {
        let n = scene(tick, &mut frame);
        let _ = tr.push_frame(tick as f64 * 0.1, &frame[..n]).unwrap();
    }
    tr.window().unwrap();

    let (mut over, mut dropped, mut slots) = (0, 0, 0);
    let n = fewest_allocations_during(|trial| {
        let first = 8 + 1000 * trial;
        for tick in first..first + 1000 {
            if tick == first + 492 {
                tr.clear(); // short windows after a clear allocate nothing either
            }
            let n = scene(tick, &mut frame);
            let r = tr.push_frame(tick as f64 * 0.1, &frame[..n]).unwrap();
            let w = tr.window().unwrap();
            over += r.over_capacity;
            dropped += w.dropped.len();
            slots += w.slots.iter().flatten().count();
            std::hint::black_box(tr.slot_classes());
        }
    });
    assert_eq!(
        n, 0,
        "{n} allocations in 1000 ticks of push_frame + window (fewest of {TRIALS} runs)"
    );
    // The ticks did exercise over-capacity frames and dropped agents.
    assert!(over > 0 && dropped > 0 && slots > 0);
}
