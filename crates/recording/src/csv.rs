//! CSV runs: header `t,fx,fy,fz,tx,ty,tz[,phase]` in any column order.
//!
//! Reading:
//! - Lines whose first non-blank character is `#` are comments; blank lines are skipped.
//! - Columns are matched by (trimmed, case-insensitive) header name; other columns are ignored.
//!   Optional groups: `phase`, the pose `pose_0..pose_11` (3x4 row-major), joints `q1..q7`
//!   (each group is read only when all its columns are present).
//! - Fields may be double-quoted (`""` escapes a quote); quoted fields cannot span lines.
//! - An empty wrench, pose or joint field is a missing value (NaN); `t` must be a finite number,
//!   strictly increasing; `phase` an integer `1..=phase_names.len()`.
//! - Every error carries the file, the 1-based line and the 1-based column of the field.
//!
//! Writing uses Rust's shortest round-trip float formatting, so write → read gives the same
//! `f64`s bit for bit, and goes through a temporary file and a rename.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use crate::{CsvProblem, DEFAULT_PHASE_NAMES, RecordingError, Run, RunMeta};

const WRENCH_COLS: [&str; 6] = ["fx", "fy", "fz", "tx", "ty", "tz"];

/// Options for [`read_csv_with`].
#[derive(Clone, Debug)]
pub struct CsvOptions {
    /// Phase names; labels must lie in `1..=phase_names.len()`. Default: [`DEFAULT_PHASE_NAMES`].
    pub phase_names: Vec<String>,
}

impl Default for CsvOptions {
    fn default() -> Self {
        CsvOptions {
            phase_names: DEFAULT_PHASE_NAMES.iter().map(|s| s.to_string()).collect(),
        }
    }
}

/// Reads a CSV run with the default options; `meta.name` is the file stem and `meta.source` the
/// path.
pub fn read_csv(path: &Path) -> Result<Run, RecordingError> {
    read_csv_with(path, &CsvOptions::default())
}

/// Reads a CSV run.
pub fn read_csv_with(path: &Path, opts: &CsvOptions) -> Result<Run, RecordingError> {
    let bytes = std::fs::read(path).map_err(|e| RecordingError::io(path, "read", e))?;
    let text = String::from_utf8_lossy(&bytes);
    let mut run = parse_csv(&text, path, opts)?;
    run.meta.name = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    run.meta.source = format!("csv:{}", path.display());
    Ok(run)
}

