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

/// A position that encodes (frame, pedestrian), so any misalignment shows.
fn xy_of(frame: f64, ped: u64) -> (f32, f32) {
    ((ped as f64 * 100.0 + frame / 10.0) as f32, -(ped as f32))
}

/// A Social-GAN folder `<dir>/hotel/train/{a,b}.txt` (frame ids and
/// pedestrian ids written as floats, as in the data).
///
/// `a.txt`: 22 distinct frames, 0, 10, ..., 190, then 500 and 510 (a gap is
/// not a break), so 3 windows. Per frame the rows come in the order 7, 3, 5,
/// 9, 8 (not by id). Ped 7 is in every frame; ped 8 in frames 0..=19; ped 3
/// from index 2 on; ped 5 at indices 2..=10; ped 9 from index 12 on (only
/// ever in a window's future: never a slot). Scored: window 0 has 7 and 8,
/// window 1 only 7, window 2 has 3 and 7.
///
/// `b.txt`: 21 frames; ped 1 at indices 0..=4, ped 2 at 3..=20: 2 windows,
/// neither with a scored agent.
fn social_gan_folder(name: &str) -> PathBuf {
    let dir = scratch(name);
    let _ = std::fs::remove_dir_all(&dir);
    let train = dir.join("hotel").join("train");
    std::fs::create_dir_all(&train).unwrap();
    let frames: Vec<f64> = (0..20)
        .map(|i| 10.0 * f64::from(i))
        .chain([500.0, 510.0])
        .collect();
    let mut a = String::new();
    for (i, &f) in frames.iter().enumerate() {
        for ped in [7u64, 3, 5, 9, 8] {
            let here = match ped {
                3 => i >= 2,
                5 => (2..=10).contains(&i),
                9 => i >= 12,
                8 => i <= 19,
                _ => true,
            };
            if here {
                let (x, y) = xy_of(f, ped);
                a.push_str(&format!("{f:.1}\t{ped}.0\t{x}\t{y}\n"));
            }
        }
    }
    std::fs::write(train.join("a.txt"), a).unwrap();
    let mut b = String::new();
    for i in 0..21u32 {
        let f = 10.0 * f64::from(i);
        for ped in [1u64, 2] {
            if (ped == 1 && i <= 4) || (ped == 2 && i >= 3) {
                let (x, y) = xy_of(f, ped);
                b.push_str(&format!("{f:.1}\t{ped}.0\t{x}\t{y}\n"));
            }
        }
    }
    std::fs::write(train.join("b.txt"), b).unwrap();
    dir
}

/// The `__metadata__` of a safetensors file.
fn metadata(path: &std::path::Path) -> serde_json::Value {
    let bytes = std::fs::read(path).unwrap();
    let len = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + len]).unwrap();
    header["__metadata__"].clone()
}

