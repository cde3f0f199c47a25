//! Recordings that last for days: a [`RecordingSet`] splits a session into MCAP files by time
//! and by size, as rosbag2's `max_bag_duration` / `max_bag_size` do, finishes each file so it is
//! valid on its own (summary, indexes, the same metadata and attachments in every file), and
//! keeps the set's total size under a cap by removing its oldest finished files first.
//!
//! Names: without a split the file is the configured path itself. With one, the files are
//! `<stem>_<start>_<n>.mcap` in the configured path's folder, `<start>` the UTC time the file
//! was opened (`YYYYMMDDTHHMMSS.mmmZ`, which sorts in time order) and `n` counting from 0 in each
//! session. The cap counts and removes only finished files whose names have exactly that shape
//! for the same stem (files of earlier sessions too: the budget survives a restart); never the
//! file being written, never a `.partial` crash leftover, never any other file.
//!
//! Why the split bounds memory: the `mcap` writer keeps one chunk index entry (a few hundred
//! bytes) per chunk until the file is finished, and the recorder closes a chunk at every flush
//! (at least 4 a second), so an unsplit file grows its writer by megabytes per hour.
//!
//! The set reads no clock: every time is passed in (the daemon's receive times).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use super::writer::{Attachment, SessionWriter, WriterOptions};
use crate::RecordingError;

/// Name of the metadata record each file of a split set carries (`index`, `start_time_ns`,
/// `previous`: the file before it in the session, empty for the first).
pub const SPLIT_METADATA: &str = "contactd_split";

/// What every file of a set starts with.
#[derive(Clone, Debug, Default)]
pub struct FileTemplate {
    /// Writer settings.
    pub opts: WriterOptions,
    /// Metadata records, written in this order.
    pub metadata: Vec<(String, BTreeMap<String, String>)>,
    /// Attachments, written after the metadata.
    pub attachments: Vec<Attachment>,
}

/// When to start a new file, and how much disk the set may use. `None` = no limit.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SplitPolicy {
    /// Start a new file once this much log time has passed since the file's first message.
    pub every_ns: Option<u64>,
    /// Start a new file once the file holds at least this many bytes (checked at sample
    /// boundaries, so a file ends a little above it: by at most one flush interval of data).
    pub bytes: Option<u64>,
    /// Remove the set's oldest finished files while all of them together (the open one
    /// included) hold more than this. Needs a split: one endless file cannot be trimmed.
    pub max_total_bytes: Option<u64>,
}

impl SplitPolicy {
    /// True when the session is split into several files.
    pub fn splits(&self) -> bool {
        self.every_ns.is_some() || self.bytes.is_some()
    }
}

/// What [`RecordingSet::rotate`] did.
#[derive(Debug, Default)]
pub struct Rotated {
    /// The file just finished, if finishing worked.
    pub finished: Option<PathBuf>,
    /// Files removed by the cap, oldest first.
    pub removed: Vec<PathBuf>,
    /// The first error met (finishing, opening the next file or removing an old one); the set
    /// goes on with what it could do.
    pub error: Option<RecordingError>,
}

/// Checking the size costs an `fstat`; once per this many samples is plenty at 1 kHz.
const SIZE_CHECK_EVERY: u32 = 64;
/// After a failed open (a full disk), wait this much log time before the next attempt.
const REOPEN_BACKOFF_NS: u64 = 1_000_000_000;

/// A session's recording: one file, or a split set of them.
#[derive(Debug)]
pub struct RecordingSet {
    base: PathBuf,
    template: FileTemplate,
    policy: SplitPolicy,
    current: Option<SessionWriter>,
    /// Log time of the current file's first message (the time split counts from it).
    first_log_ns: Option<u64>,
    /// Index of the current (or, after a failed open, the next) file.
    index: u32,
    previous: String,
    finished: Vec<PathBuf>,
    removed: u64,
    since_size_check: u32,
    retry_at_ns: u64,
}

impl RecordingSet {
    /// Opens the first file (at `start_ns`, UTC ns, for its name) and writes the template.
    ///
    /// # Errors
    /// As [`SessionWriter::create`]; also when `max_total_bytes` is set without a split.
    pub fn create(
        base: &Path,
        template: FileTemplate,
        policy: SplitPolicy,
        start_ns: u64,
    ) -> Result<RecordingSet, RecordingError> {
        if policy.max_total_bytes.is_some() && !policy.splits() {
            return Err(RecordingError::Writer {
                path: base.to_path_buf(),
                problem: "a cap on total size needs a split by time or size".into(),
            });
        }
        let mut set = RecordingSet {
            base: base.to_path_buf(),
            template,
            policy,
            current: None,
            first_log_ns: None,
            index: 0,
            previous: String::new(),
            finished: Vec::new(),
            removed: 0,
            since_size_check: 0,
            retry_at_ns: 0,
        };
        set.current = Some(set.open(start_ns)?);
        Ok(set)
    }

