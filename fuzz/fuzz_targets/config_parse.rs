//! The daemon's TOML config (`Config::from_toml_str`) on any text: never panics; every error
//! names a place (file:line:column inside the text, or a dotted key); every accepted config
//! writes itself back as TOML (`to_toml`, what a recording attaches) that validates to the same
//! config.
#![no_main]

use contactd_daemon::config::{Config, ConfigError};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    match Config::from_toml_str(&text, "fuzz.toml") {
        Ok(cfg) => {
            let again = Config::from_toml_str(&cfg.to_toml(), "effective.toml")
                .expect("the effective config validates");
            assert_eq!(again, cfg, "the effective config round-trips");
            let fri = cfg.fri();
            assert!((1..=100).contains(&fri.watchdog_cycles));
            assert!((1..=16).contains(&fri.truth_phase_slot));
            assert!(fri.dscp <= 63 && fri.priority <= 6);
            assert!((64..=1_048_576).contains(&cfg.rt().ring_capacity));
        }
        Err(ConfigError::Parse {
            path, line, column, ..
        }) => {
            assert_eq!(path, "fuzz.toml");
            let lines = text.split('\n').count();
            assert!(line >= 1 && line <= lines, "line {line} of {lines}");
            assert!(column >= 1);
        }
        Err(ConfigError::Invalid { key, expected, .. }) => {
            assert!(!key.is_empty() && !expected.is_empty());
        }
        Err(e) => assert!(!e.to_string().is_empty()),
    }
});
