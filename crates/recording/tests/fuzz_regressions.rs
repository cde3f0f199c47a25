//! Inputs that crashed the `mcap_read` fuzz target (mode 1: a real recording cut and damaged),
//! replayed through the same construction as `fuzz/fuzz_targets/mcap_read.rs`. Before the fixes
//! each one made `read_mcap_bytes` try to allocate ~7e18 bytes and abort the process.

use std::path::Path;

use contactd_recording::mcap::read_mcap_bytes;

#[path = "support/mcap_fuzz_reference.rs"]
mod mcap_fuzz_reference;
use mcap_fuzz_reference::{cut_and_damage, reference_bytes, reference_run};

fn hex(s: &str) -> Vec<u8> {
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
        .collect()
}

#[test]
fn recorded_fuzz_crashes_read_as_damaged_files() {
    let dir = tempfile::tempdir().unwrap();
    let reference = reference_bytes(&reference_run(), &dir.path().join("reference.mcap"));
    for (name, input) in [
        // fuzz/artifacts/mcap_read/crash-53e8e8c0… (damaged uncompressed size of chunk 1)
        ("crash-53e8e8c0", "010000fec99a3b003009000000"),
        // crash-03b14af3… (several damages; the chunk's size passed a top-level pre-scan)
        (
            "crash-03b14af3",
            "01001e1e1e1e1e1e1e1e1e1e1e1e1e1e1e1e1e1e1e1e2c2c2c2c2c2c2c2c2c2c2c2c2c2c2c2c\
             2c2c2c2c2c2c2c2c2c2c2c2c2c2c2c2c2c2c2c2c2c2c2c2c2c2c2c2c2c2c2c2c2c2c2c2c2c2c\
             2c2c2c2c2c2c2c2c2c2c2c2c2c2c2c2c2c2c2c2c2c2c2c1e1e2c1e1e1e1e1e1e1e1e1e1e1e1e\
             1e1e1e1e8b0000",
        ),
    ] {
        let input = hex(&input.replace(char::is_whitespace, ""));
        assert_eq!(input[0] % 4, 1, "{name}: a mode-1 input");
        let (file, _, _) = cut_and_damage(&reference, &input[1..]).unwrap();
        // Reaching the match at all is the regression check; either outcome is a clean report.
        match read_mcap_bytes(&file, Path::new("damaged.mcap")) {
            Ok((_, report)) => assert!(report.truncated, "{name}: {report:?}"),
            Err(e) => assert!(e.to_string().contains("damaged.mcap"), "{name}: {e}"),
        }
    }
}