    /// Path of file `index` opened at `start_ns`.
    pub fn file_path(&self, start_ns: u64, index: u32) -> PathBuf {
        if !self.policy.splits() {
            return self.base.clone();
        }
        let (dir, stem) = split_base(&self.base);
        dir.join(format!("{stem}_{}_{index}.mcap", utc_stamp(start_ns)))
    }

    fn open(&mut self, start_ns: u64) -> Result<SessionWriter, RecordingError> {
        let path = self.file_path(start_ns, self.index);
        let mut w = SessionWriter::create(&path, self.template.opts.clone())?;
        let r = (|| {
            for (name, kv) in &self.template.metadata {
                w.metadata(name, kv)?;
            }
            if self.policy.splits() {
                let kv = BTreeMap::from([
                    ("index".to_owned(), self.index.to_string()),
                    ("start_time_ns".to_owned(), start_ns.to_string()),
                    ("previous".to_owned(), self.previous.clone()),
                ]);
                w.metadata(SPLIT_METADATA, &kv)?;
            }
            for a in &self.template.attachments {
                w.attach(&a.name, &a.media_type, &a.data)?;
            }
            Ok(())
        })();
        match r {
            Ok(()) => {
                self.first_log_ns = None;
                self.since_size_check = 0;
                Ok(w)
            }
            Err(e) => {
                // A file without its template is not one of ours: do not leave it behind.
                let partial = w.partial_path().to_path_buf();
                drop(w);
                let _ = std::fs::remove_file(partial);
                Err(e)
            }
        }
    }

    /// The configured path the set's names come from.
    pub fn base(&self) -> &Path {
        &self.base
    }

    /// The open file; `None` after a failed open until [`RecordingSet::rotate`] opens one.
    pub fn writer(&mut self) -> Option<&mut SessionWriter> {
        self.current.as_mut()
    }

    /// Call before the messages of each sample logged at `log_ns`: true when this sample should
    /// go into a new file ([`RecordingSet::rotate`]), or when a file is to be reopened after a
    /// failure.
    pub fn due(&mut self, log_ns: u64) -> bool {
        let Some(w) = self.current.as_ref() else {
            return log_ns >= self.retry_at_ns;
        };
        let first = *self.first_log_ns.get_or_insert(log_ns);
        if let Some(every) = self.policy.every_ns
            && log_ns.saturating_sub(first) >= every
        {
            return true;
        }
        if let Some(limit) = self.policy.bytes {
            self.since_size_check += 1;
            if self.since_size_check >= SIZE_CHECK_EVERY {
                self.since_size_check = 0;
                // A failed stat is not a reason to split; the next write reports the problem.
                return w.bytes_on_disk().is_ok_and(|b| b >= limit);
            }
        }
        false
    }

    /// Finishes the open file, opens the next one (named for `log_ns`) and applies the cap.
    pub fn rotate(&mut self, log_ns: u64) -> Rotated {
        let mut out = Rotated::default();
        if let Some(w) = self.current.take() {
            match w.finish() {
                Ok(p) => {
                    self.previous = p
                        .file_name()
                        .map(|n| n.to_string_lossy().into_owned())
                        .unwrap_or_default();
                    self.finished.push(p.clone());
                    out.finished = Some(p);
                }
                Err(e) => out.error = Some(e),
            }
            self.index += 1;
        }
        match self.open(log_ns) {
            Ok(w) => {
                self.current = Some(w);
                // The sample that made the split is the new file's first.
                self.first_log_ns = Some(log_ns);
            }
            Err(e) => {
                self.retry_at_ns = log_ns.saturating_add(REOPEN_BACKOFF_NS);
                out.error.get_or_insert(e);
            }
        }
        if let Some(cap) = self.policy.max_total_bytes {
            let (removed, err) = self.enforce_cap(cap);
            self.removed += removed.len() as u64;
            out.removed = removed;
            if let Some(e) = err {
                out.error.get_or_insert(e);
            }
        }
        out
    }

