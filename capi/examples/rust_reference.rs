//! The Rust API's results on the shipped example, in the text form the C
//! and C++ examples print (`capi/test.sh` compares them byte for byte).
//!
//! ```text
//! cargo run -p streetcross-capi --example rust_reference -- OUT_DIR
//! ```
//! Writes, into OUT_DIR: `rust.txt` (the robot loop of README's `decide`
//! command, then IA-TCNN alone on the four ETH windows), and the inputs the
//! C programs cannot decode themselves: `scene.ppm` (the camera image, 8-bit
//! RGB) and `eth_window.f32`, `eth_mask.f32` (little-endian floats).
//!
//! Every float is printed as its bits in hex, so equal text means equal
//! values, not values equal to a printed precision.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use streetcross::Isa;
use streetcross::crossing::{CrossingPredictor, Decision, Mode, Safety};
use streetcross::io::image::decode_file;
use streetcross::io::tensor_file::read_tensors;
use streetcross::io::tracks::read_csv;
use streetcross::kernels::ThreadPool;
use streetcross::nets::ia_tcnn::{IaTcnn, Prediction};
use streetcross::ros2;
use streetcross::scene::Detection;

const WEIGHTS: &str = "tests/golden/arcp_avg.safetensors";
const TRACKS: &str = "examples/data/street_scene.csv";
const CAMERA: &str = "tests/golden/images/scene_rgb.png";
const IA_TCNN: &str = "weights/example/ia_tcnn_xy_eth.safetensors";
const ETH: &str = "weights/example/eth_scenes.io.safetensors";

