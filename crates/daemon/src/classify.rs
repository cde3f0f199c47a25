//! The classifier thread: FRI ring → online classifier → publisher ring + recorder ring.
//!
//! Contract: every sample popped becomes exactly one [`ClassifiedSample`] with the next daemon
//! sequence number, in order. Before classifying a measurement whose controller counter jumped
//! (`missing_before > 0`) the filter is advanced over the missing cycles by prediction only
//! ([`OnlineClassifier::skip`]) and the sample is flagged `GAP_FILLED`, so decisions stay
//! aligned with controller time across losses. A `CONTROLLER_LOST` marker is passed on without
//! touching the filter; a `CONTROLLER_RESTARTED` sample resets it (a new session is a new run).
//! Without a model every output has `valid = false` and the `NO_MODEL` flag. A valid output
//! the model calls unknown (novelty below its threshold) gets `UNKNOWN_CONTACT` and is counted.
//!
//! With a behaviour prior ([`LivePrior`]) every measurement then goes through
//! `PriorPredictor::step` on the controller's own clock (`fri_timestamp`: a replay at N× speed
//! or lost datagrams keep the prior's time-since-contact axis right). Gap-filled samples,
//! lost-controller markers and invalid wrenches get `prior.valid = false` without touching the
//! predictor; a `CONTROLLER_RESTARTED` sample resets it first. The prior never runs on the FRI
//! thread.
//!
//! A full downstream
//! ring drops that sample for that consumer only, counts it and flags the next one it gets
//! `RING_OVERFLOW`. The thread sleeps until the FRI thread unparks it (after a push while a
//! consumer waits for live samples or the ring is half full, for a lost-controller marker, and
//! when it hangs up: `crate::wake`) or its backstop [`PARK`] runs out, takes everything in the
//! ring at once, and wakes the publisher once per
//! batch; it ends when the FRI side has hung up and the ring is empty, and then wakes the
//! recorder so it ends too.

use std::sync::Arc;
use std::sync::atomic::Ordering::Relaxed;
use std::time::Duration;

use contactd_classifier::{OnlineClassifier, Output};
use contactd_prior::{PriorOutput, PriorPredictor};

use crate::clock;
use crate::sample::{ClassifiedSample, WrenchSample, flags};
use crate::telemetry::Telemetry;

/// Longest park between ring checks. While a consumer waits for live samples the FRI thread
/// unparks this thread after every push (an unpark that comes before the park is kept as a
/// token, `std::thread::park`, so none is missed) and this is a backstop only; while nobody
/// does, this is how often the ring is drained in one batch (`crate::wake`). A short timeout
/// here was ~2000 wake-ups per second without work (issue 20).
pub const PARK: Duration = Duration::from_millis(100);

/// The behaviour prior as the classifier thread runs it: the predictor and the material code
/// it is asked about (fixed for the session).
#[derive(Debug)]
pub struct LivePrior {
    /// The allocation-free predictor.
    pub predictor: PriorPredictor,
    /// Index of the configured material in the model's material list.
    pub material_code: u8,
}

/// Flags that make a sample unusable for the prior.
const PRIOR_SKIP: u32 = flags::CONTROLLER_LOST | flags::GAP_FILLED | flags::INVALID_WRENCH;

/// The classifier thread's state.
#[derive(Debug)]
pub struct ClassifyLoop {
    /// Samples from the FRI thread.
    pub rx: rtrb::Consumer<WrenchSample>,
    /// To the publisher (if any).
    pub to_publish: Option<rtrb::Producer<ClassifiedSample>>,
    /// To the recorder (if any).
    pub to_record: Option<rtrb::Producer<ClassifiedSample>>,
    /// Decisions to the flight recorder (with a model and `blackbox.enabled`).
    pub to_blackbox: Option<crate::blackbox::DecisionTap>,
    /// Further consumers of every sample (Zenoh, Foxglove), each with its own ring.
    pub taps: Vec<crate::tap::OutputTap>,
    /// Wakes the publisher after pushing (it otherwise drains on its own tick).
    pub publish_notify: Option<crate::publish::PublishNotifier>,
    /// The recorder thread, woken when its ring is half full and once when this thread ends
    /// (it otherwise sleeps a flush interval at a time).
    pub record_wake: Option<std::thread::Thread>,
    /// The classifier, when a model is loaded.
    pub classifier: Option<OnlineClassifier>,
    /// The behaviour prior, when one is loaded (set after [`ClassifyLoop::new`]).
    pub prior: Option<LivePrior>,
    /// Shared counters.
    pub telemetry: Arc<Telemetry>,
    seq: u64,
    publish_overflow: bool,
    record_overflow: bool,
}