    /// Removes the oldest finished files of the set while the total exceeds `cap`.
    fn enforce_cap(&self, cap: u64) -> (Vec<PathBuf>, Option<RecordingError>) {
        let (dir, stem) = split_base(&self.base);
        let mut files = match set_files(&dir, &stem) {
            Ok(f) => f,
            Err(e) => return (Vec::new(), Some(e)),
        };
        let open = self
            .current
            .as_ref()
            .and_then(|w| w.bytes_on_disk().ok())
            .unwrap_or(0);
        let mut total: u64 = open + files.iter().map(|f| f.1).sum::<u64>();
        let mut removed = Vec::new();
        files.reverse(); // pop() gives the oldest
        while total > cap {
            let Some((path, len)) = files.pop() else {
                break;
            };
            if let Err(e) = std::fs::remove_file(&path) {
                return (removed, Some(RecordingError::io(&path, "remove", e)));
            }
            total = total.saturating_sub(len);
            removed.push(path);
        }
        (removed, None)
    }

    /// Files this session finished so far, in order.
    pub fn finished(&self) -> &[PathBuf] {
        &self.finished
    }

    /// Files the cap removed so far.
    pub fn removed(&self) -> u64 {
        self.removed
    }

    /// Finishes the open file; returns every file the session finished, in order (some may have
    /// been removed by the cap since), and the error of the last one if finishing it failed.
    pub fn finish(mut self) -> (Vec<PathBuf>, Option<RecordingError>) {
        let mut err = None;
        if let Some(w) = self.current.take() {
            match w.finish() {
                Ok(p) => self.finished.push(p),
                Err(e) => err = Some(e),
            }
        }
        (self.finished, err)
    }
}

/// The folder and the stem of the configured path (`session.mcap` → `session`).
fn split_base(base: &Path) -> (PathBuf, String) {
    let dir = match base.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let stem = base
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "recording".to_owned());
    (dir, stem)
}

/// Finished files of the set `<stem>_<YYYYMMDDTHHMMSS.mmmZ>_<n>.mcap` in `dir`, oldest first,
/// with their sizes.
fn set_files(dir: &Path, stem: &str) -> Result<Vec<(PathBuf, u64)>, RecordingError> {
    let rd = std::fs::read_dir(dir).map_err(|e| RecordingError::io(dir, "list", e))?;
    let mut v = Vec::new();
    for entry in rd.flatten() {
        let name = entry.file_name();
        let Some(name) = name.to_str() else { continue };
        let Some(key) = parse_set_name(name, stem) else {
            continue;
        };
        let Ok(meta) = entry.metadata() else { continue };
        if meta.is_file() {
            v.push((key, entry.path(), meta.len()));
        }
    }
    v.sort();
    Ok(v.into_iter().map(|(_, p, len)| (p, len)).collect())
}

/// `(start stamp, index)` of a set file name, or `None` for any other name.
fn parse_set_name(name: &str, stem: &str) -> Option<(String, u64)> {
    let rest = name.strip_prefix(stem)?.strip_prefix('_')?;
    let rest = rest.strip_suffix(".mcap")?;
    let (stamp, index) = rest.split_once('_')?;
    let b = stamp.as_bytes();
    let shape_ok = b.len() == 20
        && b[..8].iter().all(u8::is_ascii_digit)
        && b[8] == b'T'
        && b[9..15].iter().all(u8::is_ascii_digit)
        && b[15] == b'.'
        && b[16..19].iter().all(u8::is_ascii_digit)
        && b[19] == b'Z';
    if !shape_ok || index.is_empty() || !index.bytes().all(|c| c.is_ascii_digit()) {
        return None;
    }
    Some((stamp.to_owned(), index.parse().ok()?))
}

/// `YYYYMMDDTHHMMSS.mmmZ` of `ns` since the Unix epoch (UTC).
pub fn utc_stamp(ns: u64) -> String {
    let secs = ns / 1_000_000_000;
    let ms = (ns % 1_000_000_000) / 1_000_000;
    let days = (secs / 86_400) as i64;
    let sod = secs % 86_400;
    let (y, m, d) = civil_from_days(days);
    format!(
        "{y:04}{m:02}{d:02}T{:02}{:02}{:02}.{ms:03}Z",
        sod / 3600,
        (sod / 60) % 60,
        sod % 60
    )
}

