//! The `mcap_read` fuzz target's reference recording and its mode-1 mutation (cut, then damage),
//! shared by the target (`fuzz/fuzz_targets/mcap_read.rs`, which includes this file by path) and
//! the test that replays its crash inputs (`crates/recording/tests/fuzz_regressions.rs`): a
//! recorded input only reproduces its crash on the very same bytes.

use std::path::Path;

use contactd_recording::mcap::{WriterOptions, write_mcap_with};
use contactd_recording::{Run, RunMeta};

/// A 300-sample labelled run with pose and joints.
pub(crate) fn reference_run() -> Run {
    let n = 300;
    Run {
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
    }
}

/// `run` as an MCAP file with small (4 KiB) chunks, so that a cut offset can land in many
/// chunks; written through `path`, which is removed again.
pub(crate) fn reference_bytes(run: &Run, path: &Path) -> Vec<u8> {
    let opts = WriterOptions {
        chunk_size: 4096,
        flush_interval_ns: 200_000_000,
        ..WriterOptions::default()
    };
    write_mcap_with(run, path, &opts, 1_000_000_000, &[]).expect("write the reference run");
    let bytes = std::fs::read(path).expect("read the reference run");
    let _ = std::fs::remove_file(path);
    bytes
}

/// Mode 1's mutation of `bytes`: `input`'s first 4 bytes choose where to cut, then each 5 bytes
/// (offset, xor) flip bits of one byte of what is left. Returns the file, the cut offset and
/// whether any byte was damaged; `None` for an input shorter than 4 bytes.
pub(crate) fn cut_and_damage(bytes: &[u8], input: &[u8]) -> Option<(Vec<u8>, usize, bool)> {
    let (cut, mut rest) = input.split_first_chunk::<4>()?;
    let cut = (u32::from_le_bytes(*cut) as usize) % (bytes.len() + 1);
    let mut file = bytes[..cut].to_vec();
    let mut damaged = false;
    while let Some((m, r)) = rest.split_first_chunk::<5>() {
        rest = r;
        if file.is_empty() {
            break;
        }
        let at = (u32::from_le_bytes([m[0], m[1], m[2], m[3]]) as usize) % file.len();
        file[at] ^= m[4] | 1;
        damaged = true;
    }
    Some((file, cut, damaged))
}
