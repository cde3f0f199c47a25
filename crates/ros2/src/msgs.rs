//! Encoders (and decoders, for tests and tools) of the messages contactd publishes to ROS 2:
//! `geometry_msgs/msg/WrenchStamped` and our `contactd_msgs/msg/ContactState`
//! (`ros2/contactd_msgs/msg/ContactState.msg` is the definition; `docs/ros2.md` the byte layout).
//!
//! Encoders write into a caller's reusable `Vec<u8>`: once it has grown to the largest message
//! they allocate nothing (the daemon publishes at 1 kHz).

use crate::cdr::{CdrError, CdrReader, CdrWriter, Header, Time};

/// `ContactState.FRI_STATE_*` / `FRI_QUALITY_*` / `FLAG_*` / `NO_DECISION`: the constants of
/// the `.msg`, the same numbers as `contactd-fri`'s `FriState`/`FriQuality` wire values and the
/// subscriber protocol's flag bits (a test in `contactd-tests` holds them together).
pub mod contact_state {
    /// FRI state: no active interface.
    pub const FRI_STATE_OFF: u8 = 0;
    /// FRI state: monitor mode.
    pub const FRI_STATE_MON: u8 = 1;
    /// FRI state: command mode.
    pub const FRI_STATE_CMD: u8 = 2;
    /// FRI quality: commanding not allowed.
    pub const FRI_QUALITY_UNACCEPTABLE: u8 = 0;
    /// FRI quality: bad.
    pub const FRI_QUALITY_BAD: u8 = 1;
    /// FRI quality: ok.
    pub const FRI_QUALITY_OK: u8 = 2;
    /// FRI quality: perfect.
    pub const FRI_QUALITY_PERFECT: u8 = 3;
    /// `decision` / `decision_filtered` when there is none.
    pub const NO_DECISION: u8 = 255;
    /// Synthesised for a measurement the controller's counter says was lost.
    pub const FLAG_GAP_FILLED: u32 = 1;
    /// The controller is considered lost (watchdog).
    pub const FLAG_CONTROLLER_LOST: u32 = 2;
    /// The daemon runs without a model.
    pub const FLAG_NO_MODEL: u32 = 4;
    /// The wrench was not finite; the classifier skipped it.
    pub const FLAG_INVALID_WRENCH: u32 = 8;
    /// A new controller session was taken up.
    pub const FLAG_CONTROLLER_RESTARTED: u32 = 16;
    /// The controller fell back from command to monitor mode.
    pub const FLAG_FALLBACK_TO_MON: u32 = 32;
    /// A ring between daemon threads overflowed before this sample.
    pub const FLAG_RING_OVERFLOW: u32 = 64;
    /// Unlike every trained phase (novelty below the model's threshold).
    pub const FLAG_UNKNOWN_CONTACT: u32 = 128;
}

/// `geometry_msgs/msg/WrenchStamped`: `w` is Fx Fy Fz (N) Tx Ty Tz (N m).
pub fn encode_wrench_stamped(buf: &mut Vec<u8>, stamp: Time, frame_id: &str, w: &[f64; 6]) {
    let mut c = CdrWriter::new(buf);
    c.header_parts(stamp, frame_id);
    for &v in w {
        c.f64(v);
    }
}

/// The inverse of [`encode_wrench_stamped`].
///
/// # Errors
/// [`CdrError`] for a truncated or foreign payload.
pub fn decode_wrench_stamped(data: &[u8]) -> Result<(Header, [f64; 6]), CdrError> {
    let mut c = CdrReader::new(data)?;
    let h = c.header()?;
    let mut w = [0.0; 6];
    for v in &mut w {
        *v = c.f64()?;
    }
    Ok((h, w))
}

/// One `contactd_msgs/msg/ContactState` as the encoder takes it (borrowed: nothing is copied).
/// The field meanings are the comments of `ContactState.msg`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ContactState<'a> {
    /// CLOCK_REALTIME when the measurement was received.
    pub stamp: Time,
    /// The robot's name.
    pub frame_id: &'a str,
    /// The daemon's sequence number.
    pub seq: u64,
    /// The controller's send sequence counter.
    pub fri_seq: u16,
    /// `FRI_STATE_*`.
    pub fri_state: u8,
    /// `FRI_QUALITY_*`.
    pub fri_quality: u8,
    /// The controller's timestamp, s.
    pub fri_timestamp: f32,
    /// `FLAG_*` bits.
    pub flags: u32,
    /// Whether the classifier produced an output.
    pub valid: bool,
    /// `FLAG_UNKNOWN_CONTACT` as a bool.
    pub unknown: bool,
    /// Raw decision, index into `phases`, or `NO_DECISION`.
    pub decision: u8,
    /// Filtered decision, index into `phases`, or `NO_DECISION`.
    pub decision_filtered: u8,
    /// Best minus second log-likelihood (raw), nats.
    pub margin: f64,
    /// The same for the filtered posterior (log scale).
    pub margin_filtered: f64,
    /// The best phase's log-likelihood, nats (NaN when not valid).
    pub novelty: f64,
    /// Phase names, in model order.
    pub phases: &'a [String],
    /// Per-phase log-likelihood.
    pub log_likelihood: &'a [f64],
    /// Per-phase posterior (raw).
    pub posterior: &'a [f64],
    /// Per-phase posterior (temporally filtered).
    pub posterior_filtered: &'a [f64],
    /// The measured wrench: Fx Fy Fz (N) Tx Ty Tz (N m).
    pub wrench: [f64; 6],
}

