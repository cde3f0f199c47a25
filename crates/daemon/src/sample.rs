//! The two value types that cross the daemon's rings.
//!
//! Both are `Copy` and fixed-size, so pushing them through `rtrb` never allocates. A
//! [`WrenchSample`] is what the real-time thread knows right after answering a measurement; a
//! [`ClassifiedSample`] is that plus the classifier's output, as the publisher and recorder see
//! it (plus the behaviour prior's output when a prior is loaded). Flags (see [`flags`]) are bit sets that travel unchanged onto the subscriber wire.

use contactd_classifier::Output;
use contactd_fri::wire::{FriQuality, FriState};
use contactd_prior::PriorOutput;

/// Per-sample flag bits (of [`WrenchSample::flags`] and [`ClassifiedSample::flags`]): the
/// subscriber protocol's own, so the daemon and its subscribers share one definition.
pub use contactd_subscriber::protocol::flags;

/// What the real-time thread pushes after replying to one measurement (or a lost-controller marker).
#[derive(Clone, Copy, Debug)]
pub struct WrenchSample {
    /// The controller's `sendSeqCount` of this measurement.
    pub fri_seq: u16,
    /// The controller's own timestamp (s).
    pub fri_timestamp: f32,
    /// `CLOCK_REALTIME` at receive (ns since the Unix epoch).
    pub recv_realtime_ns: u64,
    /// `CLOCK_MONOTONIC` at receive (ns).
    pub recv_mono_ns: u64,
    /// `CLOCK_MONOTONIC` right after the reply left (ns); 0 when no reply was sent.
    pub reply_mono_ns: u64,
    /// External TCP wrench, natural order Fx Fy Fz Tx Ty Tz (N, N m).
    pub wrench: [f32; 6],
    /// FRI state reported by the controller.
    pub state: FriState,
    /// FRI quality reported by the controller.
    pub quality: FriQuality,
    /// Ground-truth phase from the configured KRL int slot (0 = none).
    pub truth_phase: i32,
    /// Measurements the controller's counter says were lost before this one.
    pub missing_before: u32,
    /// [`flags`] bits.
    pub flags: u32,
}

/// A [`WrenchSample`] after the classifier thread, as published and recorded.
#[derive(Clone, Copy, Debug)]
pub struct ClassifiedSample {
    /// The daemon's own sequence: +1 per sample including gap fills and lost markers.
    pub seq: u64,
    /// The sample as the real-time thread produced it.
    pub sample: WrenchSample,
    /// Classifier output; `valid == false` when no model is loaded or the wrench was unusable.
    pub output: Output,
    /// [`flags`] bits (the sample's flags plus the classifier's).
    pub flags: u32,
    /// The behaviour prior's output; `None` when no prior is loaded. `valid == false` for
    /// samples the prior did not use (gap-filled, lost-controller markers, invalid wrench) and
    /// out of contact.
    pub prior: Option<PriorOutput>,
    /// `CLOCK_MONOTONIC` when classification finished (ns).
    pub classified_mono_ns: u64,
}