#[test]
fn export_windows_eth_ucy_keeps_windows_by_min_scored() {
    let dir = social_gan_folder("eth_ucy_export");
    let export = |min_scored: Option<&str>, n_max: &str, out: &str| {
        let out = dir.join(out);
        let mut args = vec![
            "export-windows",
            "--dataset",
            "eth_ucy",
            "--scene",
            "hotel",
            "--split",
            "train",
            "--data",
            dir.to_str().unwrap(),
            "--n-max",
            n_max,
            "--out",
            out.to_str().unwrap(),
        ];
        if let Some(k) = min_scored {
            args.extend(["--min-scored", k]);
        }
        let o = streetcross(&args);
        assert!(o.status.success(), "{}", text(&o));
        (out, text(&o))
    };

    // --min-scored 0: every window, file by file.
    let (all, said) = export(Some("0"), "4", "all.safetensors");
    assert!(said.contains("5 windows"), "{said}");
    let t = streetcross::io::tensor_file::read_tensors(&all).unwrap();
    assert_eq!(t["window"].shape, [5, 4, 8, 2]);
    assert_eq!(t["mask"].shape, [5, 4, 8]);
    assert_eq!(t["future"].shape, [5, 4, 12, 2]);
    assert_eq!(t["future_mask"].shape, [5, 4, 12]);
    assert_eq!(t["scored"].shape, [5, 4]);
    let m = metadata(&all);
    assert_eq!(m["dataset"], "eth_ucy");
    assert_eq!(m["scene"], "hotel");
    assert_eq!(m["split"], "train");
    assert_eq!(m["min_scored"], "0");
    assert_eq!(m["profile"], "xy");
    assert_eq!(m["t_obs"], "8");
    assert_eq!(m["t_pred"], "12");
    assert_eq!(m["frame_steps"], "[10,10]");
    assert_eq!(m["files"], r#"["hotel/train/a.txt","hotel/train/b.txt"]"#);
    assert_eq!(m["dropped_agents"], "0");
    let keys: Vec<String> = serde_json::from_str(m["window_keys"].as_str().unwrap()).unwrap();
    assert_eq!(
        keys,
        [
            "a.txt frame index 0",
            "a.txt frame index 1",
            "a.txt frame index 2",
            "b.txt frame index 0",
            "b.txt frame index 1"
        ]
    );
    let xy = |name: &str, w: usize, slot: usize, k: usize, len: usize| {
        let o = ((w * 4 + slot) * len + k) * 2;
        (t[name].data[o], t[name].data[o + 1])
    };
    let flag = |name: &str, w: usize, slot: usize, len: usize| -> Vec<f32> {
        let o = (w * 4 + slot) * len;
        t[name].data[o..o + len].to_vec()
    };
    let scored = |w: usize| t["scored"].data[w * 4..(w + 1) * 4].to_vec();
    // Window 0: slots by first detection, ties by the smaller id: 7, 8 (frame
    // 0), then 3, 5 (frame index 2); 9 is only in the future.
    assert_eq!(xy("window", 0, 0, 0, 8), xy_of(0.0, 7));
    assert_eq!(xy("window", 0, 1, 0, 8), xy_of(0.0, 8));
    assert_eq!(flag("mask", 0, 2, 8), [0., 0., 1., 1., 1., 1., 1., 1.]);
    assert_eq!(xy("window", 0, 2, 2, 8), xy_of(20.0, 3));
    assert_eq!(xy("window", 0, 3, 2, 8), xy_of(20.0, 5));
    assert_eq!(xy("window", 0, 2, 0, 8), (0.0, 0.0)); // masked: zero
    let mut ped5 = vec![1.0; 3];
    ped5.resize(12, 0.0); // ped 5 is seen up to index 10
    assert_eq!(flag("future_mask", 0, 3, 12), ped5);
    assert_eq!(scored(0), [1., 1., 0., 0.]);
    // Window 1: the 12th future frame is frame 500 (after the gap).
    assert_eq!(xy("future", 1, 0, 11, 12), xy_of(500.0, 7));
    assert_eq!(flag("future_mask", 1, 1, 12)[11], 0.0); // ped 8 is gone
    assert_eq!(scored(1), [1., 0., 0., 0.]);
    // Window 2: all four first seen in its first frame, so by id: 3, 5, 7, 8.
    assert_eq!(xy("window", 2, 0, 0, 8), xy_of(20.0, 3));
    assert_eq!(xy("window", 2, 2, 0, 8), xy_of(20.0, 7));
    assert_eq!(scored(2), [1., 0., 1., 0.]);
    // b.txt window 0: ped 1 in the first 5 frames, ped 2 from the fourth on;
    // neither in all 20 (kept only with --min-scored 0).
    assert_eq!(flag("mask", 3, 0, 8), [1., 1., 1., 1., 1., 0., 0., 0.]);
    assert_eq!(flag("mask", 3, 1, 8), [0., 0., 0., 1., 1., 1., 1., 1.]);
    assert_eq!(xy("window", 3, 1, 3, 8), xy_of(30.0, 2));
    assert_eq!(flag("future_mask", 3, 0, 12), [0.0; 12]);
    assert_eq!(scored(3), [0.0; 4]);
    assert_eq!(scored(4), [0.0; 4]);

    // The evaluation protocol (the default, and --min-scored 2): windows with
    // at least 2 scored agents only, the same tensors.
    for (min_scored, out) in [
        (None, "default.safetensors"),
        (Some("2"), "two.safetensors"),
    ] {
        let (path, said) = export(min_scored, "4", out);
        assert!(said.contains("2 windows"), "{said}");
        let two = streetcross::io::tensor_file::read_tensors(&path).unwrap();
        assert_eq!(two["window"].shape, [2, 4, 8, 2]);
        let m = metadata(&path);
        assert_eq!(m["min_scored"], "2");
        let keys: Vec<String> = serde_json::from_str(m["window_keys"].as_str().unwrap()).unwrap();
        assert_eq!(keys, ["a.txt frame index 0", "a.txt frame index 2"]);
        for name in ["window", "mask", "future", "future_mask", "scored"] {
            let per = t[name].data.len() / 5;
            let want: Vec<f32> = [0, 2]
                .iter()
                .flat_map(|&w| t[name].data[w * per..(w + 1) * per].to_vec())
                .collect();
            assert_eq!(two[name].data, want, "{name}");
        }
    }

    // N_max 3: the fourth agent of windows 0, 1 and 2 is dropped and counted.
    let (path, said) = export(Some("0"), "3", "three.safetensors");
    assert!(
        said.contains("3 agents (0 of them scored) did not fit"),
        "{said}"
    );
    assert_eq!(metadata(&path)["dropped_agents"], "3");

    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn export_windows_eth_ucy_usage_errors() {
    let out = scratch("never_eth_ucy.safetensors");
    let out = out.to_str().unwrap();
    let base = ["export-windows", "--out", out];
    let run = |extra: &[&str]| {
        let args: Vec<&str> = base.iter().chain(extra).copied().collect();
        streetcross(&args)
    };
    // Exit status 2 and the message of a usage error.
    let usage = |extra: &[&str], want: &str| {
        let args: Vec<&str> = extra.iter().copied().chain(["--split", "train"]).collect();
        let o = run(&args);
        assert_eq!(o.status.code(), Some(2), "{}", text(&o));
        assert!(text(&o).contains(want), "{}", text(&o));
    };
    usage(
        &["--dataset", "eth_ucy", "--scene", "paris"],
        "--scene \"paris\": expected one of eth, hotel",
    );
    usage(&["--dataset", "eth_ucy"], "--dataset eth_ucy needs --scene");
    usage(
        &["--dataset", "lcas", "--scene", "eth"],
        "--scene is for --dataset eth_ucy",
    );
    usage(
        &["--dataset", "dut", "--min-scored", "0"],
        "--min-scored is for --dataset eth_ucy",
    );
    usage(
        &["--dataset", "eth", "--scene", "eth"],
        "expected eth_ucy, lcas, dut or scenarios",
    );
    // Exit status 1 and the message of a data error, exporting the hotel
    // scene's `split` from `dir`.
    let data_error = |dir: &PathBuf, split: &str, want: &str| {
        let o = run(&[
            "--dataset",
            "eth_ucy",
            "--scene",
            "hotel",
            "--split",
            split,
            "--data",
            dir.to_str().unwrap(),
        ]);
        assert_eq!(o.status.code(), Some(1), "{}", text(&o));
        assert!(text(&o).contains(want), "{}", text(&o));
    };
    // A folder without the split: a data error naming it.
    let dir = social_gan_folder("eth_ucy_no_val");
    data_error(&dir, "val", "hotel/val");
    // Enough windows, but none with 2 scored agents: the file is not written.
    let dir2 = scratch("eth_ucy_none_scored");
    let _ = std::fs::remove_dir_all(&dir2);
    std::fs::create_dir_all(dir2.join("hotel/train")).unwrap();
    std::fs::copy(
        dir.join("hotel/train/b.txt"),
        dir2.join("hotel/train/b.txt"),
    )
    .unwrap();
    data_error(&dir2, "train", "no windows to export (min_scored 2)");
    for d in [dir, dir2] {
        let _ = std::fs::remove_dir_all(d);
    }
}
