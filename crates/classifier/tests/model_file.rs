//! Model files: round trip, and bad files rejected with an error that names the place.

mod common;

use contactd_classifier::train::train;
use contactd_classifier::{Model, ModelError, classify_run};
use std::sync::OnceLock;

fn model() -> &'static Model {
    static M: OnceLock<Model> = OnceLock::new();
    M.get_or_init(|| {
        let runs: Vec<_> = common::bundled("shore30")
            .iter()
            .take(2)
            .map(|r| common::thin(r, 5))
            .collect();
        train(&common::fixed(2), &runs, None).unwrap().0
    })
}

#[test]
fn save_load_round_trip_is_exact() {
    let m = model();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("model.json");
    m.save(&path).unwrap();
    let back = Model::load(&path).unwrap();
    assert!(
        back.to_json() == m.to_json(),
        "the model changed in a save/load round trip"
    );
    assert_eq!(back.phases(), m.phases());
    let run = common::thin(&common::bundled("shore30")[2], 10);
    assert_eq!(classify_run(&back, &run), classify_run(m, &run));
    assert!(!dir.path().join("model.json.tmp").exists());
}

fn edit(f: impl FnOnce(&mut serde_json::Value)) -> String {
    let mut v: serde_json::Value = serde_json::from_str(&model().to_json()).unwrap();
    f(&mut v);
    v.to_string()
}

fn err(text: &str) -> String {
    match Model::from_json(text) {
        Ok(_) => panic!("accepted a bad model"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn bad_files_are_rejected_with_the_place() {
    let cases: Vec<(String, &str)> = vec![
        (
            edit(|v| v["format"] = "contactd-gmm".into()),
            "field `format`",
        ),
        (edit(|v| v["version"] = 3.into()), "field `version`: 3"),
        (
            edit(|v| v["confidence"]["raw_temperature"] = 0.0.into()),
            "field `confidence.raw_temperature`",
        ),
        (
            edit(|v| v["filter"]["leak"] = 0.9.into()),
            "field `filter.leak`: 0.9",
        ),
        (
            edit(|v| v["filter"]["tempering"] = 0.0.into()),
            "field `filter.tempering`",
        ),
        (
            edit(|v| v["filter"]["stay"][1] = 1.5.into()),
            "field `filter.stay[1]`",
        ),
        (
            edit(|v| v["scaling"]["std"][2] = (-1.0).into()),
            "field `scaling.std[2]`",
        ),
        (
            edit(|v| v["priors"]["values"][0] = 0.9.into()),
            "field `priors.values`",
        ),
        (
            edit(|v| {
                v["mixtures"].as_array_mut().unwrap().pop();
            }),
            "field `mixtures`: has 4 entries, expected 5",
        ),
        (
            edit(|v| v["phases"][1] = v["phases"][0].clone()),
            "field `phases[1]`",
        ),
        (edit(|v| v["dim"] = 7.into()), "field `dim`"),
        (
            edit(|v| v["scaling"]["features"] = "axis-invariant".into()),
            "field `scaling.features`: is axis-invariant, but config.features is wrench",
        ),
        (
            edit(|v| v["config"]["features"] = "polar".into()),
            "unknown variant `polar`",
        ),
        (edit(|v| v["extra"] = 1.into()), "unknown field `extra`"),
        (
            edit(|v| v["mixtures"][1]["weights"][0] = (-0.5).into()),
            "field `mixtures[1]` (phase \"contact\")",
        ),
        (model().to_json()[..200].to_string(), "line "),
        ("[]".to_string(), "line 1"),
    ];
    for (text, want) in cases {
        let msg = err(&text);
        assert!(msg.contains(want), "wanted {want:?} in {msg:?}");
    }
}

#[test]
fn files_from_before_the_feature_map_load_as_wrench_models() {
    let m = model();
    let old = edit(|v| {
        v["scaling"].as_object_mut().unwrap().remove("features");
        v["config"].as_object_mut().unwrap().remove("features");
    });
    let v: serde_json::Value = serde_json::from_str(&old).unwrap();
    assert!(v["scaling"].get("features").is_none() && v["config"].get("features").is_none());
    let back = Model::from_json(&old).unwrap();
    assert_eq!(back.to_json(), m.to_json());
}

#[test]
fn load_names_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.json");
    std::fs::write(&path, "{\"format\": 3}").unwrap();
    let e = Model::load(&path).unwrap_err();
    assert!(matches!(e, ModelError::InFile { .. }));
    assert!(e.to_string().contains("bad.json"), "{e}");
    let missing = Model::load(&dir.path().join("none.json")).unwrap_err();
    assert!(missing.to_string().contains("cannot read"), "{missing}");
}

#[test]
fn version_1_files_load_without_calibration_or_novelty() {
    // What a version-1 file looks like: no confidence block, and an old-style training report
    // this build cannot parse (it is dropped, the model is kept).
    let old = edit(|v| {
        v["version"] = 1.into();
        v.as_object_mut().unwrap().remove("confidence");
        v["provenance"]["report"] = serde_json::json!({"config": {"tare_s": 0.0}});
    });
    let m = Model::from_json(&old).unwrap();
    assert_eq!(m.confidence().raw_temperature, 1.0);
    assert!(m.confidence().novelty_threshold.is_none());
    assert!(m.provenance().report.is_none());
    let run = common::thin(&common::bundled("shore30")[2], 10);
    assert!(classify_run(&m, &run).iter().all(|o| !o.unknown));
}