/// Parses CSV text; `file` is used in error messages only.
pub fn parse_csv(text: &str, file: &Path, opts: &CsvOptions) -> Result<Run, RecordingError> {
    let err = |line: usize, column: usize, problem: CsvProblem| RecordingError::Csv {
        file: file.to_path_buf(),
        line,
        column,
        problem,
    };
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.strip_suffix('\r').unwrap_or(l)))
        .filter(|(_, l)| {
            let l = l.trim_start();
            !l.is_empty() && !l.starts_with('#')
        });
    let Some((header_line, header)) = lines.next() else {
        return Err(err(1, 1, CsvProblem::Empty));
    };
    let fields =
        split_fields(header).map_err(|col| err(header_line, col, CsvProblem::UnterminatedQuote))?;
    let names: Vec<String> = fields
        .iter()
        .map(|f| f.text.trim().to_ascii_lowercase())
        .collect();
    let find = |name: &str| -> Result<Option<usize>, RecordingError> {
        let mut hits = names.iter().enumerate().filter(|(_, n)| *n == name);
        let first = hits.next().map(|(i, _)| i);
        if let Some((i, _)) = hits.next() {
            return Err(err(
                header_line,
                fields[i].column,
                CsvProblem::DuplicateColumn { name: name.into() },
            ));
        }
        Ok(first)
    };
    let required = |name: &'static str| -> Result<usize, RecordingError> {
        find(name)?.ok_or_else(|| err(header_line, 1, CsvProblem::MissingColumn { name }))
    };
    let t_col = required("t")?;
    let mut w_cols = [0usize; 6];
    for (k, name) in WRENCH_COLS.iter().enumerate() {
        w_cols[k] = required(name)?;
    }
    let phase_col = find("phase")?;
    let group = |names: Vec<String>| -> Result<Option<Vec<usize>>, RecordingError> {
        let mut cols = Vec::with_capacity(names.len());
        for n in &names {
            match find(n)? {
                Some(c) => cols.push(c),
                None => return Ok(None),
            }
        }
        Ok(Some(cols))
    };
    let pose_cols = group((0..12).map(|i| format!("pose_{i}")).collect())?;
    let joint_cols = group((1..=7).map(|i| format!("q{i}")).collect())?;
    let needed = [Some(t_col), phase_col]
        .into_iter()
        .flatten()
        .chain(w_cols)
        .chain(pose_cols.iter().flatten().copied())
        .chain(joint_cols.iter().flatten().copied())
        .max()
        .unwrap_or(0)
        + 1;
    let max_phase = opts.phase_names.len().min(255);

    let mut run = Run {
        meta: RunMeta {
            phase_names: opts.phase_names.clone(),
            ..RunMeta::default()
        },
        phase: phase_col.map(|_| Vec::new()),
        pose: pose_cols.as_ref().map(|_| Vec::new()),
        joints: joint_cols.as_ref().map(|_| Vec::new()),
        ..Run::default()
    };
    for (line_no, line) in lines {
        let fields =
            split_fields(line).map_err(|col| err(line_no, col, CsvProblem::UnterminatedQuote))?;
        if fields.len() < needed {
            let column = fields.last().map_or(1, |f| f.column + f.raw_len);
            return Err(err(
                line_no,
                column,
                CsvProblem::TooFewFields {
                    needed,
                    got: fields.len(),
                },
            ));
        }
        let num = |col: usize, allow_empty: bool| -> Result<f64, RecordingError> {
            let f = &fields[col];
            let s = f.text.trim();
            if s.is_empty() && allow_empty {
                return Ok(f64::NAN);
            }
            s.parse::<f64>().map_err(|_| {
                err(
                    line_no,
                    f.column,
                    CsvProblem::BadNumber {
                        column: names[col].clone(),
                        text: f.text.to_string(),
                    },
                )
            })
        };
        let t = num(t_col, false)?;
        if !t.is_finite() {
            return Err(err(
                line_no,
                fields[t_col].column,
                CsvProblem::NonFiniteTime {
                    text: fields[t_col].text.to_string(),
                },
            ));
        }
        if let Some(&prev) = run.t.last()
            && t <= prev
        {
            return Err(err(
                line_no,
                fields[t_col].column,
                CsvProblem::NonMonotonicTime {
                    previous: prev,
                    got: t,
                },
            ));
        }
        let mut w = [0.0; 6];
        for (k, &c) in w_cols.iter().enumerate() {
            w[k] = num(c, true)?;
        }
        if let (Some(c), Some(phase)) = (phase_col, run.phase.as_mut()) {
            let f = &fields[c];
            let s = f.text.trim();
            match s.parse::<u16>() {
                Ok(p) if p >= 1 && usize::from(p) <= max_phase => phase.push(p as u8),
                _ => {
                    return Err(err(
                        line_no,
                        f.column,
                        CsvProblem::BadPhase {
                            text: f.text.to_string(),
                            max: max_phase,
                        },
                    ));
                }
            }
        }
        if let (Some(cols), Some(pose)) = (&pose_cols, run.pose.as_mut()) {
            let mut p = [0.0; 12];
            for (k, &c) in cols.iter().enumerate() {
                p[k] = num(c, false)?;
            }
            pose.push(p);
        }
        if let (Some(cols), Some(joints)) = (&joint_cols, run.joints.as_mut()) {
            let mut q = [0.0; 7];
            for (k, &c) in cols.iter().enumerate() {
                q[k] = num(c, false)?;
            }
            joints.push(q);
        }
        run.t.push(t);
        run.wrench.push(w);
    }
    if run.t.is_empty() {
        return Err(err(header_line, 1, CsvProblem::NoRows));
    }
    Ok(run)
}

struct Field<'a> {
    text: std::borrow::Cow<'a, str>,
    /// 1-based character column where the field starts.
    column: usize,
    /// Length of the raw field in characters (with quotes).
    raw_len: usize,
}

