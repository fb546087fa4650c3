//! The traffic-light evaluation: metrics on hand-made predictions, the
//! split rule, the colour rule on the real photos (skipped when
//! `../shared/data` is absent), each perturbation on small synthetic images,
//! and `streetcross eval-lights` end to end with a seeded small AtteNet on
//! synthetic photos.

use std::path::{Path, PathBuf};

mod common;

use common::{golden, streetcross, text};
use serde_json::Value;
use streetcross::Isa;
use streetcross::eval::lights::{
    self, ColorRule, Lamp, LightModel, LightSplit, LightsReport, Perturbation, gaussian_blur,
    jpeg_roundtrip, rotate, scale_values, shift,
};
use streetcross::io::image::Rgb;
use streetcross::kernels::ThreadPool;
use streetcross::nets::attenet::Attenet;

fn scratch(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
        .join("eval_lights")
        .join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn names(v: &[&str]) -> Vec<String> {
    v.iter().map(|s| s.to_string()).collect()
}

fn row(label: &str, probs: &[f32]) -> (PathBuf, String, Vec<f32>) {
    (
        PathBuf::from(format!("{label}.jpg")),
        label.to_string(),
        probs.to_vec(),
    )
}

// ---------------------------------------------------------------------------
// Metrics

/// Model order red, green, yellow (the trainer's); six photos with a known
/// outcome each.
fn hand_made() -> LightsReport {
    let classes = names(&["red", "green", "yellow"]);
    let rows = vec![
        row("red", &[0.9, 0.05, 0.05]),  // right
        row("red", &[0.3, 0.6, 0.1]),    // red read as green
        row("red", &[0.7, 0.1, 0.2]),    // right
        row("green", &[0.2, 0.8, 0.0]),  // right
        row("green", &[0.1, 0.3, 0.6]),  // read as yellow
        row("yellow", &[0.5, 0.1, 0.4]), // read as red
    ];
    LightsReport::new(&classes, rows).unwrap()
}

#[test]
fn confusion_precision_recall_and_red_as_green() {
    let r = hand_made();
    assert_eq!(r.classes, names(&["red", "green", "yellow"]));
    // Rows true, columns predicted.
    assert_eq!(
        r.confusion,
        vec![vec![2, 1, 0], vec![0, 1, 1], vec![1, 0, 0]]
    );
    assert!((r.accuracy - 3.0 / 6.0).abs() < 1e-12);
    let red = r.class("red").unwrap();
    assert_eq!((red.support, red.predicted), (3, 3));
    assert!((red.precision.unwrap() - 2.0 / 3.0).abs() < 1e-12);
    assert!((red.recall.unwrap() - 2.0 / 3.0).abs() < 1e-12);
    let green = r.class("green").unwrap();
    assert!((green.precision.unwrap() - 0.5).abs() < 1e-12);
    assert!((green.recall.unwrap() - 0.5).abs() < 1e-12);
    let yellow = r.class("yellow").unwrap();
    assert_eq!(yellow.precision, Some(0.0));
    assert_eq!(yellow.recall, Some(0.0));
    assert_eq!((r.red_as_green, r.red_photos), (1, 3));
    assert!((r.red_as_green_share().unwrap() - 1.0 / 3.0).abs() < 1e-12);
    assert_eq!(r.photos[1].predicted, 1);
    assert_eq!(r.photos.len(), 6);
}

#[test]
fn pr_curve_points_end_points_and_average_precision() {
    let r = hand_made();
    let red = r.pr_curves.iter().find(|c| c.class == "red").unwrap();
    // Red scores, highest first: 0.9 R, 0.7 R, 0.5 Y, 0.3 R, 0.2 G, 0.1 G.
    let got: Vec<(f32, f64, f64)> = red
        .points
        .iter()
        .map(|p| (p.threshold, p.precision, p.recall))
        .collect();
    let want = [
        (0.9, 1.0, 1.0 / 3.0),
        (0.7, 1.0, 2.0 / 3.0),
        (0.5, 2.0 / 3.0, 2.0 / 3.0),
        (0.3, 3.0 / 4.0, 1.0),
        (0.2, 3.0 / 5.0, 1.0),
        (0.1, 3.0 / 6.0, 1.0),
    ];
    assert_eq!(got.len(), want.len());
    for (g, w) in got.iter().zip(want) {
        assert_eq!(g.0, w.0);
        assert!(
            (g.1 - w.1).abs() < 1e-12 && (g.2 - w.2).abs() < 1e-12,
            "{g:?} vs {w:?}"
        );
    }
    // The last point predicts every photo: recall 1, precision the class's share.
    let last = red.points.last().unwrap();
    assert_eq!(last.recall, 1.0);
    assert!((last.precision - 0.5).abs() < 1e-12);
    // AP = 1/3 * 1 + 1/3 * 1 + 1/3 * 3/4.
    assert!((red.average_precision - (2.0 / 3.0 + 0.25)).abs() < 1e-12);
    assert_eq!(
        r.class("red").unwrap().average_precision,
        Some(red.average_precision)
    );
    // A perfect ranking has AP 1.
    let classes = names(&["red", "green"]);
    let perfect = LightsReport::new(
        &classes,
        vec![
            row("red", &[0.9, 0.1]),
            row("green", &[0.2, 0.8]),
            row("red", &[0.6, 0.4]),
        ],
    )
    .unwrap();
    for c in &perfect.pr_curves {
        assert_eq!(c.average_precision, 1.0, "{}", c.class);
    }
}

#[test]
fn tied_scores_make_one_point() {
    let classes = names(&["red", "green"]);
    let r = LightsReport::new(
        &classes,
        vec![
            row("red", &[0.5, 0.5]),
            row("green", &[0.5, 0.5]),
            row("red", &[0.8, 0.2]),
        ],
    )
    .unwrap();
    let red = &r.pr_curves[0];
    assert_eq!(red.points.len(), 2);
    assert_eq!(red.points[1].threshold, 0.5);
    assert!((red.points[1].precision - 2.0 / 3.0).abs() < 1e-12);
    // A tie in the prediction goes to the first class.
    assert_eq!(r.photos[1].predicted, 0);
}

#[test]
fn classes_the_model_lacks_and_classes_the_data_lacks() {
    // A 3-class model without yellow, with an off class no photo has.
    let classes = names(&["off", "red", "green"]);
    let r = LightsReport::new(
        &classes,
        vec![
            row("red", &[0.1, 0.8, 0.1]),
            row("yellow", &[0.1, 0.8, 0.1]),
            row("green", &[0.6, 0.2, 0.2]),
        ],
    )
    .unwrap();
    assert_eq!(r.classes, names(&["off", "red", "green", "yellow"]));
    let yellow = r.class("yellow").unwrap();
    assert_eq!((yellow.support, yellow.predicted), (1, 0));
    assert_eq!(yellow.recall, Some(0.0));
    assert_eq!(yellow.precision, None);
    assert_eq!(yellow.average_precision, None);
    let off = r.class("off").unwrap();
    assert_eq!(off.recall, None);
    assert_eq!(off.precision, Some(0.0));
    assert_eq!(r.confusion[3], vec![0, 1, 0, 0]);
    assert!((r.accuracy - 1.0 / 3.0).abs() < 1e-12);
    let curves: Vec<&str> = r.pr_curves.iter().map(|c| c.class.as_str()).collect();
    assert_eq!(curves, ["red", "green"]);
    // Without a green class nothing can be read as green.
    let no_green =
        LightsReport::new(&names(&["red", "off"]), vec![row("red", &[0.2, 0.8])]).unwrap();
    assert_eq!((no_green.red_as_green, no_green.red_photos), (0, 1));
}

#[test]
fn bad_probability_rows_are_errors() {
    let classes = names(&["red", "green"]);
    let e = LightsReport::new(&classes, vec![row("red", &[1.0])]).unwrap_err();
    assert!(e.to_string().contains("1 probabilities for 2"), "{e}");
    let e = LightsReport::new(&classes, vec![row("red", &[f32::NAN, 0.5])]).unwrap_err();
    assert!(e.to_string().contains("not finite"), "{e}");
}

// ---------------------------------------------------------------------------
// Splits

#[test]
fn split_rule_on_the_shared_photos() {
    let Some(dir) = common::light_photos() else {
        return;
    };
    let count = |split| {
        let photos = lights::list_photos(&dir, split).unwrap();
        Lamp::ALL.map(|l| photos.iter().filter(|p| p.label == l).count())
    };
    assert_eq!(count(LightSplit::Val), [145, 7, 86]);
    assert_eq!(count(LightSplit::Train), [578, 28, 343]);
    assert_eq!(count(LightSplit::Test), [181, 9, 107]);
    // Val and train partition training.
    let val = lights::list_photos(&dir, LightSplit::Val).unwrap();
    let train = lights::list_photos(&dir, LightSplit::Train).unwrap();
    assert!(val.iter().all(|p| !train.contains(p)));
}

/// A data folder with `per_class` photos per class and split, each made by
/// `draw`.
fn make_data(root: &Path, per_class: usize) {
    for folder in ["training", "test"] {
        for lamp in Lamp::ALL {
            let dir = root.join(folder).join(lamp.name());
            std::fs::create_dir_all(&dir).unwrap();
            for i in 0..per_class {
                light(lamp, i)
                    .save(dir.join(format!("{}_{i}.jpg", lamp.name())))
                    .unwrap();
            }
        }
    }
}

/// A 24 x 56 three-lamp light on a pale sky, `lamp` lit; `variant` moves
/// the body by a pixel or two so photos differ.
fn light(lamp: Lamp, variant: usize) -> image::RgbImage {
    let lit = match lamp {
        Lamp::Red => [235, 45, 40],
        Lamp::Yellow => [245, 190, 40],
        Lamp::Green => [40, 225, 170],
    };
    let lit_third = Lamp::ALL.iter().position(|&l| l == lamp).unwrap() as i32;
    let dx = (variant % 3) as i32 - 1;
    image::RgbImage::from_fn(24, 56, |x, y| {
        let (x, y) = (x as i32 - dx, y as i32);
        if !(3..21).contains(&x) || !(1..55).contains(&y) {
            return image::Rgb([200, 205, 212]);
        }
        for third in 0..3 {
            let (cx, cy) = (12, 10 + 18 * third);
            if (x - cx).pow(2) + (y - cy).pow(2) <= 36 {
                return image::Rgb(if third == lit_third {
                    lit
                } else {
                    [60, 60, 60]
                });
            }
        }
        image::Rgb([35, 35, 38])
    })
}

#[test]
fn split_rule_sorts_by_bytes_and_skips_other_files() {
    let root = scratch("split_rule");
    make_data(&root, 1);
    let red = root.join("training/red");
    for name in [
        "B.jpg", "a.jpg", "A.JPG", "c.png", "_.jpeg", "b.jpg", "9.jpg",
    ] {
        std::fs::copy(red.join("red_0.jpg"), red.join(name)).unwrap();
    }
    std::fs::write(red.join(".DS_Store"), b"not a photo").unwrap();
    std::fs::write(red.join("notes.txt"), b"not a photo").unwrap();
    // Byte order: 9.jpg A.JPG B.jpg _.jpeg a.jpg b.jpg c.png red_0.jpg.
    let file = |p: &lights::LightPhoto| p.path.file_name().unwrap().to_string_lossy().into_owned();
    let val: Vec<String> = lights::list_photos(&root, LightSplit::Val)
        .unwrap()
        .iter()
        .filter(|p| p.label == Lamp::Red)
        .map(file)
        .collect();
    assert_eq!(val, ["9.jpg", "b.jpg"]);
    let train = lights::list_photos(&root, LightSplit::Train).unwrap();
    let train_red: Vec<String> = train
        .iter()
        .filter(|p| p.label == Lamp::Red)
        .map(file)
        .collect();
    assert_eq!(
        train_red,
        ["A.JPG", "B.jpg", "_.jpeg", "a.jpg", "c.png", "red_0.jpg"]
    );
    // One photo per other class: index 0, so val, and train has none of them.
    assert!(train.iter().all(|p| p.label == Lamp::Red));
}

#[test]
fn missing_data_says_where_to_get_it() {
    let root = scratch("missing");
    let e = lights::list_photos(&root, LightSplit::Test).unwrap_err();
    let msg = e.to_string();
    assert!(
        msg.contains("not shipped") && msg.contains("udacity"),
        "{msg}"
    );
    // A split with class folders but no photo.
    make_data(&root, 0);
    let e = lights::list_photos(&root, LightSplit::Test).unwrap_err();
    assert!(e.to_string().contains("holds no photo"), "{e}");
}

// ---------------------------------------------------------------------------
// The colour rule

#[test]
fn color_rule_scores_sum_to_one_and_read_synthetic_lights() {
    let rule = ColorRule::default();
    for lamp in Lamp::ALL {
        for v in 0..3 {
            let img = rgb_of(&light(lamp, v));
            let s = rule.scores(&img);
            assert!((s.iter().sum::<f32>() - 1.0).abs() < 1e-5, "{s:?}");
            let best = (0..3).fold(0, |b, i| if s[i] > s[b] { i } else { b });
            assert_eq!(ColorRule::CLASSES[best], lamp, "{s:?}");
        }
    }
    // No lit pixel: 1/3 each, and the tie reads red (the safe reading).
    let dark = Rgb {
        width: 4,
        height: 6,
        data: vec![20.0; 72],
    };
    assert_eq!(rule.scores(&dark), [1.0 / 3.0; 3]);
}

fn rgb_of(img: &image::RgbImage) -> Rgb {
    Rgb {
        width: img.width() as usize,
        height: img.height() as usize,
        data: img.as_raw().iter().map(|&v| f32::from(v)).collect(),
    }
}

/// Measured with this rule: test 0.9798 (291 of 297), val 0.9874 (235 of 238), train
/// 0.9916 (941 of 949; `streetcross eval-lights --model color-rule --split S`); the floors leave
/// room for decoder rounding only.
const COLOR_RULE_TEST_FLOOR: f64 = 0.97;
const COLOR_RULE_VAL_FLOOR: f64 = 0.975;

#[test]
fn color_rule_on_the_shared_photos() {
    let Some(dir) = common::light_photos() else {
        return;
    };
    let pool = ThreadPool::new(1).unwrap();
    let model = LightModel::ColorRule(ColorRule::default());
    for (split, floor) in [
        (LightSplit::Test, COLOR_RULE_TEST_FLOOR),
        (LightSplit::Val, COLOR_RULE_VAL_FLOOR),
    ] {
        let photos = lights::list_photos(&dir, split).unwrap();
        let r =
            lights::evaluate(&model, &photos, Perturbation::Clean, 1, &pool, &|_, _| {}).unwrap();
        println!(
            "color rule {split}: accuracy {:.4}, red as green {}",
            r.accuracy, r.red_as_green
        );
        assert!(
            r.accuracy >= floor,
            "{split}: accuracy {} below {floor}",
            r.accuracy
        );
        assert_eq!(r.photos.len(), photos.len());
    }
}

// ---------------------------------------------------------------------------
// Perturbations

/// A 6 x 4 image with distinct values everywhere.
fn ramp() -> Rgb {
    let (w, h) = (6, 4);
    let data = (0..w * h * 3).map(|i| (i * 7 % 251) as f32).collect();
    Rgb {
        width: w,
        height: h,
        data,
    }
}

#[test]
fn dark_and_bright_scale_values() {
    let img = ramp();
    let dark = Perturbation::Dark.apply(img.clone(), 0).unwrap();
    let bright = Perturbation::Bright.apply(img.clone(), 0).unwrap();
    for ((&v, &d), &b) in img.data.iter().zip(&dark.data).zip(&bright.data) {
        assert_eq!(d, v * 0.5);
        assert_eq!(b, (v * 1.5).min(255.0));
    }
    assert!(bright.data.contains(&255.0), "some value clipped");
    assert_eq!(
        scale_values(dark, 2.0).data,
        img.data,
        "doubling undoes dark"
    );
}

#[test]
fn rotate_by_zero_is_identity_and_by_ninety_turns_counter_clockwise() {
    let img = ramp();
    assert_eq!(rotate(&img, 0.0), img);
    // A 5 x 5 square with one bright pixel above the centre: a quarter
    // turn counter-clockwise puts it left of the centre.
    let mut sq = Rgb {
        width: 5,
        height: 5,
        data: vec![0.0; 75],
    };
    sq.data[(5 + 2) * 3] = 100.0;
    let turned = rotate(&sq, 90.0);
    let at = |x: usize, y: usize| turned.data[(y * 5 + x) * 3];
    assert!((at(1, 2) - 100.0).abs() < 1e-3, "{}", at(1, 2));
    assert!(at(2, 1).abs() < 1e-3);
    // Rotate10 keeps the size and the centre pixel of a symmetric image.
    let r = Perturbation::Rotate10.apply(img.clone(), 0).unwrap();
    assert_eq!(
        (r.width, r.height, r.data.len()),
        (img.width, img.height, img.data.len())
    );
    assert_ne!(r.data, img.data);
}

#[test]
fn jpeg30_changes_pixels_but_keeps_the_size() {
    let img = rgb_of(&light(Lamp::Green, 0));
    let j = Perturbation::Jpeg30.apply(img.clone(), 0).unwrap();
    assert_eq!((j.width, j.height), (img.width, img.height));
    assert_ne!(j.data, img.data);
    let mean_err: f32 = j
        .data
        .iter()
        .zip(&img.data)
        .map(|(a, b)| (a - b).abs())
        .sum::<f32>()
        / img.data.len() as f32;
    assert!(
        mean_err < 25.0,
        "still the same picture: mean error {mean_err}"
    );
    // Lower quality loses more.
    let fine = jpeg_roundtrip(&img, 95).unwrap();
    let fine_err: f32 = fine
        .data
        .iter()
        .zip(&img.data)
        .map(|(a, b)| (a - b).abs())
        .sum::<f32>()
        / img.data.len() as f32;
    assert!(fine_err < mean_err, "{fine_err} vs {mean_err}");
}

#[test]
fn blur_uses_four_percent_of_the_shorter_side() {
    let img = rgb_of(&light(Lamp::Red, 0)); // 24 x 56: sigma 0.96 px
    let b = Perturbation::Blur.apply(img.clone(), 0).unwrap();
    assert_eq!(b, gaussian_blur(&img, 0.04 * 24.0));
    assert_ne!(b, gaussian_blur(&img, 0.04 * 56.0));
    assert_eq!((b.width, b.height), (img.width, img.height));
    let total = |d: &[f32]| d.iter().map(|&v| f64::from(v)).sum::<f64>();
    // Borders replicated, taps normalised: the mean barely moves, contrast drops.
    assert!((total(&b.data) - total(&img.data)).abs() / total(&img.data) < 0.01);
    let spread = |d: &[f32]| {
        let (lo, hi) = d
            .iter()
            .fold((f32::MAX, f32::MIN), |(l, h), &v| (l.min(v), h.max(v)));
        hi - lo
    };
    let jumps = |r: &Rgb| {
        r.data
            .chunks(3)
            .zip(r.data.chunks(3).skip(1))
            .map(|(a, b)| (a[0] - b[0]).abs())
            .sum::<f32>()
    };
    assert!(spread(&b.data) <= spread(&img.data) + 1e-3);
    assert!(jumps(&b) < jumps(&img));
}

#[test]
fn offcentre_shifts_ten_percent_by_photo_index() {
    let (w, h) = (20, 10);
    let mut img = Rgb {
        width: w,
        height: h,
        data: vec![0.0; w * h * 3],
    };
    img.data[(5 * w + 10) * 3] = 200.0; // marker at (10, 5)
    let find = |r: &Rgb| {
        let i = r.data.chunks(3).position(|p| p[0] > 150.0).unwrap();
        (i % w, i / w)
    };
    // Shift 2 px across and 1 px down or up; the content moves the other way.
    let want = [(8, 4), (12, 4), (8, 6), (12, 6)];
    for (index, want) in want.into_iter().enumerate() {
        let r = Perturbation::Offcentre.apply(img.clone(), index).unwrap();
        assert_eq!(find(&r), want, "index {index}");
        assert_eq!(
            r,
            Perturbation::Offcentre
                .apply(img.clone(), index + 4)
                .unwrap()
        );
    }
    // Outside the photo is the nearest border pixel.
    let ramp = ramp();
    let s = shift(&ramp, 10.0, 0.0);
    for y in 0..ramp.height {
        let last = &ramp.data[(y * 6 + 5) * 3..][..3];
        assert!(s.data[y * 18..(y + 1) * 18].chunks(3).all(|p| p == last));
    }
}

#[test]
fn perturbations_are_deterministic_and_keep_the_size() {
    let img = rgb_of(&light(Lamp::Yellow, 1));
    for p in Perturbation::ALL {
        let a = p.apply(img.clone(), 3).unwrap();
        let b = p.apply(img.clone(), 3).unwrap();
        assert_eq!(a, b, "{p}");
        assert_eq!(
            (a.width, a.height, a.data.len()),
            (24, 56, img.data.len()),
            "{p}"
        );
        assert_eq!(Perturbation::from_name(p.name()), Some(p));
        if p == Perturbation::Clean {
            assert_eq!(a, img);
        } else {
            assert_ne!(a, img, "{p} changes the photo");
        }
    }
    let bad = Rgb {
        width: 2,
        height: 2,
        data: vec![0.0; 5],
    };
    assert!(Perturbation::Blur.apply(bad, 0).is_err());
}

// ---------------------------------------------------------------------------
// AtteNet through the library and the CLI

#[test]
fn attenet_batches_give_the_same_probabilities() {
    let root = scratch("batches");
    make_data(&root, 3);
    let photos = lights::list_photos(&root, LightSplit::Test).unwrap();
    let net = Attenet::load(golden("attenet_deep.safetensors"), Isa::selected().unwrap()).unwrap();
    let pool = ThreadPool::new(2).unwrap();
    let model = LightModel::Attenet(&net);
    let one = lights::evaluate(&model, &photos, Perturbation::Clean, 1, &pool, &|_, _| {}).unwrap();
    // 9 photos in batches of 4: the last batch is padded.
    let four =
        lights::evaluate(&model, &photos, Perturbation::Clean, 4, &pool, &|_, _| {}).unwrap();
    assert_eq!(one.photos.len(), 9);
    for (a, b) in one.photos.iter().zip(&four.photos) {
        assert_eq!(a.photo, b.photo);
        for (x, y) in a.probs.iter().zip(&b.probs) {
            assert!((x - y).abs() < 1e-4, "{} {x} vs {y}", a.photo.display());
        }
        assert!((a.probs.iter().sum::<f32>() - 1.0).abs() < 1e-4);
    }
    assert_eq!(one.model_classes, ["red", "green", "yellow"]);
}

fn json_lines(out: &std::process::Output) -> Vec<Value> {
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}")))
        .collect()
}

