//! The `streetcross` binary end to end: the README's first command, the
//! exit codes, and errors that say what is wrong.

use std::path::PathBuf;

mod common;

use common::{streetcross, text};

fn scratch(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR"));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

#[test]
fn shipped_example_matches_the_reference() {
    let out = scratch("eth_pred.safetensors");
    let o = streetcross(&[
        "run",
        "--weights",
        "weights/example/ia_tcnn_xy_eth.safetensors",
        "--input",
        "weights/example/eth_scenes.io.safetensors",
        "--output",
        out.to_str().unwrap(),
        "--check",
        "weights/example/eth_scenes.io.safetensors",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(
        text(&o).contains("all 4 tensors within tolerance"),
        "{}",
        text(&o)
    );
    let got = streetcross::io::tensor_file::read_tensors(&out).unwrap();
    assert_eq!(got["mean"].shape, vec![4, 64, 12, 2]);
}

#[test]
fn check_fails_when_the_reference_disagrees() {
    // The golden of another model is a wrong reference: shapes differ.
    let out = scratch("mismatch.safetensors");
    let o = streetcross(&[
        "run",
        "--weights",
        "tests/golden/ia_tcnn_xy.safetensors",
        "--input",
        "tests/golden/ia_tcnn_xy.io.safetensors",
        "--output",
        out.to_str().unwrap(),
        "--check",
        "tests/golden/ia_drestcnn_xy.io.safetensors",
    ]);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    assert!(
        text(&o).contains("FAIL") || text(&o).contains("shape"),
        "{}",
        text(&o)
    );
}

#[test]
fn wrong_input_shape_is_a_clear_error() {
    let out = scratch("never.safetensors");
    let o = streetcross(&[
        "run",
        "--weights",
        "tests/golden/ia_tcnn_xy.safetensors",
        "--input",
        "tests/golden/ia_tcnn_pose.io.safetensors",
        "--output",
        out.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        text(&o).contains("input window has shape [3, 4, 10, 5], the network wants [3, 5, 8, 2]"),
        "{}",
        text(&o)
    );
    assert!(!out.exists(), "no output is written on error");
}

#[test]
fn usage_errors_exit_2_and_unknown_options_are_named() {
    let o = streetcross(&[
        "run",
        "--weights",
        "x",
        "--input",
        "y",
        "--output",
        "z",
        "--thread",
        "2",
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o).contains("--thread"), "{}", text(&o));
    let o = streetcross(&["frobnicate"]);
    assert_eq!(o.status.code(), Some(2));
    let o = streetcross(&[
        "run",
        "--isa",
        "neon",
        "--weights",
        "a",
        "--input",
        "b",
        "--output",
        "c",
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(text(&o).contains("neon"), "{}", text(&o));
}

#[test]
fn missing_weight_file_names_the_path() {
    let o = streetcross(&["inspect", "no/such/file.safetensors"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        text(&o).contains("no/such/file.safetensors"),
        "{}",
        text(&o)
    );
}

#[test]
fn inspect_reports_config_tensors_and_skipped_work() {
    let o = streetcross(&[
        "inspect",
        "weights/example/ia_tcnn_xy_eth.safetensors",
        "--json",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["network"], "ia_tcnn");
    assert_eq!(v["config"]["n_max"], 64);
    assert!(v["macs_per_scene"].as_u64().unwrap() < v["macs_per_scene_dense"].as_u64().unwrap());
    assert_eq!(v["tensors"].as_array().unwrap().len(), 8);
}

#[test]
fn inspect_and_bench_an_agent_frame_file() {
    let file = "tests/golden/ia_tcnn_xy_agent_full.safetensors";
    let o = streetcross(&["inspect", file]);
    assert!(o.status.success(), "{}", text(&o));
    let out = text(&o);
    assert!(
        out.contains("IA-TCNN frame: agent") && out.contains("7 nearest neighbours"),
        "{out}"
    );
    assert!(out.contains("multiply-adds per agent"), "{out}");
    let o = streetcross(&["inspect", file, "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(
        (&v["frame"], &v["neighbours"]),
        (&"agent".into(), &7.into())
    );
    let o = streetcross(&["inspect", "tests/golden/ia_tcnn_xy.safetensors", "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["frame"], "scene");
    assert!(v.get("neighbours").is_none());

    let o = streetcross(&[
        "bench",
        "--network",
        "ia_tcnn",
        "--weights",
        file,
        "--valid",
        "30",
        "--iters",
        "3",
        "--json",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["valid_slots"], 30);
    let o = streetcross(&[
        "bench",
        "--network",
        "ia_tcnn",
        "--weights",
        file,
        "--valid",
        "65",
        "--iters",
        "1",
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(
        text(&o).contains("the network has 64 slots"),
        "{}",
        text(&o)
    );
}

#[test]
fn every_command_has_help() {
    for cmd in [
        "run", "inspect", "compare", "classify", "decide", "predict", "bench",
    ] {
        let o = streetcross(&[cmd, "--help"]);
        assert!(o.status.success());
        assert!(
            text(&o).starts_with("Usage: streetcross"),
            "{cmd}: {}",
            text(&o)
        );
    }
    // No command, or help for one that does not exist: a usage error.
    let o = streetcross(&[]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("no command given") && text(&o).contains("Commands:"));
    let o = streetcross(&["help", "nosuch"]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(
        text(&o).contains("\"nosuch\": not a command"),
        "{}",
        text(&o)
    );
    let o = streetcross(&["help"]);
    assert!(o.status.success() && text(&o).contains("Commands:"));
}

#[test]
fn unshipped_variants_say_so_and_how_to_get_them() {
    for variant in ["ia_linconv", "ia_drestcnn"] {
        let o = streetcross(&["eval-trajectories", "--scene", "eth", "--model", variant]);
        assert_eq!(o.status.code(), Some(1), "{}", text(&o));
        let t = text(&o);
        assert!(
            t.contains(&format!("trained {variant} weights are not shipped")),
            "{t}"
        );
        assert!(
            t.contains("tools/train_ia_tcnn.py") && t.contains("--weights DIR"),
            "{t}"
        );
        assert!(!t.contains("No such file"), "{t}");
    }
}

#[test]
fn decide_replays_the_tracks_one_decision_per_tick() {
    let o = streetcross(&[
        "decide",
        "--weights",
        "tests/golden/arcp_avg.safetensors",
        "--tracks",
        "examples/data/street_scene.csv",
        "--image",
        "tests/golden/images/scene_rgb.png",
        "--allow-untrained",
        "--json",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&o.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 30, "one decision per distinct timestamp");
    for d in &lines {
        assert_eq!(d["mode"], "Full");
        let p = d["p_cross"].as_f64().unwrap();
        assert_eq!(d["cross"].as_bool().unwrap(), p >= 0.5);
        assert!(d["light"]["state"].is_string());
    }
    // Without a camera every decision is the fail-safe one, with its reason.
    let o = streetcross(&[
        "decide",
        "--weights",
        "tests/golden/arcp_avg.safetensors",
        "--tracks",
        "examples/data/street_scene.csv",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        out.lines()
            .all(|l| l.contains("DON'T CROSS") && l.contains("no camera image")),
        "{out}"
    );
}

#[test]
fn tracks_from_standard_input_equal_the_file() {
    use std::io::Write;
    let args = [
        "decide",
        "--weights",
        "tests/golden/arcp_avg.safetensors",
        "--image",
        "tests/golden/images/scene_rgb.png",
        "--allow-untrained",
        "--json",
        "--tracks",
    ];
    let from_file = streetcross(&[&args[..], &["examples/data/street_scene.csv"]].concat());
    assert!(from_file.status.success(), "{}", text(&from_file));
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_streetcross"))
        .args(args)
        .arg("-")
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let csv = std::fs::read(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/data/street_scene.csv"),
    )
    .unwrap();
    child.stdin.take().unwrap().write_all(&csv).unwrap();
    let from_stdin = child.wait_with_output().unwrap();
    assert!(from_stdin.status.success(), "{}", text(&from_stdin));
    // The same decisions; only the per-stage timings differ between runs.
    let decisions = |out: &[u8]| -> Vec<serde_json::Value> {
        String::from_utf8_lossy(out)
            .lines()
            .map(|l| {
                let mut d: serde_json::Value = serde_json::from_str(l).unwrap();
                d.as_object_mut().unwrap().remove("timings_ms");
                d
            })
            .collect()
    };
    let want = decisions(&from_file.stdout);
    assert_eq!(want.len(), 30);
    assert_eq!(decisions(&from_stdin.stdout), want);
}

#[test]
fn a_bad_track_file_names_the_line() {
    let bad = scratch("bad_tracks.csv");
    std::fs::write(
        &bad,
        "t,track_id,class,x,y,v,yaw\n0.0,1,car,1.0,2.0,,\n0.4,1,car,abc,2.0,,\n",
    )
    .unwrap();
    let o = streetcross(&[
        "decide",
        "--weights",
        "tests/golden/arcp_avg.safetensors",
        "--tracks",
        bad.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(text(&o).contains("line 3"), "{}", text(&o));
}

#[test]
fn predict_prints_every_agent_trajectory() {
    let o = streetcross(&[
        "predict",
        "--weights",
        "weights/example/ia_tcnn_xy_eth.safetensors",
        "--tracks",
        "examples/data/street_scene.csv",
        "--at",
        "6.0",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    let mut lines = out.lines();
    assert_eq!(
        lines.next(),
        Some("track_id,step,t,x,y,sigma_x,sigma_y,rho,p_valid")
    );
    // Four agents are seen before t = 6 s, 12 steps each.
    assert_eq!(lines.count(), 4 * 12);
}

#[test]
fn classify_reports_each_image_and_keeps_going() {
    let o = streetcross(&[
        "classify",
        "--weights",
        "tests/golden/attenet_small.safetensors",
        "tests/golden/images/scene_rgb.png",
        "README.md",
        "tests/golden/images/scene_gray.png",
        "--json",
    ]);
    assert_eq!(o.status.code(), Some(1), "one image is bad");
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let results = v["results"].as_array().unwrap();
    assert_eq!(results.len(), 3);
    assert!(results[0]["state"].is_string());
    assert!(
        results[1]["error"]
            .as_str()
            .unwrap()
            .contains("not a JPEG or PNG")
    );
    let sum: f64 = results[2]["probs"]
        .as_object()
        .unwrap()
        .values()
        .map(|p| p.as_f64().unwrap())
        .sum();
    assert!((sum - 1.0).abs() < 1e-5);
}

#[test]
fn bench_times_random_weights_for_a_config() {
    let cfg = scratch("bench_cfg.json");
    std::fs::write(
        &cfg,
        r#"{"format_version": 1, "network": "ia_tcnn", "profile": "pose", "n_max": 6, "t_obs": 8, "t_pred": 4, "filters": 16, "kernel": 5}"#,
    )
    .unwrap();
    let o = streetcross(&[
        "bench",
        "--network",
        "ia_tcnn",
        "--config",
        cfg.to_str().unwrap(),
        "--iters",
        "5",
        "--batch",
        "2",
        "--json",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["batch"], 2);
    assert!(
        v["median_ms"].as_f64().unwrap() > 0.0
            && v["p90_ms"].as_f64().unwrap() >= v["median_ms"].as_f64().unwrap()
    );
    // The weights must be of the network asked for.
    let o = streetcross(&[
        "bench",
        "--network",
        "attenet",
        "--config",
        cfg.to_str().unwrap(),
        "--iters",
        "1",
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    // Golden ARCP weights run too.
    let o = streetcross(&[
        "bench",
        "--network",
        "arcp",
        "--weights",
        "tests/golden/arcp_avg.safetensors",
        "--iters",
        "2",
    ]);
    assert!(o.status.success(), "{}", text(&o));
}

#[test]
fn decide_picks_the_newest_camera_frame_and_refuses_old_ones() {
    let dir = scratch("frames");
    std::fs::create_dir_all(&dir).unwrap();
    // Frames at 0 s and 4 s; the tracks run from 0 to 11.6 s.
    for name in ["0.0.png", "4.0.png"] {
        std::fs::copy("tests/golden/images/scene_rgb.png", dir.join(name)).unwrap();
    }
    std::fs::write(dir.join("notes.txt"), "not a frame").unwrap();
    let o = streetcross(&[
        "decide",
        "--weights",
        "tests/golden/arcp_avg.safetensors",
        "--tracks",
        "examples/data/street_scene.csv",
        "--frames",
        dir.to_str().unwrap(),
        "--allow-untrained",
        "--json",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    for line in String::from_utf8_lossy(&o.stdout).lines() {
        let d: serde_json::Value = serde_json::from_str(line).unwrap();
        let t = d["t"].as_f64().unwrap();
        // A frame at most 1 s old is used; later ticks fail safe.
        let has_image = t <= 1.0 + 1e-9 || (4.0..=5.0 + 1e-9).contains(&t);
        assert_eq!(d["mode"] == "Full", has_image, "t = {t}: {d}");
        if !has_image {
            assert_eq!(d["cross"], false);
        }
    }
}

#[test]
fn plot_creates_missing_folders_like_run_does() {
    let dir = scratch("plot_new_folder");
    let _ = std::fs::remove_dir_all(&dir);
    let out = dir.join("nested").join("x.png");
    let o = streetcross(&[
        "plot-trajectories",
        "--model",
        "cv",
        "--tracks",
        "examples/data/street_scene.csv",
        "--at",
        "6",
        "--threads",
        "1",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let bytes = std::fs::read(&out).expect("the PNG was written");
    assert!(bytes.starts_with(b"\x89PNG"));
}