/// Splits one line on commas, honouring double quotes. On an unterminated quote, returns the
/// 1-based column of the opening quote.
fn split_fields(line: &str) -> Result<Vec<Field<'_>>, usize> {
    let mut out = Vec::new();
    let chars: Vec<(usize, char)> = line.char_indices().collect();
    let mut i = 0; // index into chars
    loop {
        let start = i;
        // Skip leading blanks to find an opening quote.
        let mut j = i;
        while j < chars.len() && (chars[j].1 == ' ' || chars[j].1 == '\t') {
            j += 1;
        }
        if j < chars.len() && chars[j].1 == '"' {
            let mut text = String::new();
            let mut k = j + 1;
            loop {
                if k >= chars.len() {
                    return Err(j + 1);
                }
                if chars[k].1 == '"' {
                    if k + 1 < chars.len() && chars[k + 1].1 == '"' {
                        text.push('"');
                        k += 2;
                        continue;
                    }
                    k += 1;
                    break;
                }
                text.push(chars[k].1);
                k += 1;
            }
            // Anything after the closing quote up to the comma is ignored if blank.
            while k < chars.len() && chars[k].1 != ',' {
                if !chars[k].1.is_whitespace() {
                    text.push(chars[k].1);
                }
                k += 1;
            }
            out.push(Field {
                text: text.into(),
                column: start + 1,
                raw_len: k - start,
            });
            i = k;
        } else {
            let mut k = i;
            while k < chars.len() && chars[k].1 != ',' {
                k += 1;
            }
            let b0 = chars.get(start).map_or(line.len(), |c| c.0);
            let b1 = chars.get(k).map_or(line.len(), |c| c.0);
            out.push(Field {
                text: line[b0..b1].into(),
                column: start + 1,
                raw_len: k - start,
            });
            i = k;
        }
        if i >= chars.len() {
            break;
        }
        i += 1; // the comma
    }
    Ok(out)
}

/// Formats a run as CSV text: `t,fx,fy,fz,tx,ty,tz[,phase][,pose_0..pose_11][,q1..q7]`.
pub fn to_csv_string(run: &Run) -> String {
    let mut s = String::with_capacity(run.len() * 64 + 64);
    s.push_str("t,fx,fy,fz,tx,ty,tz");
    if run.phase.is_some() {
        s.push_str(",phase");
    }
    if run.pose.is_some() {
        for i in 0..12 {
            let _ = write!(s, ",pose_{i}");
        }
    }
    if run.joints.is_some() {
        for i in 1..=7 {
            let _ = write!(s, ",q{i}");
        }
    }
    s.push('\n');
    for i in 0..run.len() {
        let _ = write!(s, "{}", run.t[i]);
        for v in run.wrench[i] {
            push_f64(&mut s, v);
        }
        if let Some(p) = &run.phase {
            let _ = write!(s, ",{}", p[i]);
        }
        if let Some(p) = &run.pose {
            for v in p[i] {
                push_f64(&mut s, v);
            }
        }
        if let Some(q) = &run.joints {
            for v in q[i] {
                push_f64(&mut s, v);
            }
        }
        s.push('\n');
    }
    s
}

fn push_f64(s: &mut String, v: f64) {
    // NaN is written as an empty field: the reader's "missing value".
    if v.is_nan() {
        s.push(',');
    } else {
        // `Display` for f64 is the shortest text that parses back to the same value.
        let _ = write!(s, ",{v}");
    }
}

/// Writes a run as CSV (validated first) through a temporary file and a rename.
pub fn write_csv(run: &Run, path: &Path) -> Result<(), RecordingError> {
    run.validate()?;
    crate::write_atomic(path, to_csv_string(run).as_bytes())
}

