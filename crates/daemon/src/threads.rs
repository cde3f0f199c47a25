//! The daemon's threads: the one function that starts one ([`spawn_named`], used only by the
//! `spawn_*` functions of `lib.rs` and by the publisher), and [`Threads`], which watches them.
//!
//! Contract: a thread that ends before shutdown was asked for has failed (every daemon thread
//! runs until it is told to stop or its input hangs up). [`Threads::poll`] reports each such
//! thread once (a `tracing::error!`, the `threads_failed` counter); an *essential* one (the FRI
//! and classifier threads) makes [`Threads::essential_failed`] true, which is the daemon's cue
//! to stop. The others (recorder, publisher, telemetry) do not stop FRI answers: the daemon
//! keeps answering the controller, and [`Threads::join_all`] reports them at shutdown so the
//! exit status says something went wrong.

use std::sync::atomic::Ordering::Relaxed;
use std::sync::atomic::{AtomicBool, AtomicU64};
use std::thread::JoinHandle;

/// Starts a named thread. The only thread spawn in the daemon (clippy's `disallowed_methods`
/// refuses `std::thread::spawn` and `Builder::spawn` everywhere else).
#[allow(clippy::disallowed_methods)]
pub(crate) fn spawn_named<T: Send + 'static>(
    name: &'static str,
    f: impl FnOnce() -> T + Send + 'static,
) -> std::io::Result<JoinHandle<T>> {
    std::thread::Builder::new().name(name.to_owned()).spawn(f)
}

/// What a watched thread reports when it ends: nothing, or why it failed.
pub(crate) type Ended = Result<(), String>;

/// One watched thread.
#[derive(Debug)]
struct Watched {
    name: &'static str,
    essential: bool,
    /// The thread; `None` once joined.
    handle: Option<JoinHandle<Ended>>,
    /// Already reported by [`Threads::poll`].
    reported: bool,
}

/// The daemon's threads, watched for an early end.
#[derive(Debug, Default)]
pub struct Threads {
    watched: Vec<Watched>,
    failed: AtomicBool,
}

impl Threads {
    /// Watches `handle`; `essential` threads stop the daemon when they fail.
    pub(crate) fn watch(&mut self, name: &'static str, essential: bool, handle: JoinHandle<Ended>) {
        self.watched.push(Watched {
            name,
            essential,
            handle: Some(handle),
            reported: false,
        });
    }

    /// Names of threads that ended on their own since the last call (each reported once);
    /// each is logged and counted in `failures`.
    pub fn poll(&mut self, failures: &AtomicU64) -> Vec<&'static str> {
        let mut out = Vec::new();
        for w in &mut self.watched {
            if !w.reported && w.handle.as_ref().is_some_and(JoinHandle::is_finished) {
                w.reported = true;
                failures.fetch_add(1, Relaxed);
                if w.essential {
                    self.failed.store(true, Relaxed);
                    tracing::error!(thread = w.name, "daemon thread stopped; the daemon stops");
                } else {
                    tracing::error!(
                        thread = w.name,
                        "daemon thread stopped; FRI answers go on, the exit status will say so"
                    );
                }
                out.push(w.name);
            }
        }
        out
    }

    /// True once an essential thread has been seen to fail.
    pub fn essential_failed(&self) -> bool {
        self.failed.load(Relaxed)
            || self
                .watched
                .iter()
                .any(|w| w.essential && w.handle.as_ref().is_some_and(JoinHandle::is_finished))
    }

    /// Joins `name` (if watched and not joined yet) and returns its failure, if any.
    pub(crate) fn join(&mut self, name: &str) -> Option<String> {
        let w = self.watched.iter_mut().find(|w| w.name == name)?;
        let h = w.handle.take()?;
        match h.join() {
            Ok(Ok(())) => None,
            Ok(Err(why)) => Some(format!("thread {name} failed: {why}")),
            Err(_) => Some(format!("thread {name} panicked")),
        }
    }

    /// Joins every thread not joined yet, in the order they were watched; returns the failures.
    pub(crate) fn join_all(&mut self) -> Vec<String> {
        let names: Vec<&'static str> = self.watched.iter().map(|w| w.name).collect();
        names.into_iter().filter_map(|n| self.join(n)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    fn wait_finished(t: &Threads, name: &str) {
        let w = t.watched.iter().find(|w| w.name == name).unwrap();
        while !w.handle.as_ref().unwrap().is_finished() {
            std::thread::park_timeout(Duration::from_millis(1));
        }
    }

    #[test]
    fn a_panicked_helper_is_reported_once_counted_and_does_not_stop_the_daemon() {
        let stop = std::sync::Arc::new(AtomicBool::new(false));
        let mut t = Threads::default();
        let s = stop.clone();
        t.watch(
            "fri",
            true,
            spawn_named("t-fri", move || {
                while !s.load(Relaxed) {
                    std::thread::park_timeout(Duration::from_millis(1));
                }
                Ok(())
            })
            .unwrap(),
        );
        t.watch(
            "record",
            false,
            spawn_named("t-record", || -> Ended { panic!("disk on fire") }).unwrap(),
        );
        wait_finished(&t, "record");
        let failures = AtomicU64::new(0);
        assert_eq!(t.poll(&failures), vec!["record"]);
        assert!(t.poll(&failures).is_empty(), "reported once");
        assert_eq!(failures.load(Relaxed), 1);
        assert!(
            !t.essential_failed(),
            "a recorder failure must not stop FRI answers"
        );
        stop.store(true, Relaxed);
        assert_eq!(t.join_all(), vec!["thread record panicked".to_owned()]);
    }

    #[test]
    fn an_essential_thread_that_ends_stops_the_daemon() {
        let mut t = Threads::default();
        t.watch(
            "classify",
            true,
            spawn_named("t-classify", || -> Ended { Err("ring gone".into()) }).unwrap(),
        );
        wait_finished(&t, "classify");
        assert!(t.essential_failed());
        let failures = AtomicU64::new(0);
        assert_eq!(t.poll(&failures), vec!["classify"]);
        assert_eq!(
            t.join_all(),
            vec!["thread classify failed: ring gone".to_owned()]
        );
    }
}
