//! The fleet key space and its JSON payloads, pure (no Zenoh types): what `docs/zenoh.md`
//! specifies, in one place, so the bridge and the tests agree on every byte.
//!
//! ```text
//! contactd/<robot>            liveliness token: the robot's daemon is up
//! contactd/<robot>/state      put per sample (and queryable: the latest one)
//! contactd/<robot>/wrench     put per sample
//! contactd/<robot>/health     put once a second (and queryable: the latest one)
//! contactd/<robot>/model      queryable: the loaded model's card (JSON)
//! contactd/<robot>/config     queryable: the daemon's validated config (TOML text)
//! ```

use std::io::Write as _;

use crate::sample::ClassifiedSample;

/// The first chunk of every fleet key.
pub const ROOT: &str = "contactd";

/// The keys of one robot.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RobotKeys {
    /// `contactd/<robot>` (liveliness).
    pub alive: String,
    /// `contactd/<robot>/state`.
    pub state: String,
    /// `contactd/<robot>/wrench`.
    pub wrench: String,
    /// `contactd/<robot>/health`.
    pub health: String,
    /// `contactd/<robot>/model`.
    pub model: String,
    /// `contactd/<robot>/config`.
    pub config: String,
}

impl RobotKeys {
    /// The keys of `robot` (a chunk already validated by `[zenoh] robot`).
    pub fn new(robot: &str) -> RobotKeys {
        let k = |s: &str| format!("{ROOT}/{robot}/{s}");
        RobotKeys {
            alive: format!("{ROOT}/{robot}"),
            state: k("state"),
            wrench: k("wrench"),
            health: k("health"),
            model: k("model"),
            config: k("config"),
        }
    }
}

fn num(out: &mut Vec<u8>, v: f64) {
    if v.is_finite() {
        let _ = write!(out, "{v}");
    } else {
        out.extend_from_slice(b"null");
    }
}

/// `contactd/<robot>/wrench` as JSON, into a reused buffer (no allocation once it has grown):
/// `{"seq":…,"fri_seq":…,"fri_timestamp":…,"recv_realtime_ns":…,"flags":…,"wrench":[fx,fy,fz,tx,ty,tz]}`
/// (N, N m; a non-finite component is `null`).
pub fn write_wrench_json(c: &ClassifiedSample, out: &mut Vec<u8>) {
    out.clear();
    let s = &c.sample;
    let _ = write!(
        out,
        "{{\"seq\":{},\"fri_seq\":{},\"fri_timestamp\":",
        c.seq, s.fri_seq
    );
    num(out, f64::from(s.fri_timestamp));
    let _ = write!(
        out,
        ",\"recv_realtime_ns\":{},\"flags\":{},\"wrench\":[",
        s.recv_realtime_ns,
        c.flags | s.flags
    );
    for (i, w) in s.wrench.iter().enumerate() {
        if i > 0 {
            out.push(b',');
        }
        num(out, f64::from(*w));
    }
    out.extend_from_slice(b"]}");
}

/// The model card answered on `contactd/<robot>/model`: what a fleet operator needs to know
/// about the loaded model without its mixtures. Built from the model file's own JSON: `format`,
/// `version`, `phases`, `sample_rate_hz`, `dim`, `features` (the scaling's feature set),
/// `config` (mixture configuration), `components` (per phase), `confidence`, `train_files`,
/// `val_files`, `created_by`. `{"loaded":false}` without a model.
pub fn model_card(model_json: Option<&str>) -> serde_json::Value {
    use serde_json::{Value, json};
    let Some(v) = model_json.and_then(|t| serde_json::from_str::<Value>(t).ok()) else {
        return json!({ "loaded": false });
    };
    let components: Vec<Value> = v["mixtures"]
        .as_array()
        .map(|m| {
            m.iter()
                .map(|g| json!(g["weights"].as_array().map_or(0, Vec::len)))
                .collect()
        })
        .unwrap_or_default();
    let p = &v["provenance"];
    json!({
        "loaded": true,
        "format": v["format"],
        "version": v["version"],
        "phases": v["phases"],
        "sample_rate_hz": v["sample_rate_hz"],
        "dim": v["dim"],
        "features": v["scaling"]["features"],
        "config": v["config"],
        "components": components,
        "confidence": v["confidence"],
        "created_by": p["created_by"],
        "train_files": p["train_files"],
        "val_files": p["val_files"],
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_follow_the_documented_space() {
        let k = RobotKeys::new("lab-arm-2");
        assert_eq!(k.alive, "contactd/lab-arm-2");
        assert_eq!(k.state, "contactd/lab-arm-2/state");
        assert_eq!(k.health, "contactd/lab-arm-2/health");
        assert_eq!(k.config, "contactd/lab-arm-2/config");
    }

    #[test]
    fn wrench_json_parses_and_keeps_every_value() {
        let mut c = crate::tap::tests_support::sample(7);
        c.sample.wrench = [1.5, -2.0, f32::NAN, 0.25, 0.0, -0.125];
        c.sample.fri_seq = 65535;
        let mut out = Vec::new();
        write_wrench_json(&c, &mut out);
        let v: serde_json::Value = serde_json::from_slice(&out).unwrap();
        assert_eq!(v["seq"], 7);
        assert_eq!(v["fri_seq"], 65535);
        assert_eq!(v["wrench"][0], 1.5);
        assert!(v["wrench"][2].is_null());
        assert_eq!(v["wrench"][5], -0.125);
    }

    #[test]
    fn the_bundled_model_gives_a_card_with_components_per_phase() {
        let text = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../config/models/shore30.json"
        ))
        .unwrap();
        let card = model_card(Some(&text));
        assert_eq!(card["loaded"], true);
        let n = card["phases"].as_array().unwrap().len();
        assert_eq!(card["components"].as_array().unwrap().len(), n);
        assert!(card.get("mixtures").is_none());
        assert_eq!(model_card(None)["loaded"], false);
    }
}
