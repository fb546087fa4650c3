//! The bad configs of `tests/data/bad_configs.json`, shared with the
//! PyTorch reference's `tools/tests/test_config.py`: the engine refuses
//! each with exactly the listed errors, every one at once, in order.
//! `STREETCROSS_BLESS_CONFIGS=1` rewrites the `errors` lists from the engine
//! (review the diff: these are the messages users see).

use serde_json::Value;
use streetcross::error::Problems;
use streetcross::nets::config::NetworkConfig;

const FIXTURE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/bad_configs.json");

/// The engine's problems with `config`; empty if it reads.
fn engine_errors(config: &Value) -> Vec<String> {
    let Value::Object(config) = config else {
        return vec!["not an object".into()];
    };
    let mut problems = Problems::new();
    let read = NetworkConfig::from_json(config, &mut problems);
    match problems.into_result("config") {
        Ok(()) => {
            assert!(read.is_some(), "no problem, yet no config");
            Vec::new()
        }
        Err(e) => {
            assert!(read.is_none(), "problems, yet a config");
            e.problems().to_vec()
        }
    }
}

#[test]
fn every_bad_config_fails_with_its_errors() {
    let text = std::fs::read_to_string(FIXTURE).expect("the fixture is committed");
    let mut fixture: Value = serde_json::from_str(&text).expect("the fixture is JSON");
    let bless = std::env::var_os("STREETCROSS_BLESS_CONFIGS").is_some();
    let cases = fixture["cases"].as_array_mut().expect("a list of cases");
    assert!(cases.len() >= 20, "the fixture lost its cases");
    let mut wrong = Vec::new();
    for case in cases.iter_mut() {
        let name = case["name"]
            .as_str()
            .expect("every case is named")
            .to_string();
        let got = engine_errors(&case["config"]);
        assert!(!got.is_empty(), "{name}: the engine reads this config");
        if bless {
            case["errors"] = got.iter().map(|e| Value::from(e.as_str())).collect();
            continue;
        }
        let want: Vec<&str> = case["errors"]
            .as_array()
            .expect("errors is a list")
            .iter()
            .map(|e| e.as_str().expect("errors are text"))
            .collect();
        if got != want {
            wrong.push(format!("{name}:\n  got  {got:?}\n  want {want:?}"));
        }
        // Every field the case is about is named by some error.
        for field in case["fields"].as_array().expect("fields is a list") {
            let field = field.as_str().expect("fields are names");
            assert!(
                got.iter().any(|e| e.contains(field)),
                "{name}: no error names {field}: {got:?}"
            );
        }
    }
    if bless {
        let text = serde_json::to_string_pretty(&fixture).expect("JSON") + "\n";
        std::fs::write(FIXTURE, text).expect("the fixture is writable");
    }
    assert!(wrong.is_empty(), "{}", wrong.join("\n"));
}
