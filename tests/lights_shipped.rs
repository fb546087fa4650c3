//! The shipped traffic-light model (`weights/attenet/lights.safetensors`):
//! what it is, and that the engine classifies every test photo as the
//! trainer did (`tests/golden/attenet_lights_test_predictions.json`, written
//! by `tools/train_attenet.py --evaluate W --test --predictions P`). The
//! photos are not shipped: the photo tests look for `../shared/data` beside
//! the repository and print a message and pass when it is absent.

use std::path::{Path, PathBuf};

mod common;

use serde_json::Value;
use streetcross::Isa;
use streetcross::eval::lights::{self, LightModel, LightSplit, Perturbation};
use streetcross::io::image::Fit;
use streetcross::kernels::ThreadPool;
use streetcross::nets::attenet::Attenet;

const SHIPPED: &str = "weights/attenet/lights.safetensors";
const TRAINER_PREDICTIONS: &str = "tests/golden/attenet_lights_test_predictions.json";

fn root(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(rel)
}

/// (photo path relative to the data folder, trainer's class, trainer's probabilities).
fn trainer_predictions() -> Vec<(String, String, Vec<f32>)> {
    let text = std::fs::read_to_string(root(TRAINER_PREDICTIONS)).expect("trainer predictions");
    let rows: Vec<Value> = serde_json::from_str(&text).expect("a JSON list");
    rows.iter()
        .map(|r| {
            let probs = r["probs"].as_array().expect("probs");
            (
                r["photo"].as_str().expect("photo").to_owned(),
                r["class"].as_str().expect("class").to_owned(),
                probs.iter().map(|p| p.as_f64().unwrap() as f32).collect(),
            )
        })
        .collect()
}

#[test]
fn shipped_light_model_is_a_trained_three_class_pad_model() {
    let net = Attenet::load(root(SHIPPED), Isa::detect()).expect("shipped light model");
    let c = net.config();
    assert_eq!(c.classes, ["red", "green", "yellow"]);
    assert_eq!(c.fit, Fit::Pad);
    assert_eq!(c.size, 64);
    assert!(c.trained_on.contains("udacity_mit"), "{}", c.trained_on);
    let size = std::fs::metadata(root(SHIPPED)).unwrap().len();
    assert!(size < 2 << 20, "the f16 file is {size} bytes");
}

#[test]
fn engine_class_equals_trainer_class_on_every_test_photo() {
    let Some(data) = common::light_photos() else {
        return;
    };
    let want: std::collections::HashMap<PathBuf, (String, Vec<f32>)> = trainer_predictions()
        .into_iter()
        .map(|(photo, class, probs)| (data.join(photo), (class, probs)))
        .collect();
    let photos = lights::list_photos(&data, LightSplit::Test).unwrap();
    assert_eq!(photos.len(), want.len(), "one trainer row per test photo");
    let net = Attenet::load(root(SHIPPED), Isa::detect()).unwrap();
    let pool = ThreadPool::new(1).unwrap();
    let model = LightModel::Attenet(&net);
    for batch in [1, 32] {
        let report = lights::evaluate(
            &model,
            &photos,
            Perturbation::Clean,
            batch,
            &pool,
            &|_, _| {},
        )
        .unwrap();
        let mut worst = 0f32;
        for got in &report.photos {
            let (class, probs) = &want[&got.photo];
            assert_eq!(
                report.model_classes[got.predicted],
                *class,
                "{}: engine {:?} against trainer {probs:?}",
                got.photo.display(),
                got.probs
            );
            for (g, w) in got.probs.iter().zip(probs) {
                worst = worst.max((g - w).abs());
            }
        }
        // PIL and the image crate decode JPEG with different IDCTs (pixels
        // differ by a level or two): 0.03 at most measured; the classes must
        // be the same.
        assert!(
            worst < 0.05,
            "batch {batch}: probabilities differ by {worst}"
        );
        println!("batch {batch}: largest probability difference {worst:.2e}");
    }
}

#[test]
fn shipped_light_model_test_figures() {
    let Some(data) = common::light_photos() else {
        return;
    };
    let photos = lights::list_photos(&data, LightSplit::Test).unwrap();
    let net = Attenet::load(root(SHIPPED), Isa::detect()).unwrap();
    let pool = ThreadPool::new(2).unwrap();
    let report = lights::evaluate(
        &LightModel::Attenet(&net),
        &photos,
        Perturbation::Clean,
        32,
        &pool,
        &|_, _| {},
    )
    .unwrap();
    // The figures README quotes (295 of 297; two green arrows read as red, no red as green).
    assert_eq!(report.photos.len(), 297);
    assert!(
        (report.accuracy - 295.0 / 297.0).abs() < 1e-9,
        "{}",
        report.accuracy
    );
    assert_eq!(report.red_as_green, 0);
}