impl ClassifyLoop {
    /// Builds the loop; nothing runs until [`ClassifyLoop::run`].
    pub fn new(
        rx: rtrb::Consumer<WrenchSample>,
        to_publish: Option<rtrb::Producer<ClassifiedSample>>,
        to_record: Option<rtrb::Producer<ClassifiedSample>>,
        classifier: Option<OnlineClassifier>,
        telemetry: Arc<Telemetry>,
    ) -> ClassifyLoop {
        ClassifyLoop {
            rx,
            to_publish,
            to_record,
            to_blackbox: None,
            taps: Vec::new(),
            publish_notify: None,
            record_wake: None,
            classifier,
            prior: None,
            telemetry,
            seq: 0,
            publish_overflow: false,
            record_overflow: false,
        }
    }

    /// Classifies one sample (no allocation).
    pub fn classify(&mut self, s: &WrenchSample) -> ClassifiedSample {
        let mut out = Output::default();
        let mut fl = s.flags;
        let p = &self.telemetry.pipe;
        if fl & flags::CONTROLLER_RESTARTED != 0
            && let Some(c) = self.classifier.as_mut()
        {
            c.reset();
        }
        if fl & flags::CONTROLLER_LOST == 0 {
            if s.missing_before > 0 {
                fl |= flags::GAP_FILLED;
                p.gap_filled.fetch_add(1, Relaxed);
                if let Some(c) = self.classifier.as_mut() {
                    c.skip(s.missing_before);
                }
            }
            let w = s.wrench.map(f64::from);
            if !w.iter().all(|v| v.is_finite()) {
                fl |= flags::INVALID_WRENCH;
                p.invalid_wrench.fetch_add(1, Relaxed);
            }
            match self.classifier.as_mut() {
                Some(c) => c.step(&w, &mut out),
                None => fl |= flags::NO_MODEL,
            }
            if out.valid && s.truth_phase > 0 {
                p.truth_scored.fetch_add(1, Relaxed);
                let truth = s.truth_phase as u32;
                if u32::from(out.decision) + 1 == truth {
                    p.truth_match.fetch_add(1, Relaxed);
                }
                if u32::from(out.decision_filtered) + 1 == truth {
                    p.truth_match_filtered.fetch_add(1, Relaxed);
                }
            }
        } else if self.classifier.is_none() {
            fl |= flags::NO_MODEL;
        }
        out.valid &= fl & flags::INVALID_WRENCH == 0;
        if out.valid && out.unknown {
            fl |= flags::UNKNOWN_CONTACT;
            p.unknown_contact.fetch_add(1, Relaxed);
        }
        let prior = self.prior.as_mut().map(|lp| {
            if fl & flags::CONTROLLER_RESTARTED != 0 {
                lp.predictor.reset();
            }
            let mut po = PriorOutput::default();
            if fl & PRIOR_SKIP == 0 {
                let w = s.wrench.map(f64::from);
                lp.predictor
                    .step(f64::from(s.fri_timestamp), lp.material_code, &w, &mut po);
                if po.valid {
                    p.prior_valid.fetch_add(1, Relaxed);
                }
            }
            po
        });
        self.seq += 1;
        p.classified.fetch_add(1, Relaxed);
        ClassifiedSample {
            seq: self.seq,
            sample: *s,
            output: out,
            flags: fl,
            prior,
            classified_mono_ns: clock::mono_ns(),
        }
    }

