//! Inputs that crashed the `mcap_read` fuzz target (mode 1: a real recording cut and damaged),
//! replayed through the same construction as `fuzz/fuzz_targets/mcap_read.rs`. Before the fixes
//! each one made `read_mcap_bytes` try to allocate ~7e18 bytes and abort the process.

use std::path::Path;

use contactd_recording::mcap::{WriterOptions, read_mcap_bytes, write_mcap_with};
use contactd_recording::{Run, RunMeta};

/// The fuzz target's reference file: a 300-sample labelled run with pose and joints, small
/// chunks.
fn reference() -> Vec<u8> {
    let n = 300;
    let run = Run {
        meta: RunMeta {
            name: "fuzz".into(),
            source: "fuzz".into(),
            rate_hz: Some(100.0),
            phase_names: ["approach", "contact", "sliding"]
                .map(String::from)
                .to_vec(),
            ..RunMeta::default()
        },
        t: (0..n).map(|i| f64::from(i) * 0.01).collect(),
        wrench: (0..n)
            .map(|i| {
                let x = f64::from(i);
                [x.sin(), x.cos(), -x * 0.1, 0.01 * x, -0.02, 0.003]
            })
            .collect(),
        phase: Some((0..n).map(|i| 1 + (i / 100) as u8).collect()),
        pose: Some(
            (0..n)
                .map(|i| {
                    let z = f64::from(i) * 1e-4;
                    [1., 0., 0., 0.5, 0., 1., 0., 0.1, 0., 0., 1., z]
                })
                .collect(),
        ),
        joints: Some((0..n).map(|i| [f64::from(i) * 1e-3; 7]).collect()),
    };
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("reference.mcap");
    let opts = WriterOptions {
        chunk_size: 4096,
        flush_interval_ns: 200_000_000,
        ..WriterOptions::default()
    };
    write_mcap_with(&run, &path, &opts, 1_000_000_000, &[]).unwrap();
    std::fs::read(&path).unwrap()
}

/// The target's mode 1: 4 bytes of cut offset, then 5-byte (offset, xor) damages.
fn cut_and_damage(bytes: &[u8], input: &[u8]) -> Vec<u8> {
    let (cut, mut rest) = input.split_first_chunk::<4>().unwrap();
    let cut = (u32::from_le_bytes(*cut) as usize) % (bytes.len() + 1);
    let mut file = bytes[..cut].to_vec();
    while let Some((m, r)) = rest.split_first_chunk::<5>() {
        rest = r;
        if file.is_empty() {
            break;
        }
        let at = (u32::from_le_bytes([m[0], m[1], m[2], m[3]]) as usize) % file.len();
        file[at] ^= m[4] | 1;
    }
    file
}

fn hex(s: &str) -> Vec<u8> {
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
        .collect()
}

#[test]
fn recorded_fuzz_crashes_read_as_damaged_files() {
    let reference = reference();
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
        let file = cut_and_damage(&reference, &input[1..]);
        // Reaching the match at all is the regression check; either outcome is a clean report.
        match read_mcap_bytes(&file, Path::new("damaged.mcap")) {
            Ok((_, report)) => assert!(report.truncated, "{name}: {report:?}"),
            Err(e) => assert!(e.to_string().contains("damaged.mcap"), "{name}: {e}"),
        }
    }
}