impl ContactState<'_> {
    /// The name of a decision (`""` for `NO_DECISION` or an index past `phases`).
    pub fn phase_name(&self, decision: u8) -> &str {
        self.phases
            .get(usize::from(decision))
            .map_or("", String::as_str)
    }
}

/// `contactd_msgs/msg/ContactState`; `phase` and `phase_filtered` are taken from `phases`.
pub fn encode_contact_state(buf: &mut Vec<u8>, m: &ContactState<'_>) {
    let mut c = CdrWriter::new(buf);
    c.header_parts(m.stamp, m.frame_id);
    c.u64(m.seq);
    c.u16(m.fri_seq);
    c.u8(m.fri_state);
    c.u8(m.fri_quality);
    c.f32(m.fri_timestamp);
    c.u32(m.flags);
    c.bool(m.valid);
    c.bool(m.unknown);
    c.u8(m.decision);
    c.u8(m.decision_filtered);
    c.f64(m.margin);
    c.f64(m.margin_filtered);
    c.f64(m.novelty);
    c.string(m.phase_name(m.decision));
    c.string(m.phase_name(m.decision_filtered));
    c.string_seq(m.phases);
    c.f64_seq(m.log_likelihood);
    c.f64_seq(m.posterior);
    c.f64_seq(m.posterior_filtered);
    for &v in &m.wrench {
        c.f64(v);
    }
}

/// A decoded `ContactState` (owned).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ContactStateOwned {
    /// `header`.
    pub header: Header,
    /// `seq`.
    pub seq: u64,
    /// `fri_seq`.
    pub fri_seq: u16,
    /// `fri_state`.
    pub fri_state: u8,
    /// `fri_quality`.
    pub fri_quality: u8,
    /// `fri_timestamp`.
    pub fri_timestamp: f32,
    /// `flags`.
    pub flags: u32,
    /// `valid`.
    pub valid: bool,
    /// `unknown`.
    pub unknown: bool,
    /// `decision`.
    pub decision: u8,
    /// `decision_filtered`.
    pub decision_filtered: u8,
    /// `margin`.
    pub margin: f64,
    /// `margin_filtered`.
    pub margin_filtered: f64,
    /// `novelty`.
    pub novelty: f64,
    /// `phase`.
    pub phase: String,
    /// `phase_filtered`.
    pub phase_filtered: String,
    /// `phases`.
    pub phases: Vec<String>,
    /// `log_likelihood`.
    pub log_likelihood: Vec<f64>,
    /// `posterior`.
    pub posterior: Vec<f64>,
    /// `posterior_filtered`.
    pub posterior_filtered: Vec<f64>,
    /// `wrench` (force xyz, torque xyz).
    pub wrench: [f64; 6],
}