fn assert_png(path: &Path) -> (u32, u32) {
    let bytes = std::fs::read(path).expect("the picture was written");
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
    let img = image::load_from_memory(&bytes).unwrap().to_rgb8();
    // Not a blank page.
    assert!(img.pixels().filter(|p| p.0 != [255, 255, 255]).count() > 1000);
    img.dimensions()
}

#[test]
fn cli_attenet_json_and_pictures() {
    let root = scratch("cli_attenet");
    make_data(&root, 2);
    let (pr, cm) = (root.join("out/pr.png"), root.join("out/confusion.png"));
    let o = streetcross(&[
        "eval-lights",
        "--weights",
        golden("attenet_deep.safetensors").to_str().unwrap(),
        "--data",
        root.to_str().unwrap(),
        "--json",
        "--batch",
        "4",
        "--threads",
        "1",
        "--pr-curves",
        pr.to_str().unwrap(),
        "--confusion",
        cm.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(
        text(&o).contains("UNTRAINED"),
        "random golden weights are flagged: {}",
        text(&o)
    );
    let docs = json_lines(&o);
    assert_eq!(docs.len(), 1);
    let d = &docs[0];
    assert_eq!(d["model"], "attenet");
    assert_eq!(d["untrained"], true);
    assert_eq!(d["split"], "test");
    assert_eq!(d["perturbation"], "clean");
    assert_eq!(d["photos"], 6);
    assert_eq!(
        d["model_classes"],
        serde_json::json!(["red", "green", "yellow"])
    );
    let counts: u64 = d["confusion"]["counts"]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|r| r.as_array().unwrap().iter().map(|v| v.as_u64().unwrap()))
        .sum();
    assert_eq!(counts, 6);
    assert_eq!(d["red_as_green"]["red_photos"], 2);
    assert!(d["accuracy"].as_f64().unwrap() >= 0.0);
    assert_eq!(d["predictions"].as_array().unwrap().len(), 6);
    assert_eq!(d["pr_curves"].as_array().unwrap().len(), 3);
    assert_eq!(d["per_class"].as_array().unwrap().len(), 3);
    assert_png(&pr);
    assert_eq!(assert_png(&cm).0, 720);
}

#[test]
fn cli_color_rule_table_and_robustness_rows() {
    let root = scratch("cli_rule");
    make_data(&root, 2);
    let data = root.to_str().unwrap();
    let o = streetcross(&[
        "eval-lights",
        "--model",
        "color-rule",
        "--data",
        data,
        "--split",
        "val",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    // Val holds index 0 of each class folder: 3 photos, all right.
    assert!(
        out.contains("accuracy           1.0000  (3 of 3 photos)"),
        "{out}"
    );
    assert!(
        out.contains("red read as green  0 of 1 red photos (0.00 %)"),
        "{out}"
    );
    assert!(
        out.contains("confusion (rows: true class, columns: predicted)"),
        "{out}"
    );

    let o = streetcross(&[
        "eval-lights",
        "--model",
        "color-rule",
        "--data",
        data,
        "--perturb",
        "all",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    let rows: Vec<&str> = out
        .lines()
        .filter(|l| {
            Perturbation::ALL
                .iter()
                .any(|p| l.starts_with(&format!("{:<10}", p.name())))
        })
        .collect();
    assert_eq!(rows.len(), 7, "{out}");
    assert!(rows[0].starts_with("clean"));

    let o = streetcross(&[
        "eval-lights",
        "--model",
        "color-rule",
        "--data",
        data,
        "--perturb",
        "all",
        "--json",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let names: Vec<String> = json_lines(&o)
        .iter()
        .map(|d| d["perturbation"].as_str().unwrap().to_string())
        .collect();
    assert_eq!(
        names,
        [
            "clean",
            "blur",
            "dark",
            "bright",
            "jpeg30",
            "rotate10",
            "offcentre"
        ]
    );
}

#[test]
fn cli_arcp_with_an_image_stream_is_evaluated() {
    let root = scratch("cli_arcp");
    make_data(&root, 1);
    let o = streetcross(&[
        "eval-lights",
        "--weights",
        golden("arcp_image_only.safetensors").to_str().unwrap(),
        "--data",
        root.to_str().unwrap(),
        "--json",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(json_lines(&o)[0]["photos"], 3);
}

#[test]
fn cli_errors_are_clear() {
    let root = scratch("cli_errors");
    make_data(&root, 1);
    let data = root.to_str().unwrap();
    let run = |extra: &[&str]| {
        let mut args = vec!["eval-lights", "--data", data];
        args.extend_from_slice(extra);
        streetcross(&args)
    };
    let cases: [(&[&str], i32, &str); 7] = [
        (
            &["--weights", "tests/golden/ia_tcnn_xy.safetensors"],
            2,
            "is an IA-TCNN model",
        ),
        (
            &["--weights", "tests/golden/arcp_motion_only.safetensors"],
            2,
            "without an image stream",
        ),
        (
            &["--model", "color-rule", "--perturb", "fog"],
            2,
            "expected clean, blur",
        ),
        (
            &["--model", "color-rule", "--split", "dev"],
            2,
            "expected test, val or train",
        ),
        (
            &["--model", "color-rule", "--weights", "x.safetensors"],
            2,
            "no weights",
        ),
        (
            &["--model", "color-rule", "--confusion", "c.jpg"],
            2,
            "name a .png file",
        ),
        (&["--model", "svm"], 2, "expected attenet or color-rule"),
    ];
    for (args, code, needle) in cases {
        let o = run(args);
        assert_eq!(o.status.code(), Some(code), "{args:?}: {}", text(&o));
        assert!(text(&o).contains(needle), "{args:?}: {}", text(&o));
    }
    let missing = scratch("cli_errors_none");
    let o = streetcross(&[
        "eval-lights",
        "--model",
        "color-rule",
        "--data",
        missing.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(text(&o).contains("not shipped"), "{}", text(&o));
    let o = streetcross(&[
        "eval-lights",
        "--weights",
        "no/such.safetensors",
        "--data",
        data,
    ]);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    let o = streetcross(&["help", "eval-lights"]);
    assert!(
        o.status.success() && text(&o).contains("--perturb"),
        "{}",
        text(&o)
    );
}