/// Days since 1970-01-01 → (year, month, day), proleptic Gregorian (H. Hinnant's algorithm).
fn civil_from_days(z: i64) -> (i64, u32, u32) {
    let z = z + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let y = yoe + era * 400;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    (if m <= 2 { y + 1 } else { y }, m, d)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn utc_stamps_sort_in_time_order() {
        assert_eq!(utc_stamp(0), "19700101T000000.000Z");
        // 2026-12-21T11:30:00.123Z
        assert_eq!(utc_stamp(1_797_852_600_123_456_789), "20261221T113000.123Z");
        // Leap day and end of a century year.
        assert_eq!(utc_stamp(951_782_400_000_000_000), "20000229T000000.000Z");
        assert_eq!(utc_stamp(978_307_199_999_000_000), "20001231T235959.999Z");
        let a = utc_stamp(1_700_000_000_000_000_000);
        let b = utc_stamp(1_700_000_000_001_000_000);
        assert!(a < b);
    }

    #[test]
    fn only_set_names_of_the_stem_are_recognised() {
        let ok = "session_20261221T113000.123Z_7.mcap";
        assert_eq!(
            parse_set_name(ok, "session"),
            Some(("20261221T113000.123Z".into(), 7))
        );
        for bad in [
            "session.mcap",
            "session_20261221T113000.123Z_7.mcap.partial",
            "session_20261221T113000.123Z_.mcap",
            "session_20261221T113000Z_7.mcap",
            "session_2026122xT113000.123Z_7.mcap",
            "sessions_20261221T113000.123Z_7.mcap",
            "session_20261221T113000.123Z_7.csv",
            "session_20261221T113000.123Z_7x.mcap",
        ] {
            assert_eq!(parse_set_name(bad, "session"), None, "{bad}");
        }
        // A stem with underscores of its own still parses.
        assert!(parse_set_name("my_run_20261221T113000.123Z_0.mcap", "my_run").is_some());
    }

    #[test]
    fn cap_without_split_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let policy = SplitPolicy {
            max_total_bytes: Some(1 << 20),
            ..SplitPolicy::default()
        };
        let e = RecordingSet::create(
            &dir.path().join("s.mcap"),
            FileTemplate::default(),
            policy,
            0,
        )
        .unwrap_err();
        assert!(e.to_string().contains("needs a split"), "{e}");
    }

    #[test]
    fn split_by_time_and_cap_keep_the_newest_files() {
        let dir = tempfile::tempdir().unwrap();
        // A file of an unrelated name and a crash leftover of the set: never touched.
        std::fs::write(dir.path().join("s_notes.mcap"), b"x").unwrap();
        let leftover = dir.path().join("s_19700101T000000.000Z_0.mcap.partial");
        std::fs::write(&leftover, vec![0u8; 4096]).unwrap();
        let template = FileTemplate {
            metadata: vec![(
                "contactd_session".into(),
                BTreeMap::from([("k".to_owned(), "v".to_owned())]),
            )],
            attachments: vec![Attachment {
                name: "contactd.toml".into(),
                media_type: "application/toml".into(),
                data: b"[record]\n".to_vec(),
            }],
            ..FileTemplate::default()
        };
        let policy = SplitPolicy {
            every_ns: Some(1_000_000_000),
            bytes: None,
            max_total_bytes: Some(80_000),
        };
        let t0 = 1_767_225_600_000_000_000u64;
        let mut set =
            RecordingSet::create(&dir.path().join("s.mcap"), template, policy, t0).unwrap();
        let mut removed = Vec::new();
        for i in 0..6000u64 {
            let log = t0 + i * 1_000_000;
            if set.due(log) {
                let r = set.rotate(log);
                assert!(r.error.is_none(), "{:?}", r.error);
                removed.extend(r.removed);
            }
            let w = [i as f64 * 1e-3, 1.0, 2.0, 3.0, 4.0, 5.0];
            set.writer()
                .unwrap()
                .write_wrench(log, i * 1_000_000, &w)
                .unwrap();
        }
        let (files, err) = set.finish();
        assert!(err.is_none());
        assert_eq!(files.len(), 6, "{files:?}");
        assert_eq!(
            files[1].file_name().unwrap().to_str().unwrap(),
            "s_20260101T000001.000Z_1.mcap"
        );
        assert!(!removed.is_empty());
        // Oldest first, and only files of this set.
        assert_eq!(removed[0], files[0]);
        assert!(leftover.exists() && dir.path().join("s_notes.mcap").exists());
        let mut total = 0;
        let mut samples = 0;
        for f in files.iter().filter(|f| f.exists()) {
            total += std::fs::metadata(f).unwrap().len();
            let (run, rep) = crate::mcap::read_mcap(f).unwrap();
            assert!(!rep.truncated, "{rep:?}");
            samples += run.len();
        }
        // Each file holds one second (~36 KB). The cap held when the last file was opened;
        // that file grew by one second since.
        assert!(total <= 80_000 + 40_000, "{total}");
        assert!(files.iter().filter(|f| f.exists()).count() >= 2);
        assert_eq!(samples + removed.len() * 1000, 6000);
    }
}
