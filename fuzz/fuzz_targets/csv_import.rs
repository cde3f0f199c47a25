//! CSV import (`parse_csv`) on any text: never panics; every error names file, line and
//! column inside the text; an imported run is valid and survives write → read unchanged.
#![no_main]

use std::path::Path;

use contactd_recording::RecordingError;
use contactd_recording::csv::{CsvOptions, parse_csv, to_csv_string};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Some((&opt, rest)) = data.split_first() else {
        return;
    };
    let text = String::from_utf8_lossy(rest);
    let mut opts = CsvOptions::default();
    // Sometimes fewer phase names, so labels go out of range.
    opts.phase_names.truncate(usize::from(opt % 6).max(1));
    let file = Path::new("fuzz.csv");
    match parse_csv(&text, file, &opts) {
        Ok(run) => {
            run.validate().expect("an imported run is valid");
            let csv = to_csv_string(&run);
            let back = parse_csv(&csv, file, &opts).expect("a written CSV reads back");
            assert_eq!(to_csv_string(&back), csv, "CSV write -> read is not stable");
            assert_eq!(back.len(), run.len());
            assert_eq!(
                back.t.iter().map(|t| t.to_bits()).collect::<Vec<_>>(),
                run.t.iter().map(|t| t.to_bits()).collect::<Vec<_>>()
            );
        }
        Err(RecordingError::Csv {
            file: f,
            line,
            column,
            ..
        }) => {
            assert_eq!(f, file);
            let lines = text.split('\n').count();
            assert!(line >= 1 && line <= lines.max(1), "line {line} of {lines}");
            assert!(column >= 1);
        }
        Err(e) => assert!(!e.to_string().is_empty()),
    }
});