    /// Pops and forwards everything available; returns how many samples it handled.
    pub fn drain(&mut self) -> usize {
        let mut n = 0;
        while let Ok(s) = self.rx.pop() {
            let c = self.classify(&s);
            let p = &self.telemetry.pipe;
            if let Some(tx) = self.to_publish.as_mut() {
                let mut c2 = c;
                if self.publish_overflow {
                    c2.flags |= flags::RING_OVERFLOW;
                }
                self.publish_overflow = tx.push(c2).is_err();
                if self.publish_overflow {
                    p.publish_ring_drops.fetch_add(1, Relaxed);
                }
            }
            if let Some(tx) = self.to_record.as_mut() {
                let mut c2 = c;
                if self.record_overflow {
                    c2.flags |= flags::RING_OVERFLOW;
                }
                self.record_overflow = tx.push(c2).is_err();
                if self.record_overflow {
                    p.record_ring_drops.fetch_add(1, Relaxed);
                }
            }
            if let Some(tx) = self.to_blackbox.as_mut()
                && c.flags & flags::CONTROLLER_LOST == 0
            {
                tx.push(crate::blackbox::DecisionRecord::of(&c));
            }
            for t in &mut self.taps {
                t.push(&c, &self.telemetry);
            }
            n += 1;
        }
        for t in &mut self.taps {
            t.end_batch();
        }
        if n > 0
            && let Some(p) = &self.publish_notify
        {
            p.notify();
        }
        // The recorder sleeps a whole flush interval; a small ring (rt.ring_capacity) at a high
        // rate could fill meanwhile, so wake it early once the ring is half full.
        if n > 0
            && let (Some(tx), Some(t)) = (self.to_record.as_ref(), self.record_wake.as_ref())
            && tx.slots() < tx.buffer().capacity() / 2
        {
            t.unpark();
        }
        n
    }