/// The inverse of [`encode_contact_state`].
///
/// # Errors
/// [`CdrError`] for a truncated or foreign payload, or bytes after the last field.
pub fn decode_contact_state(data: &[u8]) -> Result<ContactStateOwned, CdrError> {
    let mut c = CdrReader::new(data)?;
    let mut m = ContactStateOwned {
        header: c.header()?,
        seq: c.u64()?,
        fri_seq: c.u16()?,
        fri_state: c.u8()?,
        fri_quality: c.u8()?,
        fri_timestamp: c.f32()?,
        flags: c.u32()?,
        valid: c.bool()?,
        unknown: c.bool()?,
        decision: c.u8()?,
        decision_filtered: c.u8()?,
        margin: c.f64()?,
        margin_filtered: c.f64()?,
        novelty: c.f64()?,
        phase: c.string()?,
        phase_filtered: c.string()?,
        phases: c.string_seq()?,
        ..ContactStateOwned::default()
    };
    c.f64_seq(&mut m.log_likelihood)?;
    c.f64_seq(&mut m.posterior)?;
    c.f64_seq(&mut m.posterior_filtered)?;
    for v in &mut m.wrench {
        *v = c.f64()?;
    }
    c.finish()?;
    Ok(m)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn phases() -> Vec<String> {
        ["free", "contact", "insert"]
            .iter()
            .map(|s| s.to_string())
            .collect()
    }

    fn sample(phases: &[String]) -> ContactState<'_> {
        ContactState {
            stamp: Time {
                sec: 1_767_225_600,
                nanosec: 5,
            },
            frame_id: "lwr",
            seq: 42,
            fri_seq: 7,
            fri_state: contact_state::FRI_STATE_CMD,
            fri_quality: contact_state::FRI_QUALITY_PERFECT,
            fri_timestamp: 12.5,
            flags: contact_state::FLAG_UNKNOWN_CONTACT,
            valid: true,
            unknown: true,
            decision: 1,
            decision_filtered: 2,
            margin: 0.5,
            margin_filtered: f64::INFINITY,
            novelty: -3.25,
            phases,
            log_likelihood: &[-1.0, f64::NEG_INFINITY, -2.0],
            posterior: &[0.25, 0.5, 0.25],
            posterior_filtered: &[0.0, 0.0, 1.0],
            wrench: [1.0, 2.0, 3.0, 0.1, 0.2, 0.3],
        }
    }

    #[test]
    fn wrench_stamped_layout() {
        let mut buf = Vec::new();
        encode_wrench_stamped(
            &mut buf,
            Time { sec: 1, nanosec: 2 },
            "ab",
            &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0],
        );
        // sec 4 + nanosec 4 + len 4 + "ab\0" 3 = 15, padded to 16, then 48 bytes of f64.
        assert_eq!(&buf[..4], &[0, 1, 0, 0]);
        assert_eq!(&buf[12..16], &3u32.to_le_bytes());
        assert_eq!(&buf[16..19], b"ab\0");
        assert_eq!(buf.len(), 4 + 16 + 48);
        let (h, w) = decode_wrench_stamped(&buf).unwrap();
        assert_eq!((h.sec, h.nanosec, h.frame_id.as_str()), (1, 2, "ab"));
        assert_eq!(w, [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        for n in 0..buf.len() {
            assert!(decode_wrench_stamped(&buf[..n]).is_err(), "len {n}");
        }
    }

    #[test]
    fn contact_state_round_trips_and_has_the_documented_offsets() {
        let p = phases();
        let m = sample(&p);
        let mut buf = Vec::new();
        encode_contact_state(&mut buf, &m);
        // docs/ros2.md: with frame_id "lwr" (len 4) the header ends at body byte 16.
        let body = &buf[4..];
        assert_eq!(&body[8..12], &4u32.to_le_bytes());
        assert_eq!(&body[12..16], b"lwr\0");
        assert_eq!(&body[16..24], &42u64.to_le_bytes());
        assert_eq!(&body[24..26], &7u16.to_le_bytes());
        assert_eq!(body[26..28], [2, 3]);
        assert_eq!(&body[28..32], &12.5f32.to_le_bytes());
        assert_eq!(&body[32..36], &128u32.to_le_bytes());
        assert_eq!(body[36..40], [1, 1, 1, 2]);
        assert_eq!(&body[40..48], &0.5f64.to_le_bytes());
        assert_eq!(&body[56..64], &(-3.25f64).to_le_bytes());
        assert_eq!(&body[64..68], &8u32.to_le_bytes());
        assert_eq!(&body[68..76], b"contact\0");
        let d = decode_contact_state(&buf).unwrap();
        assert_eq!(d.header.frame_id, "lwr");
        assert_eq!(
            (d.seq, d.fri_seq, d.fri_state, d.fri_quality),
            (42, 7, 2, 3)
        );
        assert_eq!(
            (d.phase.as_str(), d.phase_filtered.as_str()),
            ("contact", "insert")
        );
        assert_eq!(d.phases, p);
        assert_eq!(d.log_likelihood, m.log_likelihood);
        assert_eq!(d.posterior_filtered, m.posterior_filtered);
        assert_eq!(d.margin_filtered, f64::INFINITY);
        assert_eq!(d.wrench, m.wrench);
        for n in 0..buf.len() {
            assert!(decode_contact_state(&buf[..n]).is_err(), "len {n}");
        }
    }

    #[test]
    fn no_decision_names_no_phase() {
        let p = phases();
        let mut m = sample(&p);
        m.decision = contact_state::NO_DECISION;
        m.valid = false;
        let mut buf = Vec::new();
        encode_contact_state(&mut buf, &m);
        assert_eq!(decode_contact_state(&buf).unwrap().phase, "");
    }

    #[test]
    fn warm_buffer_is_reused_without_growing() {
        let p = phases();
        let m = sample(&p);
        let mut buf = Vec::new();
        encode_contact_state(&mut buf, &m);
        let (cap, ptr) = (buf.capacity(), buf.as_ptr());
        for _ in 0..100 {
            encode_contact_state(&mut buf, &m);
            encode_wrench_stamped(&mut buf, m.stamp, m.frame_id, &m.wrench);
        }
        assert_eq!((buf.capacity(), buf.as_ptr()), (cap, ptr));
    }
}
