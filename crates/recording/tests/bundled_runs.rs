//! The bundled runs in `sim/runs/` (converted by `scripts/bundle_runs.sh`): all present, complete,
//! labelled with the five phases in order, and carrying their provenance.

use std::path::{Path, PathBuf};

use contactd_recording::mcap::read_mcap;
use contactd_recording::{DEFAULT_PHASE_NAMES, load_runs, run_files_in};

fn runs_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../sim/runs")
}

#[test]
fn forty_eight_bundled_runs_with_five_phases_in_order() {
    let mut total = 0;
    for material in ["shore30", "shore6"] {
        let dir = runs_dir().join(material);
        let files = run_files_in(&dir).unwrap();
        assert_eq!(files.len(), 24, "{}: {files:?}", dir.display());
        for f in &files {
            let (run, report) = read_mcap(f).unwrap();
            assert!(!report.truncated, "{}: {report:?}", f.display());
            assert_eq!(run.meta.material.as_deref(), Some(material));
            assert_eq!(run.meta.rate_hz, Some(100.0));
            assert_eq!(run.meta.source, "mujoco-sim (shared/recordings)");
            assert_eq!(run.meta.phase_names, DEFAULT_PHASE_NAMES);
            assert!(
                run.meta.extra.contains_key("events_s.slide"),
                "{:?}",
                run.meta.extra
            );
            assert!(run.meta.extra.contains_key("mu"));
            let stem = f.file_stem().unwrap().to_string_lossy();
            assert_eq!(report.attachments.len(), 1);
            assert_eq!(report.attachments[0].name, format!("{stem}.json"));
            let params: serde_json::Value =
                serde_json::from_slice(&report.attachments[0].data).unwrap();
            assert_eq!(params["material"], material);
            // README: 57-72 s at 100 Hz.
            assert!((5_000..8_000).contains(&run.len()), "{} samples", run.len());
            let phase = run.phase.as_ref().unwrap();
            let mut order: Vec<u8> = phase.to_vec();
            order.dedup();
            assert_eq!(
                order,
                vec![1, 2, 3, 4, 5],
                "{}: phases not 1..5 in order",
                f.display()
            );
            assert!(run.wrench.iter().flatten().all(|v| v.is_finite()));
            total += 1;
        }
    }
    assert_eq!(total, 48);
    let all = load_runs(&[runs_dir().join("shore30"), runs_dir().join("shore6")]).unwrap();
    assert_eq!(all.len(), 48);
    assert_eq!(all[0].meta.name, "shore30_run_00");
}