fn main() -> std::process::ExitCode {
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn run() -> streetcross::Result<()> {
    let out_dir = PathBuf::from(
        std::env::args()
            .nth(1)
            .unwrap_or_else(|| "target/capi".into()),
    );
    std::fs::create_dir_all(&out_dir).map_err(|e| streetcross::Error::io(&out_dir, e))?;
    let root = root();
    let mut text = String::new();

    // The robot loop.
    let mut robot = CrossingPredictor::load(root.join(WEIGHTS), 2)?;
    robot.set_safety(Safety {
        allow_untrained: true,
        ..robot.safety()
    });
    let mut tracks = robot.tracker(64)?;
    let camera = decode_file(root.join(CAMERA))?;
    write_ppm(&out_dir.join("scene.ppm"), &camera)?;
    let table = read_csv(&root.join(TRACKS))?;
    // Frames in file order of their first row, grouped by time, as the
    // C programs read the file.
    let mut frames: Vec<(f64, Vec<Detection>)> = Vec::new();
    for r in &table.rows {
        match frames.last_mut() {
            Some((t, dets)) if *t == r.t => dets.push(r.detection),
            _ => frames.push((r.t, vec![r.detection])),
        }
    }
    let mut d = Decision::default();
    for (t, detections) in &frames {
        let pushed = tracks.push_frame(*t, detections);
        let window = tracks.window()?;
        robot.decide_into(Some(&camera), None, window, *t, &mut d);
        let labels: Vec<u8> = tracks
            .slot_classes()
            .iter()
            .map(|c| c.map_or(ros2::label::UNKNOWN, ros2::agent_label))
            .collect();
        let window = tracks.window()?;
        let _ = writeln!(
            text,
            "tick t={t:.3} pushed={}",
            pushed.map_or("refused".into(), |r| r.accepted.to_string())
        );
        write_decision(&mut text, &d);
        if let Some(p) = &d.trajectories {
            let frame_interval = robot
                .model()
                .tcnn()
                .and_then(|t| t.config().frame_interval)
                .map(f64::from);
            let step = ros2::time_step(window, frame_interval).unwrap_or(0.0);
            for o in ros2::predicted_objects(p, window, &labels, step)? {
                write_object(&mut text, &o);
            }
        }
        if let Some(l) = &d.light {
            for e in ros2::traffic_light_elements(l) {
                let _ = writeln!(
                    text,
                    "  light_element color={} shape={} status={} confidence={}",
                    e.color,
                    e.shape,
                    e.status,
                    bits(&[e.confidence])
                );
            }
        }
    }

    // IA-TCNN alone on the four ETH windows.
    let io = read_tensors(&root.join(ETH))?;
    let (window, mask) = (&io["window"], &io["mask"]);
    write_f32(&out_dir.join("eth_window.f32"), &window.data)?;
    write_f32(&out_dir.join("eth_mask.f32"), &mask.data)?;
    let net = IaTcnn::load(root.join(IA_TCNN), Isa::selected()?)?;
    let batch = window.shape[0];
    let mut ws = net.workspace(batch);
    let pool = ThreadPool::new(2)?;
    let p = net.forward(&pool, &window.data, &mask.data, &mut ws)?;
    let _ = writeln!(text, "ia_tcnn batch={batch}");
    write_prediction(&mut text, p);

    let path = out_dir.join("rust.txt");
    std::fs::write(&path, text).map_err(|e| streetcross::Error::io(&path, e))
}

fn bits(values: &[f32]) -> String {
    values
        .iter()
        .map(|v| format!("{:08x}", v.to_bits()))
        .collect::<Vec<_>>()
        .join(",")
}

fn bits64(values: &[f64]) -> String {
    values
        .iter()
        .map(|v| format!("{:016x}", v.to_bits()))
        .collect::<Vec<_>>()
        .join(",")
}

fn write_decision(text: &mut String, d: &Decision) {
    let mode = match d.mode {
        Mode::Full => "full",
        Mode::MotionOnly => "motion_only",
        Mode::NotRun => "not_run",
    };
    let _ = writeln!(
        text,
        "  cross={} mode={mode} p_cross={} reason={}",
        u8::from(d.cross()),
        d.p_cross().map_or("-".into(), |p| bits(&[p])),
        d.verdict
    );
    if let Some(l) = &d.light {
        let _ = writeln!(text, "  light class={} probs={}", l.class, bits(&l.probs));
    }
    if let Some(p) = &d.trajectories {
        write_prediction(text, p);
    }
    let _ = writeln!(text, "  dropped={:?}", d.dropped_agents);
}

fn write_prediction(text: &mut String, p: &Prediction) {
    let _ = writeln!(text, "  mean={}", bits(&p.mean));
    let _ = writeln!(text, "  sigma={}", bits(&p.sigma));
    let _ = writeln!(text, "  rho={}", bits(&p.rho));
    let _ = writeln!(text, "  p_valid={}", bits(&p.p_valid));
    let _ = writeln!(text, "  quat={}", bits(&p.quat));
}

fn write_object(text: &mut String, o: &ros2::PredictedObject) {
    let path = &o.predicted_paths[0];
    let pose = |p: &ros2::Pose| bits64(&[p.x, p.y, p.z, p.qx, p.qy, p.qz, p.qw]);
    let _ = writeln!(
        text,
        "  object track={} label={} existence={} step={}s{}ns confidence={} initial={}",
        o.track_id,
        o.label,
        bits(&[o.existence_probability]),
        path.time_step.sec,
        path.time_step.nanosec,
        bits(&[path.confidence]),
        pose(&o.initial_pose)
    );
    for (p, c) in path.path.iter().zip(&path.covariance) {
        let _ = writeln!(
            text,
            "    pose={} cov={}",
            pose(p),
            bits64(&[c[0], c[1], c[6], c[7]])
        );
    }
}

fn write_ppm(path: &Path, img: &streetcross::io::image::Rgb) -> streetcross::Result<()> {
    let mut bytes = format!("P6\n{} {}\n255\n", img.width, img.height).into_bytes();
    for &v in &img.data {
        if v.fract() != 0.0 || !(0.0..=255.0).contains(&v) {
            return Err(streetcross::Error::invalid(
                CAMERA,
                "not an 8-bit image: the C programs take 8-bit pixels",
            ));
        }
        bytes.push(v as u8);
    }
    std::fs::write(path, bytes).map_err(|e| streetcross::Error::io(path, e))
}

fn write_f32(path: &Path, values: &[f32]) -> streetcross::Result<()> {
    let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
    std::fs::write(path, bytes).map_err(|e| streetcross::Error::io(path, e))
}