    /// Runs until the FRI thread has dropped its producer and the ring is drained.
    pub fn run(mut self) -> crate::threads::Ended {
        loop {
            let n = self.drain();
            if n == 0 {
                if self.rx.is_abandoned() && self.rx.is_empty() {
                    break;
                }
                std::thread::park_timeout(PARK);
            }
        }
        // Dropping the producers here tells the publisher and recorder the stream ended.
        let record_wake = self.record_wake.take();
        drop(self);
        if let Some(t) = record_wake {
            t.unpark();
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use contactd_fri::wire::{FriQuality, FriState};

    fn sample(seq: u16, missing: u32, fl: u32, truth: i32) -> WrenchSample {
        WrenchSample {
            fri_seq: seq,
            fri_timestamp: 0.0,
            recv_realtime_ns: 0,
            recv_mono_ns: 0,
            reply_mono_ns: 0,
            wrench: [0.0, 0.0, -1.0, 0.0, 0.0, 0.0],
            state: FriState::Mon,
            quality: FriQuality::Perfect,
            truth_phase: truth,
            missing_before: missing,
            flags: fl,
        }
    }

    #[test]
    fn no_model_flags_every_sample_and_numbers_them() {
        let (mut tx, rx) = rtrb::RingBuffer::new(16);
        let (ptx, mut prx) = rtrb::RingBuffer::new(2);
        let t = Arc::new(Telemetry::new(
            [""; crate::telemetry::REJECT_SLOTS],
            false,
            false,
        ));
        let mut l = ClassifyLoop::new(rx, Some(ptx), None, None, t.clone());
        tx.push(sample(1, 0, 0, 1)).unwrap();
        tx.push(sample(4, 2, 0, 1)).unwrap();
        tx.push(sample(4, 0, flags::CONTROLLER_LOST, 0)).unwrap();
        tx.push(sample(5, 0, 0, 1)).unwrap();
        assert_eq!(l.drain(), 4);
        let a = prx.pop().unwrap();
        let b = prx.pop().unwrap();
        assert!(prx.pop().is_err(), "ring of 2 keeps 2");
        assert_eq!((a.seq, b.seq), (1, 2));
        assert!(!a.output.valid && a.flags & flags::NO_MODEL != 0);
        assert!(a.prior.is_none(), "no prior loaded: no prior output");
        assert!(b.flags & flags::GAP_FILLED != 0);
        assert_eq!(t.pipe.publish_ring_drops.load(Relaxed), 2);
        assert_eq!(t.pipe.gap_filled.load(Relaxed), 1);
        // The next sample after drops carries RING_OVERFLOW.
        tx.push(sample(6, 0, 0, 1)).unwrap();
        l.drain();
        let c = prx.pop().unwrap();
        assert_eq!(c.seq, 5);
        assert!(c.flags & flags::RING_OVERFLOW != 0);
    }

    /// The recorder sleeps a flush interval at a time; a half-full ring wakes it early so a
    /// small ring cannot overflow meanwhile.
    #[test]
    fn a_half_full_record_ring_wakes_the_recorder() {
        let (mut tx, rx) = rtrb::RingBuffer::new(16);
        let (rtx, rrx) = rtrb::RingBuffer::new(8);
        let t = Arc::new(Telemetry::new(
            [""; crate::telemetry::REJECT_SLOTS],
            false,
            false,
        ));
        // One park: a spurious return could only make this pass wrongly, never fail.
        let recorder = crate::threads::spawn_named("test-recorder", std::thread::park).unwrap();
        let mut l = ClassifyLoop::new(rx, None, Some(rtx), None, t);
        l.record_wake = Some(recorder.thread().clone());
        for k in 0..5 {
            tx.push(sample(k, 0, 0, 1)).unwrap();
        }
        assert_eq!(l.drain(), 5);
        // Joins only because drain unparked it (5 of 8 slots taken): it would hang otherwise.
        recorder.join().unwrap();
        assert_eq!(rrx.slots(), 5);
    }

    #[test]
    fn prior_skips_unusable_samples_without_touching_its_state_and_resets_on_restart() {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/models/prior.json");
        let loaded = crate::load::prior(&path, Some("SHORE30")).unwrap();
        assert_eq!(loaded.material, "shore30");
        let code = loaded.live.material_code;
        let mut reference = loaded.live.predictor.clone();
        let (_tx, rx) = rtrb::RingBuffer::new(4);
        let t = Arc::new(Telemetry::new(
            [""; crate::telemetry::REJECT_SLOTS],
            false,
            false,
        ));
        let mut l = ClassifyLoop::new(rx, None, None, None, t.clone());
        l.prior = Some(loaded.live);
        let (mut valid, mut skipped) = (0u64, 0);
        for i in 0..400u16 {
            let mut s = sample(i, 0, 0, 0);
            s.fri_timestamp = f32::from(i) * 0.01;
            s.wrench = [-f32::from(i) * 0.01, 0.2, 9.0, 0.0, 0.0, 0.0];
            let skip = match i % 50 {
                10 => {
                    s.missing_before = 2;
                    true
                }
                20 => {
                    s.flags = flags::CONTROLLER_LOST;
                    true
                }
                30 => {
                    s.wrench[1] = f32::NAN;
                    true
                }
                _ => false,
            };
            let p = l.classify(&s).prior.expect("a prior is loaded");
            if skip {
                skipped += 1;
                assert!(!p.valid, "sample {i} must not use the prior");
            } else {
                // The loop's predictor saw exactly the usable samples: same output as a
                // reference fed only those.
                let mut want = PriorOutput::default();
                reference.step(
                    f64::from(s.fri_timestamp),
                    code,
                    &s.wrench.map(f64::from),
                    &mut want,
                );
                assert_eq!(p, want, "sample {i}");
                valid += u64::from(p.valid);
            }
        }
        assert_eq!(skipped, 24);
        assert!(valid > 350, "{valid} valid");
        assert_eq!(t.pipe.prior_valid.load(Relaxed), valid);
        // Still in contact: the next sample continues the contact ...
        let mut s = sample(400, 0, 0, 0);
        s.fri_timestamp = 4.0;
        s.wrench = [0.0, 0.0, 9.0, 0.0, 0.0, 0.0];
        let p = l.classify(&s).prior.unwrap();
        assert!(p.valid && !p.onset && p.time_since_contact_s > 3.9);
        // ... but a controller restart starts a new contact, even with time running on.
        s.flags = flags::CONTROLLER_RESTARTED;
        s.fri_timestamp = 4.01;
        let p = l.classify(&s).prior.unwrap();
        assert!(p.valid && p.onset && p.time_since_contact_s == 0.0, "{p:?}");
    }

    /// A model with a novelty threshold: a valid output below it is flagged UNKNOWN_CONTACT and
    /// counted; an invalid wrench never is, whatever the threshold; without a threshold nothing
    /// is unknown.
    #[test]
    fn unknown_contact_is_flagged_and_counted_for_valid_outputs_only() {
        use contactd_classifier::Model;
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../config/models/shore30.json");
        let model = Model::load(&path).unwrap();
        let with = |th: Option<f64>| {
            let mut parts = model.parts().clone();
            parts.confidence.novelty_threshold = th;
            OnlineClassifier::new(&Model::from_parts(parts).unwrap())
        };
        let telemetry = || {
            Arc::new(Telemetry::new(
                [""; crate::telemetry::REJECT_SLOTS],
                true,
                false,
            ))
        };
        // Above any log-likelihood: every valid output is unknown.
        let t = telemetry();
        let (_tx, rx) = rtrb::RingBuffer::new(4);
        let mut l = ClassifyLoop::new(rx, None, None, Some(with(Some(1e9))), t.clone());
        let mut s = sample(1, 0, 0, 0);
        s.wrench = [0.1, -0.2, 9.0, 0.01, 0.0, 0.0];
        let c = l.classify(&s);
        assert!(c.output.valid && c.output.unknown);
        assert!(c.flags & flags::UNKNOWN_CONTACT != 0);
        let mut bad = sample(2, 0, 0, 0);
        bad.wrench[0] = f32::INFINITY;
        let c = l.classify(&bad);
        assert!(!c.output.valid && c.flags & flags::UNKNOWN_CONTACT == 0);
        assert_eq!(t.pipe.unknown_contact.load(Relaxed), 1);
        assert_eq!(t.snapshot().classifier.unknown_contact, 1);
        // The published novelty is the classifier's, and only for valid outputs.
        let s3 = sample(3, 0, 0, 0);
        let c = l.classify(&s3);
        let wire = crate::publish::to_wire(&c);
        assert!(wire.unknown());
        assert_eq!(wire.novelty, Some(c.output.novelty));
        let best = c.output.log_likelihood[..5]
            .iter()
            .copied()
            .fold(f64::NEG_INFINITY, f64::max);
        assert_eq!(
            c.output.novelty, best,
            "novelty is the best log-likelihood (what binary subscribers derive)"
        );
        assert_eq!(crate::publish::to_wire(&l.classify(&bad)).novelty, None);
        // No threshold: never unknown.
        let t = telemetry();
        let (_tx, rx) = rtrb::RingBuffer::new(4);
        let mut l = ClassifyLoop::new(rx, None, None, Some(with(None)), t.clone());
        let c = l.classify(&s);
        assert!(c.output.valid && c.flags & flags::UNKNOWN_CONTACT == 0);
        assert_eq!(t.pipe.unknown_contact.load(Relaxed), 0);
    }

    #[test]
    fn non_finite_wrench_is_flagged_invalid() {
        let (_tx, rx) = rtrb::RingBuffer::new(4);
        let t = Arc::new(Telemetry::new(
            [""; crate::telemetry::REJECT_SLOTS],
            false,
            false,
        ));
        let mut l = ClassifyLoop::new(rx, None, None, None, t.clone());
        let mut s = sample(1, 0, 0, 0);
        s.wrench[2] = f32::NAN;
        let c = l.classify(&s);
        assert!(c.flags & flags::INVALID_WRENCH != 0);
        assert!(!c.output.valid);
        assert_eq!(t.pipe.invalid_wrench.load(Relaxed), 1);
    }
}
