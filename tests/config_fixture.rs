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

/// The rows of `docs/contract.md`'s config table of `network`: each row's
/// field names and its default column.
fn documented_fields(contract: &str, network: &str) -> Vec<(Vec<String>, String)> {
    let section = &contract[contract.find("### Config").expect("a Config section")..];
    let start = section
        .find(&format!("**{network}**"))
        .unwrap_or_else(|| panic!("no {network} table"));
    let mut rows = Vec::new();
    for line in section[start..].lines().skip(1) {
        if line.starts_with("**") || line.starts_with("###") {
            break;
        }
        let cells: Vec<&str> = line.split('|').map(str::trim).collect();
        // "| names | values | default |", header and rule rows excluded.
        if cells.len() < 5 || !cells[1].starts_with('`') {
            continue;
        }
        let names = cells[1]
            .split('`')
            .skip(1)
            .step_by(2)
            .map(String::from)
            .collect();
        rows.push((names, cells[3].trim_end_matches(" (crate)").to_string()));
    }
    rows
}

/// The smallest valid config of each network: defaults everywhere.
fn minimal(network: &str) -> Value {
    let tcnn = serde_json::json!({"format_version": 1, "network": "ia_tcnn", "profile": "xy",
                                  "n_max": 1, "t_obs": 1, "t_pred": 1});
    let attenet = serde_json::json!({"format_version": 1, "network": "attenet"});
    match network {
        "ia_tcnn" => tcnn,
        "attenet" => attenet,
        "arcp" | "ncp" => serde_json::json!({"format_version": 1, "network": network,
                                              "tcnn": tcnn, "attenet": attenet}),
        "forest" => serde_json::json!({"format_version": 1, "network": "forest",
                                        "features": {"version": 1}, "trees": 1}),
        _ => unreachable!("the five networks"),
    }
}

#[test]
fn the_contract_documents_every_field_and_default() {
    let contract =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/docs/contract.md"))
            .expect("docs/contract.md");
    for kind in streetcross::nets::config::NetworkKind::ALL {
        let network = kind.name();
        let rows = documented_fields(&contract, network);
        let mut documented: Vec<String> = rows.iter().flat_map(|(n, _)| n.clone()).collect();
        let Value::Object(config) = minimal(network) else {
            unreachable!("an object")
        };
        let mut problems = Problems::new();
        let read = NetworkConfig::from_json(&config, &mut problems).expect("a minimal config");
        let written = read.to_json();
        let mut keys: Vec<String> = ["format_version", "network"]
            .into_iter()
            .map(String::from)
            .chain(
                match &read {
                    NetworkConfig::IaTcnn(_) => {
                        streetcross::nets::config::IaTcnnConfig::FIELD_KEYS.to_vec()
                    }
                    NetworkConfig::Attenet(_) => {
                        streetcross::nets::config::AttenetConfig::FIELD_KEYS.to_vec()
                    }
                    NetworkConfig::Arcp(_) => {
                        streetcross::nets::config::ArcpConfig::FIELD_KEYS.to_vec()
                    }
                    NetworkConfig::Ncp(_) => {
                        streetcross::nets::config::NcpConfig::FIELD_KEYS.to_vec()
                    }
                    NetworkConfig::Forest(_) => {
                        streetcross::nets::config::ForestConfig::FIELD_KEYS.to_vec()
                    }
                }
                .into_iter()
                .map(String::from),
            )
            .collect();
        documented.sort();
        keys.sort();
        assert_eq!(documented, keys, "docs/contract.md's {network} table");
        // A one-field row whose default is a JSON value states the default
        // the engine fills in (f32 fields compared as f32).
        for (names, default) in &rows {
            let ([name], Ok(want)) = (names.as_slice(), serde_json::from_str::<Value>(default))
            else {
                continue;
            };
            let Some(got) = written.get(name) else {
                continue; // an extension at its default is not written
            };
            let same = match (got.as_f64(), want.as_f64()) {
                (Some(g), Some(w)) => g as f32 == w as f32,
                _ => *got == want,
            };
            assert!(same, "{network}.{name}: documented {want}, engine {got}");
        }
    }
}
