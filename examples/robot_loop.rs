//! A minimal robot loop: every tick, push the tracker's detections into the
//! streaming window, grab the camera frame, and ask for a crossing decision.
//!
//! ```text
//! cargo run --release --example robot_loop [ARCP_WEIGHTS] [TRACKS.csv] [CAMERA.png]
//! ```
//! Defaults: a small ARCP from the test goldens (random weights: the loop
//! and the fail-safe behaviour are real, the decisions are not meaningful),
//! a synthetic street scene, and a synthetic camera frame. Every fourth tick
//! the camera "drops out" to show the fail-safe.

use std::collections::BTreeMap;

use streetcross::crossing::{CrossingPredictor, Decision, Safety};
use streetcross::io::image::decode_file;
use streetcross::io::tracks::read_csv;
use streetcross::scene::Detection;

/// Runs the loop; an error prints its message (not its `Debug` form) and
/// exits 1.
fn main() -> std::process::ExitCode {
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run() -> streetcross::Result<()> {
    let mut args = std::env::args().skip(1);
    let weights = args
        .next()
        .unwrap_or_else(|| "tests/golden/arcp_avg.safetensors".into());
    let tracks = args
        .next()
        .unwrap_or_else(|| "examples/data/street_scene.csv".into());
    let camera = args
        .next()
        .unwrap_or_else(|| "tests/golden/images/scene_rgb.png".into());

    let mut robot = CrossingPredictor::load(&weights, 2)?;
    if let Some(trained_on) = robot.untrained() {
        // By default an untrained model only ever says Don't cross; this
        // demo lets it decide, and says so loudly.
        eprintln!(
            "WARNING: UNTRAINED model (trained_on: {trained_on:?}): decisions are not meaningful"
        );
        robot.set_safety(Safety {
            allow_untrained: true,
            ..robot.safety()
        });
    }
    // Kept across ticks: after the first, a decision allocates nothing.
    let mut decision = Decision::default();
    let mut window = robot.tracker(64)?;
    let image = decode_file(camera)?;

    // The replayed tracker output, grouped into frames by timestamp.
    let table = read_csv(tracks.as_ref())?;
    let mut frames: BTreeMap<u64, Vec<Detection>> = BTreeMap::new();
    for r in &table.rows {
        frames
            .entry((r.t * 1e3).round() as u64)
            .or_default()
            .push(r.detection);
    }

    for (tick, (millis, detections)) in frames.iter().enumerate() {
        let now = *millis as f64 / 1e3;
        match window.push_frame(now, detections) {
            // The decision knows too (Don't cross): these agents are unseen.
            Ok(report) if report.over_capacity > 0 => {
                eprintln!(
                    "t={now:.1}: {} detections over capacity",
                    report.over_capacity
                )
            }
            Ok(_) => {}
            Err(e) => eprintln!("t={now:.1}: frame refused: {e}"),
        }
        let camera_up = tick % 4 != 3;
        robot.decide_into(
            camera_up.then_some(&image),
            None,
            window.window()?,
            now,
            &mut decision,
        );
        let light = decision.light.as_ref().map(|l| l.state.to_string());
        println!(
            "t={now:>5.1}s  {:<11}  p_cross {}  light {:<7}  {:.1} ms  {}",
            if decision.cross() {
                "CROSS"
            } else {
                "DON'T CROSS"
            },
            decision
                .p_cross()
                .map_or("-   ".into(), |p| format!("{p:.2}")),
            light.as_deref().unwrap_or("-"),
            decision.timings.total.as_secs_f64() * 1e3,
            decision.verdict,
        );
    }
    Ok(())
}
