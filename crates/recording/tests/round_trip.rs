//! CSV → MCAP → CSV is exact, through the public API and real files.

use contactd_recording::csv::{read_csv, to_csv_string};
use contactd_recording::mcap::read_mcap;
use contactd_recording::{load_run, save_run};

/// Text in the style of `shared/recordings` (fixed decimals, `0.00` times).
fn shared_style_csv(n: usize) -> String {
    let mut s = String::from("# comment line\nt,fx,fy,fz,tx,ty,tz,phase\n");
    for i in 0..n {
        let x = i as f64;
        s.push_str(&format!(
            "{:.2},{:.4},{:.4},{:.4},{:.5},{:.5},{:.5},{}\n",
            x / 100.0,
            (x * 0.1).sin() * 3.0,
            -(x * 0.07).cos(),
            x * 0.003,
            (x * 0.2).sin() * 0.05,
            -0.00001 * x,
            0.0,
            1 + i * 5 / n
        ));
    }
    s
}

#[test]
fn csv_to_mcap_to_csv_is_bit_exact() {
    let dir = tempfile::tempdir().unwrap();
    let csv_in = dir.path().join("in.csv");
    std::fs::write(&csv_in, shared_style_csv(2500)).unwrap();
    let original = read_csv(&csv_in).unwrap();
    let mcap = dir.path().join("run.mcap");
    save_run(&original, &mcap).unwrap();
    let (from_mcap, report) = read_mcap(&mcap).unwrap();
    assert!(!report.truncated);
    let csv_out = dir.path().join("out.csv");
    save_run(&from_mcap, &csv_out).unwrap();
    let back = load_run(&csv_out).unwrap();
    assert_eq!(back.t.len(), original.t.len());
    for i in 0..original.len() {
        assert_eq!(back.t[i].to_bits(), original.t[i].to_bits(), "t[{i}]");
        for k in 0..6 {
            assert_eq!(
                back.wrench[i][k].to_bits(),
                original.wrench[i][k].to_bits(),
                "w[{i}][{k}]"
            );
        }
    }
    assert_eq!(back.phase, original.phase);
    // Our own CSV text survives the loop byte for byte.
    assert_eq!(
        std::fs::read_to_string(&csv_out).unwrap(),
        to_csv_string(&original)
    );
    // And the metadata through MCAP.
    assert_eq!(from_mcap.meta, original.meta);
}
