//! Regression (found by the `mcap_read` fuzz target): a chunk header whose uncompressed size was
//! damaged made the reader try to allocate ~7e18 bytes and abort the process. It must instead
//! report the file as damaged and keep what came before.

use std::path::Path;

use contactd_recording::mcap::{read_mcap_bytes, write_mcap};
use contactd_recording::{Run, RunMeta};

#[test]
fn chunk_claiming_a_huge_uncompressed_size_is_reported_not_allocated() {
    let n = 500;
    let run = Run {
        meta: RunMeta {
            name: "damaged".into(),
            rate_hz: Some(100.0),
            source: "test".into(),
            ..RunMeta::default()
        },
        t: (0..n).map(|i| i as f64 * 0.01).collect(),
        wrench: (0..n)
            .map(|i| [i as f64, 0.0, 1.0, 0.0, 0.0, 0.0])
            .collect(),
        ..Run::default()
    };
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    write_mcap(&run, &path).unwrap();
    let mut bytes = std::fs::read(&path).unwrap();

    // Walk the top-level records to the first chunk (opcode 0x06) and damage its
    // uncompressed size (the third u64 of its content).
    let mut pos = 8;
    loop {
        let len = u64::from_le_bytes(bytes[pos + 1..pos + 9].try_into().unwrap()) as usize;
        if bytes[pos] == 0x06 {
            break;
        }
        pos += 9 + len;
        assert!(pos + 9 <= bytes.len(), "no chunk in the file");
    }
    let field = pos + 9 + 16;
    bytes[field..field + 8].copy_from_slice(&(7u64 << 60).to_le_bytes());

    // The only chunk held every message, so nothing usable is left: a clear error, no abort.
    match read_mcap_bytes(&bytes, Path::new("damaged.mcap")) {
        Ok((_, report)) => {
            assert!(report.truncated, "{report:?}");
            let why = report.stop_reason.unwrap_or_default();
            assert!(why.contains("damaged chunk"), "{why}");
        }
        Err(e) => assert!(e.to_string().contains("damaged.mcap"), "{e}"),
    }
}
