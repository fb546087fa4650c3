//! Classifying the traffic light in a region of a full camera frame
//! (`io::image::Roi`): the library's preprocessing, the robot API and
//! `streetcross classify --roi`. A region gives exactly what the same
//! pixels give when cut out and saved as an image of their own; a region
//! that is empty or not inside the frame is an error naming both.

mod common;

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use common::{golden, streetcross, text};
use image::ImageEncoder;
use image::codecs::png::PngEncoder;
use serde_json::Value;
use streetcross::Error;
use streetcross::crossing::{CrossingPredictor, Reason, Safety, Verdict};
use streetcross::io::image::{Fit, Preprocess, Rgb, Roi, decode_file};
use streetcross::io::tensor_file::{read_tensors, write_tensors};
use streetcross::kernels::{Isa, ThreadPool};
use streetcross::nets::attenet::Attenet;
use streetcross::scene::{AgentClass, Detection};

fn scratch(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("light_region");
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

/// The 400 x 300 test scene; its traffic-light housing spans columns
/// 170..230 and rows 40..250.
fn scene() -> Rgb {
    decode_file(golden("images/scene_rgb.png")).unwrap()
}

const LIGHT: Roi = Roi {
    x: 160,
    y: 30,
    width: 80,
    height: 230,
};

/// The pixels of `roi`, copied into an image of their own.
fn cut(frame: &Rgb, roi: Roi) -> Rgb {
    let mut data = Vec::with_capacity(roi.width * roi.height * 3);
    for y in roi.y..roi.y + roi.height {
        let row = (y * frame.width + roi.x) * 3;
        data.extend_from_slice(&frame.data[row..row + roi.width * 3]);
    }
    Rgb {
        width: roi.width,
        height: roi.height,
        data,
    }
}

/// `img` saved as a PNG (lossless, so decoding it gives the same pixels).
fn save_png(img: &Rgb, path: &Path) {
    let bytes: Vec<u8> = img.data.iter().map(|&v| v as u8).collect();
    let mut png = Vec::new();
    PngEncoder::new(&mut png)
        .write_image(
            &bytes,
            img.width as u32,
            img.height as u32,
            image::ExtendedColorType::Rgb8,
        )
        .unwrap();
    std::fs::write(path, png).unwrap();
}

fn settings(fit: Fit) -> Preprocess {
    Preprocess {
        resize: 72,
        size: 64,
        mean: [0.485, 0.456, 0.406],
        std: [0.229, 0.224, 0.225],
        fit,
    }
}

/// attenet_small's weights with `fit: "pad"` in the config (same tensors).
fn attenet_small_pad(name: &str) -> PathBuf {
    let src = golden("attenet_small.safetensors");
    let bytes = std::fs::read(&src).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header: Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    let config = header["__metadata__"]["config"].as_str().unwrap();
    let mut config: serde_json::Map<String, Value> = serde_json::from_str(config).unwrap();
    config.insert("fit".into(), "pad".into());
    let meta = HashMap::from([("config".to_string(), Value::Object(config).to_string())]);
    let tensors = read_tensors(&src).unwrap();
    let list: Vec<(&str, &[usize], &[f32])> = tensors
        .iter()
        .map(|(k, t)| (k.as_str(), t.shape.as_slice(), t.data.as_slice()))
        .collect();
    // A file per test: tests run in parallel threads, and one must not
    // read the file while another rewrites it.
    let path = scratch(&format!("attenet_small_pad_{name}.safetensors"));
    write_tensors(&path, &list, Some(&meta)).unwrap();
    path
}

#[test]
fn a_region_is_preprocessed_as_its_pixels_cut_out() {
    let frame = scene();
    let regions = [
        LIGHT,
        Roi::full(400, 300),
        Roi {
            x: 399,
            y: 299,
            width: 1,
            height: 1,
        },
        Roi {
            x: 0,
            y: 250,
            width: 400,
            height: 50,
        },
        Roi {
            x: 390,
            y: 0,
            width: 10,
            height: 300,
        },
        Roi {
            x: 17,
            y: 23,
            width: 91,
            height: 40,
        },
    ];
    let mut scratch = Vec::new();
    for fit in Fit::ALL {
        let p = settings(fit);
        for roi in regions {
            let mut got = vec![f32::NAN; 64 * 64 * 3];
            p.apply_region(&frame, roi, &mut got, &mut scratch).unwrap();
            let mut want = vec![f32::NAN; 64 * 64 * 3];
            p.apply(&cut(&frame, roi), &mut want, &mut Vec::new())
                .unwrap();
            assert_eq!(got, want, "{} {roi}", fit.name());
        }
    }
}

#[test]
fn bad_regions_name_the_region_and_the_frame() {
    let frame = scene();
    let p = settings(Fit::Pad);
    let mut out = vec![0.0; 64 * 64 * 3];
    let cases = [
        (Roi { width: 0, ..LIGHT }, "0 x 230 at (160, 30) is empty"),
        (Roi { height: 0, ..LIGHT }, "80 x 0 at (160, 30) is empty"),
        (
            Roi { x: 321, ..LIGHT },
            "80 x 230 at (321, 30) is not inside the 400 x 300 frame: it spans columns 321..401",
        ),
        (
            Roi { y: 71, ..LIGHT },
            "80 x 230 at (160, 71) is not inside the 400 x 300 frame: it spans columns 160..240 and rows 71..301",
        ),
        (
            Roi {
                x: usize::MAX,
                ..LIGHT
            },
            "is not inside the 400 x 300 frame",
        ),
    ];
    for (roi, words) in cases {
        let e = p
            .apply_region(&frame, roi, &mut out, &mut Vec::new())
            .unwrap_err();
        assert!(matches!(e, Error::Invalid { .. }), "{e:?}");
        let msg = e.to_string();
        assert!(
            msg.contains("region of interest") && msg.contains(words),
            "{roi}: {msg}"
        );
        assert!(msg.contains("400 x 300"), "{roi}: {msg}");
    }
    // The last pixel fits; one more does not.
    let corner = Roi {
        x: 399,
        y: 299,
        width: 1,
        height: 1,
    };
    assert!(corner.check(400, 300).is_ok());
    assert!(Roi { width: 2, ..corner }.check(400, 300).is_err());
}

/// Classifying a region of a frame gives exactly the probabilities of the
/// same pixels saved as a PNG and classified as a file, for a crop model
/// and a pad model.
#[test]
fn classifying_a_region_equals_classifying_the_saved_crop() {
    let frame = scene();
    let crop_png = scratch("light_crop.png");
    save_png(&cut(&frame, LIGHT), &crop_png);
    let pool = ThreadPool::new(1).unwrap();
    for weights in [
        golden("attenet_small.safetensors"),
        attenet_small_pad("region"),
    ] {
        let net = Attenet::load(&weights, Isa::selected().unwrap()).unwrap();
        let pre = net.config().preprocess();
        let mut ws = net.workspace(1);
        let mut input = vec![0.0; 64 * 64 * 3];
        let mut scratch = Vec::new();
        pre.apply_region(&frame, LIGHT, &mut input, &mut scratch)
            .unwrap();
        let from_region = net.forward(&pool, &input, &mut ws).unwrap().probs.clone();
        let file_input = pre.image_file(&crop_png).unwrap();
        let from_file = net
            .forward(&pool, &file_input, &mut ws)
            .unwrap()
            .probs
            .clone();
        assert_eq!(from_region, from_file, "{}", weights.display());
        // The whole frame is another input: the region is really used.
        pre.apply(&frame, &mut input, &mut scratch).unwrap();
        let whole = net.forward(&pool, &input, &mut ws).unwrap().probs.clone();
        assert_ne!(whole, from_region, "{}", weights.display());
    }
}

fn classify_json(args: &[&str]) -> (Option<i32>, Value, String) {
    let mut all = vec!["classify", "--json"];
    all.extend_from_slice(args);
    let o = streetcross(&all);
    let v = serde_json::from_slice(&o.stdout).unwrap_or(Value::Null);
    (o.status.code(), v, text(&o))
}

#[test]
fn cli_roi_classifies_the_region() {
    let crop_png = scratch("cli_light_crop.png");
    save_png(&cut(&scene(), LIGHT), &crop_png);
    let pad = attenet_small_pad("cli");
    for weights in [
        "tests/golden/attenet_small.safetensors",
        pad.to_str().unwrap(),
    ] {
        let (code, region, out) = classify_json(&[
            "--weights",
            weights,
            "--roi",
            "160,30,80,230",
            "tests/golden/images/scene_rgb.png",
        ]);
        assert_eq!(code, Some(0), "{out}");
        assert_eq!(
            region["roi"],
            serde_json::json!({"x": 160, "y": 30, "width": 80, "height": 230})
        );
        let (code, file, out) = classify_json(&["--weights", weights, crop_png.to_str().unwrap()]);
        assert_eq!(code, Some(0), "{out}");
        assert_eq!(
            region["results"][0]["probs"], file["results"][0]["probs"],
            "{weights}"
        );
    }
}

#[test]
fn cli_roi_errors() {
    let w = "tests/golden/attenet_small.safetensors";
    let img = "tests/golden/images/scene_rgb.png";
    for bad in ["1,2,3", "1,2,3,4,5", "a,b,c,d", "-1,0,4,4", "0,0,0,5", ""] {
        let o = streetcross(&["classify", "--weights", w, "--roi", bad, img]);
        assert_eq!(o.status.code(), Some(2), "--roi {bad:?}: {}", text(&o));
        assert!(text(&o).contains("--roi"), "{}", text(&o));
    }
    // Parsed, but not inside this image: that image's error, exit code 1.
    let (code, v, out) = classify_json(&["--weights", w, "--roi", "350,0,100,10", img]);
    assert_eq!(code, Some(1), "{out}");
    let error = v["results"][0]["error"].as_str().unwrap();
    assert!(
        error.contains("100 x 10 at (350, 0)") && error.contains("400 x 300 frame"),
        "{error}"
    );
}

/// The robot API: a light region decides as the region's pixels alone do;
/// a region outside the camera image is a fail-safe Don't cross.
#[test]
fn decide_with_a_light_region() {
    // A seeded random model: it may decide only when allowed to.
    let mut robot = CrossingPredictor::load(golden("arcp_avg.safetensors"), 1)
        .unwrap()
        .with_safety(Safety {
            allow_untrained: true,
            ..Safety::default()
        });
    let mut tracks = robot.tracker(16).unwrap();
    let mut now = 0.0;
    for tick in 0..8 {
        now = tick as f64 * 0.4;
        let seen = [Detection {
            track_id: 7,
            class: AgentClass::Pedestrian,
            x: 4.0 - 0.5 * now as f32,
            y: 2.0,
            v: None,
            yaw: None,
        }];
        let _ = tracks.push_frame(now, &seen).unwrap();
    }
    let frame = scene();
    let window = tracks.window().unwrap();
    let region = robot.decide(Some(&frame), Some(LIGHT), window, now);
    let cut_out = robot.decide(Some(&cut(&frame, LIGHT)), None, window, now);
    assert!(region.p_cross().is_some(), "{}", region.verdict);
    assert_eq!(region.p_cross(), cut_out.p_cross());
    assert_eq!(region.light, cut_out.light);
    let whole = robot.decide(Some(&frame), None, window, now);
    assert_ne!(whole.light, region.light, "the region is really used");

    let outside = Roi { x: 330, ..LIGHT };
    let d = robot.decide(Some(&frame), Some(outside), window, now);
    let Verdict::DontCross {
        reason: Reason::Error(e),
    } = &d.verdict
    else {
        panic!("expected an error, got {}", d.verdict);
    };
    let msg = e.to_string();
    assert!(
        msg.contains("80 x 230 at (330, 30)") && msg.contains("400 x 300"),
        "{msg}"
    );
    assert!(d.light.is_none());
}