/// The path used in errors for text that did not come from a file.
pub fn memory_path() -> PathBuf {
    PathBuf::from("<memory>")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Run, RecordingError> {
        parse_csv(text, Path::new("x.csv"), &CsvOptions::default())
    }

    fn csv_err(text: &str) -> (usize, usize, CsvProblem, String) {
        match parse(text) {
            Err(e @ RecordingError::Csv { .. }) => {
                let msg = e.to_string();
                let RecordingError::Csv {
                    line,
                    column,
                    problem,
                    ..
                } = e
                else {
                    unreachable!()
                };
                (line, column, problem, msg)
            }
            other => panic!("expected a CSV error, got {other:?}"),
        }
    }

    #[test]
    fn reads_any_column_order_comments_blank_lines_and_extra_columns() {
        let text = "# a comment\n\n  # indented comment\nnote,tz,ty,tx,fz,fy,fx,t\r\n\"a, b\",6,5,4,3,2,1,0.5\n\nx,-6,-5,-4,-3,-2,-1,1.5\n";
        let run = parse(text).unwrap();
        assert_eq!(run.t, vec![0.5, 1.5]);
        assert_eq!(run.wrench[0], [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        assert_eq!(run.wrench[1], [-1.0, -2.0, -3.0, -4.0, -5.0, -6.0]);
        assert!(run.phase.is_none());
    }

    #[test]
    fn reads_phase_pose_joints_and_missing_values() {
        let mut text = String::from("t,fx,fy,fz,tx,ty,tz,phase");
        for i in 0..12 {
            text.push_str(&format!(",pose_{i}"));
        }
        for i in 1..=7 {
            text.push_str(&format!(",q{i}"));
        }
        text.push('\n');
        text.push_str("0,1,,3,4,5,6,2");
        for i in 0..19 {
            text.push_str(&format!(",{i}"));
        }
        text.push('\n');
        let run = parse(&text).unwrap();
        assert!(run.wrench[0][1].is_nan());
        assert_eq!(run.phase, Some(vec![2]));
        assert_eq!(run.pose.as_ref().unwrap()[0][11], 11.0);
        assert_eq!(run.joints.as_ref().unwrap()[0][6], 18.0);
    }

    #[test]
    fn empty_file() {
        assert_eq!(csv_err("").2, CsvProblem::Empty);
        assert_eq!(csv_err("# only a comment\n\n").2, CsvProblem::Empty);
    }

    #[test]
    fn header_only() {
        let (line, _, p, msg) = csv_err("# c\nt,fx,fy,fz,tx,ty,tz\n");
        assert_eq!((line, p), (2, CsvProblem::NoRows));
        assert!(msg.starts_with("x.csv:2:1:"), "{msg}");
    }

    #[test]
    fn missing_column() {
        let (line, _, p, msg) = csv_err("t,fx,fy,tx,ty,tz\n0,1,2,3,4,5\n");
        assert_eq!((line, p), (1, CsvProblem::MissingColumn { name: "fz" }));
        assert!(msg.contains("\"fz\""), "{msg}");
    }

    #[test]
    fn duplicate_column() {
        let (line, col, p, _) = csv_err("t,fx,fy,fz,tx,ty,tz,fx\n");
        assert_eq!((line, col), (1, 21));
        assert_eq!(p, CsvProblem::DuplicateColumn { name: "fx".into() });
    }

    #[test]
    fn bad_number_names_line_column_and_text() {
        let (line, col, p, msg) =
            csv_err("t,fx,fy,fz,tx,ty,tz\n0,1,2,3,4,5,6\n0.01,1,2,abc,4,5,6\n");
        assert_eq!((line, col), (3, 10));
        assert_eq!(
            p,
            CsvProblem::BadNumber {
                column: "fz".into(),
                text: "abc".into()
            }
        );
        assert_eq!(msg, "x.csv:3:10: column fz: \"abc\" is not a number");
    }

    #[test]
    fn bad_time() {
        let (line, col, p, _) = csv_err("t,fx,fy,fz,tx,ty,tz\n,1,2,3,4,5,6\n");
        assert_eq!((line, col), (2, 1));
        assert!(matches!(p, CsvProblem::BadNumber { .. }));
        let (_, _, p, _) = csv_err("t,fx,fy,fz,tx,ty,tz\ninf,1,2,3,4,5,6\n");
        assert!(matches!(p, CsvProblem::NonFiniteTime { .. }));
    }

    #[test]
    fn non_monotonic_time() {
        let (line, col, p, _) = csv_err("fx,fy,fz,tx,ty,tz,t\n1,2,3,4,5,6,0.1\n1,2,3,4,5,6,0.1\n");
        assert_eq!((line, col), (3, 13));
        assert_eq!(
            p,
            CsvProblem::NonMonotonicTime {
                previous: 0.1,
                got: 0.1
            }
        );
        let (line, ..) = csv_err("t,fx,fy,fz,tx,ty,tz\n1,0,0,0,0,0,0\n0.5,0,0,0,0,0,0\n");
        assert_eq!(line, 3);
    }

    #[test]
    fn wrong_phase() {
        for bad in ["0", "6", "-1", "2.5", "x", "", "300"] {
            let text = format!("t,fx,fy,fz,tx,ty,tz,phase\n0,1,2,3,4,5,6,{bad}\n");
            let (line, col, p, _) = csv_err(&text);
            assert_eq!((line, col), (2, 15), "{bad:?}");
            assert_eq!(
                p,
                CsvProblem::BadPhase {
                    text: bad.into(),
                    max: 5
                }
            );
        }
        // More phase names allow larger labels.
        let opts = CsvOptions {
            phase_names: (1..=8).map(|i| format!("p{i}")).collect(),
        };
        let run = parse_csv(
            "t,fx,fy,fz,tx,ty,tz,phase\n0,1,2,3,4,5,6,8\n",
            Path::new("y"),
            &opts,
        )
        .unwrap();
        assert_eq!(run.phase, Some(vec![8]));
    }

    #[test]
    fn too_few_fields() {
        let (line, col, p, _) = csv_err("t,fx,fy,fz,tx,ty,tz\n0,1,2,3\n");
        assert_eq!((line, col), (2, 8));
        assert_eq!(p, CsvProblem::TooFewFields { needed: 7, got: 4 });
    }

    #[test]
    fn unterminated_quote() {
        let (line, col, p, _) = csv_err("t,fx,fy,fz,tx,ty,tz\n0,1,2,3,4,5,\"6\n");
        assert_eq!((line, col, p), (2, 13, CsvProblem::UnterminatedQuote));
    }

    #[test]
    fn write_then_read_is_bit_exact() {
        let mut run = crate::tests::sample_run(200);
        run.wrench[7][2] = f64::NAN;
        run.wrench[8][0] = 1e-300;
        run.wrench[9][0] = -0.0;
        run.wrench[10][5] = f64::MAX;
        let text = to_csv_string(&run);
        let back = parse(&text).unwrap();
        assert_eq!(back.t, run.t);
        for (a, b) in back.wrench.iter().zip(&run.wrench) {
            for k in 0..6 {
                assert_eq!(a[k].to_bits(), b[k].to_bits());
            }
        }
        assert_eq!(back.phase, run.phase);
        assert_eq!(to_csv_string(&back), text);
    }

    #[test]
    fn write_csv_replaces_atomically_and_keeps_old_file_on_invalid_run() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("r.csv");
        let run = crate::tests::sample_run(10);
        write_csv(&run, &path).unwrap();
        let before = std::fs::read(&path).unwrap();
        let mut bad = run.clone();
        bad.t[3] = -1.0;
        assert!(write_csv(&bad, &path).is_err());
        assert_eq!(std::fs::read(&path).unwrap(), before);
        let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
        assert_eq!(names.len(), 1, "no temporary file left behind");
        let back = read_csv(&path).unwrap();
        assert_eq!(back.meta.name, "r");
        assert_eq!(back.wrench, run.wrench);
    }

    proptest::proptest! {
        #[test]
        fn random_text_never_panics(text in "\\PC{0,300}") {
            let _ = parse(&text);
        }

        #[test]
        fn random_csvish_text_never_panics(text in "(t|fx|fy|fz|tx|ty|tz|phase|[0-9.e+-]{0,6}|,|\"|\n|#| ){0,120}") {
            let _ = parse(&text);
            let _ = parse(&format!("t,fx,fy,fz,tx,ty,tz,phase\n{text}"));
        }
    }
}
