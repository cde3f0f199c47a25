//! Wire formats of the subscriber protocol, version 1 (`docs/subscriber-protocol.md` is the spec).
//!
//! Contracts:
//! - Sans-IO: nothing here opens a socket or reads a clock.
//! - Every parser takes any byte slice and returns a typed error naming the field, its offset
//!   and the offending value; no parser panics (pinned by proptests).
//! - Every emitter writes into the caller's buffer and never allocates
//!   ([`SampleRepr::emit`] needs exactly [`SAMPLE_LEN`] bytes, [`SampleRepr::emit_prior`]
//!   exactly [`SAMPLE_PRIOR_LEN`]; the control emitters say how many bytes they need and
//!   return the length written).
//! - The behaviour prior travels only where a client asked for it: SUBSCRIBE encoding 2 selects
//!   kind `0x11` SAMPLE_PRIOR (the v1 SAMPLE layout + a 64-byte prior block), and JSON samples
//!   carry a `"prior"` object when the daemon has a prior loaded (v1 JSON readers ignore unknown
//!   keys). v1 binary subscribers see exactly the bytes they always did.
//!   The JSON writer appends to a caller-owned `Vec`, so it allocates only while that `Vec`
//!   grows to its working size.
//! - Multi-byte integers and floats are little-endian.
//!
//! Shapes follow smoltcp: a `field` module names every byte range, [`Packet`] is a checked
//! view over a buffer (getters for `AsRef`, setters for `AsMut`), and the `*Repr` types carry
//! the meaningful values with `parse`/`emit`.
//!
//! ```
//! use contactd_subscriber::protocol::{SampleRepr, SAMPLE_LEN};
//! let mut s = SampleRepr::default();
//! s.seq = 42;
//! s.n_phases = 2;
//! s.decision = 1;
//! let mut buf = [0u8; SAMPLE_LEN];
//! s.emit(&mut buf);
//! assert_eq!(SampleRepr::parse(&buf).unwrap(), s);
//! ```

use std::fmt;

/// The four bytes every datagram of this protocol starts with.
pub const MAGIC: [u8; 4] = *b"CDSP";
/// The protocol version this module speaks.
pub const VERSION: u8 = 1;
/// Most phases a sample carries (the classifier's `MAX_PHASES`).
pub const MAX_PHASES: usize = 8;
/// Longest phase name an ACK carries, in bytes; longer names are cut at a char boundary.
pub const MAX_PHASE_NAME_LEN: usize = 48;
/// Minimum size of a SUBSCRIBE datagram. Padding to it guarantees the ACK (at most
/// [`ACK_MAX_LEN`] bytes) is never larger than the request.
pub const SUBSCRIBE_MIN_LEN: usize = 512;
/// Minimum size of RENEW, UNSUBSCRIBE and STATUS datagrams (fits every NAK and a short ACK).
pub const CONTROL_MIN_LEN: usize = 32;
/// The decision byte meaning "no decision" (no model, invalid wrench).
pub const NO_DECISION: u8 = 0xFF;

/// Byte ranges of every field, in wire order.
mod field {
    use core::ops::Range;
    pub(super) const MAGIC: Range<usize> = 0..4;
    pub(super) const VERSION: usize = 4;
    pub(super) const KIND: usize = 5;
    pub(super) const RESERVED: Range<usize> = 6..8;
    pub(super) const PREFIX_END: usize = RESERVED.end;

    // Control messages (requests and replies).
    pub(super) const REQUEST_ID: Range<usize> = 8..12;
    pub(super) const CONTROL_HEADER_END: usize = REQUEST_ID.end;

    // SUBSCRIBE body.
    pub(super) const SUB_ENCODING: usize = 12;
    pub(super) const SUB_FILTER: usize = 13;
    pub(super) const SUB_DECIMATION: Range<usize> = 14..16;
    pub(super) const SUB_LEASE_MS: Range<usize> = 16..20;
    pub(super) const SUB_OPTIONS: usize = 20;
    pub(super) const SUB_END: usize = SUB_OPTIONS + 1;

    // RENEW / UNSUBSCRIBE body.
    pub(super) const LEASE_ID: Range<usize> = 12..20;
    pub(super) const LEASE_REQ_END: usize = LEASE_ID.end;

    // ACK body.
    pub(super) const ACK_LEASE_ID: Range<usize> = 12..20;
    pub(super) const ACK_LEASE_MS: Range<usize> = 20..24;
    pub(super) const ACK_DECIMATION: Range<usize> = 24..26;
    pub(super) const ACK_ENCODING: usize = 26;
    pub(super) const ACK_N_PHASES: usize = 27;
    pub(super) const ACK_NAMES: usize = 28;

    // NAK body.
    pub(super) const NAK_REASON: usize = 12;
    pub(super) const NAK_RESERVED: Range<usize> = 13..16;
    pub(super) const NAK_DETAIL: Range<usize> = 16..20;
    pub(super) const NAK_END: usize = NAK_DETAIL.end;

    // SAMPLE body.
    pub(super) const SEQ: Range<usize> = 8..16;
    pub(super) const RECV_REALTIME_NS: Range<usize> = 16..24;
    pub(super) const FRI_TIMESTAMP: Range<usize> = 24..28;
    pub(super) const FRI_SEQ: Range<usize> = 28..30;
    pub(super) const FRI_STATE: usize = 30;
    pub(super) const FRI_QUALITY: usize = 31;
    pub(super) const FLAGS: Range<usize> = 32..36;
    pub(super) const TRUTH_PHASE: Range<usize> = 36..40;
    pub(super) const N_PHASES: usize = 40;
    pub(super) const DECISION: usize = 41;
    pub(super) const DECISION_FILTERED: usize = 42;
    pub(super) const VALID: usize = 43;
    pub(super) const MISSING_BEFORE: Range<usize> = 44..48;
    pub(super) const MARGIN: Range<usize> = 48..56;
    pub(super) const MARGIN_FILTERED: Range<usize> = 56..64;
    pub(super) const LOG_LIKELIHOOD: Range<usize> = 64..128;
    pub(super) const POSTERIOR: Range<usize> = 128..192;
    pub(super) const POSTERIOR_FILTERED: Range<usize> = 192..256;

    // SAMPLE_PRIOR: the SAMPLE body, then the prior block.
    pub(super) const PRIOR_EXPECTED_WRENCH: Range<usize> = 256..280;
    pub(super) const PRIOR_EXPECTED_STD: Range<usize> = 280..304;
    pub(super) const PRIOR_DEVIATION: Range<usize> = 304..308;
    pub(super) const PRIOR_TIME_SINCE_CONTACT: Range<usize> = 308..312;
    pub(super) const PRIOR_FLAGS: Range<usize> = 312..316;
    pub(super) const PRIOR_RESERVED: Range<usize> = 316..320;
}

/// Size of a RENEW/UNSUBSCRIBE body before padding.
const LEASE_REQ_LEN: usize = field::LEASE_REQ_END;
/// Size of every NAK.
pub const NAK_LEN: usize = field::NAK_END;
/// Size of an ACK without phase names (the answer to RENEW and UNSUBSCRIBE).
pub const ACK_MIN_LEN: usize = field::ACK_NAMES;
/// Largest possible ACK: all phases with names of the maximum length.
pub const ACK_MAX_LEN: usize = field::ACK_NAMES + MAX_PHASES * (1 + MAX_PHASE_NAME_LEN);
/// Size of every binary SAMPLE datagram.
pub const SAMPLE_LEN: usize = field::POSTERIOR_FILTERED.end;
/// Size of every SAMPLE_PRIOR datagram (encoding 2): the SAMPLE plus the 64-byte prior block.
pub const SAMPLE_PRIOR_LEN: usize = field::PRIOR_RESERVED.end;
const _: () = assert!(SAMPLE_PRIOR_LEN == SAMPLE_LEN + 64);
/// Offset at which a STATUS_REPLY's JSON text starts.
pub const STATUS_REPLY_HEADER_LEN: usize = field::CONTROL_HEADER_END;

// The padding rule only works if every reply fits in the request that caused it.
const _: () = assert!(ACK_MAX_LEN <= SUBSCRIBE_MIN_LEN);
const _: () = assert!(ACK_MIN_LEN <= CONTROL_MIN_LEN && NAK_LEN <= CONTROL_MIN_LEN);
const _: () = assert!(field::SUB_END <= SUBSCRIBE_MIN_LEN && LEASE_REQ_LEN <= CONTROL_MIN_LEN);

/// Wire flag bits of a SAMPLE (identical to the daemon's `daemon::sample::flags`).
pub mod flags {
    /// The sample was synthesised for a measurement the controller's counter says was lost.
    pub const GAP_FILLED: u32 = 1;
    /// No measurement for the watchdog's cycles: the controller is considered lost.
    pub const CONTROLLER_LOST: u32 = 2;
    /// The daemon runs without a model: no contact state.
    pub const NO_MODEL: u32 = 4;
    /// The wrench was not finite; the classifier skipped it.
    pub const INVALID_WRENCH: u32 = 8;
    /// A new controller session (counters restarted) was taken up.
    pub const CONTROLLER_RESTARTED: u32 = 16;
    /// The controller fell back from command to monitor mode.
    pub const FALLBACK_TO_MON: u32 = 32;
    /// A ring between daemon threads overflowed before this sample; samples were dropped.
    pub const RING_OVERFLOW: u32 = 64;
    /// The wrench is unlike every phase the model was trained on (its novelty is below the
    /// model's threshold): a jam, a collision, a lost peg, a sensor fault. The decisions still
    /// name the nearest phase.
    pub const UNKNOWN_CONTACT: u32 = 128;

    /// Every defined bit with its name, in bit order.
    pub const NAMES: [(u32, &str); 8] = [
        (GAP_FILLED, "gap_filled"),
        (CONTROLLER_LOST, "controller_lost"),
        (NO_MODEL, "no_model"),
        (INVALID_WRENCH, "invalid_wrench"),
        (CONTROLLER_RESTARTED, "controller_restarted"),
        (FALLBACK_TO_MON, "fallback_to_mon"),
        (RING_OVERFLOW, "ring_overflow"),
        (UNKNOWN_CONTACT, "unknown_contact"),
    ];

    /// The names of the bits set in `bits` (unknown bits are left out).
    pub fn names(bits: u32) -> impl Iterator<Item = &'static str> {
        NAMES
            .iter()
            .filter(move |(b, _)| bits & b != 0)
            .map(|(_, n)| *n)
    }
}

/// Bits of the prior block's `prior_flags` (SAMPLE_PRIOR offset 312; JSON `prior.flags`).
pub mod prior_flags {
    /// The expected wrench, its std and the deviation hold a prediction.
    pub const VALID: u32 = 1;
    /// The prior's onset detector considers the tool in contact.
    pub const IN_CONTACT: u32 = 2;
    /// Contact began with this sample.
    pub const ONSET: u32 = 4;
    /// Past the longest training contact of the material: the prior extrapolates.
    pub const BEYOND_HORIZON: u32 = 8;
    /// The daemon has no prior loaded (the block carries no information).
    pub const NO_PRIOR: u32 = 16;

    /// Every defined bit with its name, in bit order.
    pub const NAMES: [(u32, &str); 5] = [
        (VALID, "valid"),
        (IN_CONTACT, "in_contact"),
        (ONSET, "onset"),
        (BEYOND_HORIZON, "beyond_horizon"),
        (NO_PRIOR, "no_prior"),
    ];

    /// The names of the bits set in `bits` (unknown bits are left out).
    pub fn names(bits: u32) -> impl Iterator<Item = &'static str> {
        NAMES
            .iter()
            .filter(move |(b, _)| bits & b != 0)
            .map(|(_, n)| *n)
    }
}

/// Message kinds (byte 5 of every datagram).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Kind {
    /// Client → daemon: start a lease.
    Subscribe,
    /// Client → daemon: extend (and, the first time, confirm) a lease.
    Renew,
    /// Client → daemon: end a lease.
    Unsubscribe,
    /// Client → daemon: ask for the daemon's status JSON.
    Status,
    /// Daemon → client: a binary per-sample message.
    Sample,
    /// Daemon → client: a binary per-sample message with the prior block (encoding 2).
    SamplePrior,
    /// Daemon → client: a link-health record (binary; only to leases that asked for health).
    Health,
    /// Daemon → client: a request was accepted.
    Ack,
    /// Daemon → client: a request was refused.
    Nak,
    /// Daemon → client: the status JSON.
    StatusReply,
    /// Any other value, kept so it can be counted and logged.
    Unknown(u8),
}

impl From<u8> for Kind {
    fn from(v: u8) -> Kind {
        match v {
            0x01 => Kind::Subscribe,
            0x02 => Kind::Renew,
            0x03 => Kind::Unsubscribe,
            0x04 => Kind::Status,
            0x10 => Kind::Sample,
            0x11 => Kind::SamplePrior,
            0x12 => Kind::Health,
            0x81 => Kind::Ack,
            0x82 => Kind::Nak,
            0x84 => Kind::StatusReply,
            other => Kind::Unknown(other),
        }
    }
}

impl From<Kind> for u8 {
    fn from(k: Kind) -> u8 {
        match k {
            Kind::Subscribe => 0x01,
            Kind::Renew => 0x02,
            Kind::Unsubscribe => 0x03,
            Kind::Status => 0x04,
            Kind::Sample => 0x10,
            Kind::SamplePrior => 0x11,
            Kind::Health => 0x12,
            Kind::Ack => 0x81,
            Kind::Nak => 0x82,
            Kind::StatusReply => 0x84,
            Kind::Unknown(v) => v,
        }
    }
}

impl Kind {
    /// Whether a daemon may answer this kind with a NAK. Replies, samples and kinds in the
    /// reply range (0x80..) are never answered, so two daemons cannot ping-pong.
    pub fn is_request_range(self) -> bool {
        u8::from(self) < 0x10
    }
}

/// Per-sample message encodings a subscriber can ask for.
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, Hash, Default, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "snake_case")]
pub enum Encoding {
    /// Fixed-layout little-endian [`SAMPLE_LEN`]-byte datagrams.
    #[default]
    Binary,
    /// One JSON object per datagram (with a `"prior"` object when a prior is loaded).
    Json,
    /// Fixed-layout [`SAMPLE_PRIOR_LEN`]-byte datagrams: the binary SAMPLE plus the prior block.
    BinaryPrior,
}

impl Encoding {
    /// Number of encodings (for per-encoding buffers).
    pub const COUNT: usize = 3;
    /// Index of this encoding in per-encoding arrays.
    pub fn index(self) -> usize {
        match self {
            Encoding::Binary => 0,
            Encoding::Json => 1,
            Encoding::BinaryPrior => 2,
        }
    }
    /// The wire code.
    pub fn code(self) -> u8 {
        self.index() as u8
    }
    /// The encoding for a wire code, if defined.
    pub fn from_code(v: u8) -> Option<Encoding> {
        match v {
            0 => Some(Encoding::Binary),
            1 => Some(Encoding::Json),
            2 => Some(Encoding::BinaryPrior),
            _ => None,
        }
    }
}

impl fmt::Display for Encoding {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Encoding::Binary => "binary",
            Encoding::Json => "json",
            Encoding::BinaryPrior => "binary_prior",
        })
    }
}

/// The SUBSCRIBE encoding byte meaning "the daemon's default encoding".
pub const ENCODING_DEFAULT: u8 = 0xFF;

/// FRI interface state as carried on the wire (unknown codes survive a round trip).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub enum WireState {
    /// FRI OFF (0).
    Off,
    /// FRI MON (1).
    #[default]
    Mon,
    /// FRI CMD (2).
    Cmd,
    /// Any other code.
    Unknown(u8),
}

impl WireState {
    /// The wire code.
    pub fn code(self) -> u8 {
        match self {
            WireState::Off => 0,
            WireState::Mon => 1,
            WireState::Cmd => 2,
            WireState::Unknown(v) => v,
        }
    }
    /// The state for a wire code.
    pub fn from_code(v: u8) -> WireState {
        match v {
            0 => WireState::Off,
            1 => WireState::Mon,
            2 => WireState::Cmd,
            v => WireState::Unknown(v),
        }
    }
    /// Upper-case name as in the FRI manual (`UNKNOWN` for other codes).
    pub fn name(self) -> &'static str {
        match self {
            WireState::Off => "OFF",
            WireState::Mon => "MON",
            WireState::Cmd => "CMD",
            WireState::Unknown(_) => "UNKNOWN",
        }
    }
}

/// FRI connection quality as carried on the wire (unknown codes survive a round trip).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub enum WireQuality {
    /// UNACCEPTABLE (0).
    Unacceptable,
    /// BAD (1).
    Bad,
    /// OK (2).
    Ok,
    /// PERFECT (3).
    #[default]
    Perfect,
    /// Any other code.
    Unknown(u8),
}

impl WireQuality {
    /// The wire code.
    pub fn code(self) -> u8 {
        match self {
            WireQuality::Unacceptable => 0,
            WireQuality::Bad => 1,
            WireQuality::Ok => 2,
            WireQuality::Perfect => 3,
            WireQuality::Unknown(v) => v,
        }
    }
    /// The quality for a wire code.
    pub fn from_code(v: u8) -> WireQuality {
        match v {
            0 => WireQuality::Unacceptable,
            1 => WireQuality::Bad,
            2 => WireQuality::Ok,
            3 => WireQuality::Perfect,
            v => WireQuality::Unknown(v),
        }
    }
    /// Upper-case name as in the FRI manual (`UNKNOWN` for other codes).
    pub fn name(self) -> &'static str {
        match self {
            WireQuality::Unacceptable => "UNACCEPTABLE",
            WireQuality::Bad => "BAD",
            WireQuality::Ok => "OK",
            WireQuality::Perfect => "PERFECT",
            WireQuality::Unknown(_) => "UNKNOWN",
        }
    }
}

/// Why a NAK was sent (byte 12 of a NAK).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum NakReason {
    /// The source address is outside `publish.allow`.
    NotAllowed,
    /// `publish.max_subscribers` leases are held; detail = the limit.
    Full,
    /// RENEW/UNSUBSCRIBE named a lease this source does not hold (expired, replaced, never held).
    UnknownLease,
    /// A field value is not supported; detail = the field's byte offset.
    BadValue,
    /// The request is shorter than its kind's minimum; detail = the minimum.
    TooShort,
    /// The STATUS answer would be larger than the request; detail = the needed request size.
    ReplyTooLarge,
    /// The header's version is not spoken here; detail = the supported version.
    UnsupportedVersion,
    /// The kind is in the request range but not defined; detail = the kind byte.
    UnknownKind,
    /// Any other code (a newer daemon), kept for logging.
    Unknown(u8),
}

impl NakReason {
    /// The wire code.
    pub fn code(self) -> u8 {
        match self {
            NakReason::NotAllowed => 1,
            NakReason::Full => 2,
            NakReason::UnknownLease => 3,
            NakReason::BadValue => 4,
            NakReason::TooShort => 5,
            NakReason::ReplyTooLarge => 6,
            NakReason::UnsupportedVersion => 7,
            NakReason::UnknownKind => 8,
            NakReason::Unknown(v) => v,
        }
    }
    /// The reason for a wire code.
    pub fn from_code(v: u8) -> NakReason {
        match v {
            1 => NakReason::NotAllowed,
            2 => NakReason::Full,
            3 => NakReason::UnknownLease,
            4 => NakReason::BadValue,
            5 => NakReason::TooShort,
            6 => NakReason::ReplyTooLarge,
            7 => NakReason::UnsupportedVersion,
            8 => NakReason::UnknownKind,
            v => NakReason::Unknown(v),
        }
    }
    /// Snake-case name used in stats and logs.
    pub fn name(self) -> &'static str {
        match self {
            NakReason::NotAllowed => "not_allowed",
            NakReason::Full => "full",
            NakReason::UnknownLease => "unknown_lease",
            NakReason::BadValue => "bad_value",
            NakReason::TooShort => "too_short",
            NakReason::ReplyTooLarge => "reply_too_large",
            NakReason::UnsupportedVersion => "unsupported_version",
            NakReason::UnknownKind => "unknown_kind",
            NakReason::Unknown(_) => "unknown",
        }
    }
    /// Every defined reason, for per-reason counters.
    pub const ALL: [NakReason; 8] = [
        NakReason::NotAllowed,
        NakReason::Full,
        NakReason::UnknownLease,
        NakReason::BadValue,
        NakReason::TooShort,
        NakReason::ReplyTooLarge,
        NakReason::UnsupportedVersion,
        NakReason::UnknownKind,
    ];
    /// Index into [`NakReason::ALL`] (Unknown maps past the end).
    pub fn index(self) -> usize {
        (self.code() as usize).wrapping_sub(1).min(Self::ALL.len())
    }
}

impl fmt::Display for NakReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            NakReason::Unknown(v) => write!(f, "unknown reason {v}"),
            r => f.write_str(r.name()),
        }
    }
}

/// Why a datagram could not be parsed (counted by [`ParseError::kind`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ParseError {
    /// The datagram is shorter than the header or fixed part of its kind.
    Truncated {
        /// What was being read.
        what: &'static str,
        /// Bytes needed.
        expected: usize,
        /// Bytes present.
        got: usize,
    },
    /// Bytes 0..4 are not `CDSP`.
    Magic {
        /// The four bytes found.
        got: [u8; 4],
    },
    /// Byte 4 is not a version this module speaks.
    Version {
        /// The version byte found.
        got: u8,
    },
    /// Byte 5 is not the kind expected here.
    Kind {
        /// The kind byte found.
        got: u8,
        /// What the parser accepts.
        expected: &'static str,
    },
    /// A request is shorter than its kind's padded minimum.
    Padding {
        /// The request kind.
        what: &'static str,
        /// Its minimum size.
        min: usize,
        /// The size received.
        got: usize,
    },
    /// A field holds a value that is not defined.
    Field {
        /// Field name.
        field: &'static str,
        /// Byte offset of the field.
        offset: usize,
        /// The value found (widened).
        value: u64,
    },
    /// A text field is not UTF-8 or JSON is not a valid sample.
    Text {
        /// Field name.
        field: &'static str,
        /// Byte offset (for JSON: the column reported by the parser).
        offset: usize,
        /// What is wrong.
        problem: &'static str,
    },
}

impl fmt::Display for ParseError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ParseError::Truncated {
                what,
                expected,
                got,
            } => write!(
                f,
                "datagram too short: {what} needs {expected} bytes, got {got}"
            ),
            ParseError::Magic { got } => {
                write!(
                    f,
                    "bad magic at offset 0: expected \"CDSP\", got {got:02x?}"
                )
            }
            ParseError::Version { got } => write!(
                f,
                "unsupported version at offset 4: expected {VERSION}, got {got}"
            ),
            ParseError::Kind { got, expected } => write!(
                f,
                "unexpected message kind 0x{got:02x} at offset 5 (expected {expected})"
            ),
            ParseError::Padding { what, min, got } => {
                write!(
                    f,
                    "{what} must be padded to at least {min} bytes, got {got}"
                )
            }
            ParseError::Field {
                field,
                offset,
                value,
            } => write!(f, "bad {field} at offset {offset}: value {value}"),
            ParseError::Text {
                field,
                offset,
                problem,
            } => write!(f, "bad {field} at offset {offset}: {problem}"),
        }
    }
}

impl std::error::Error for ParseError {}

/// Coarse reasons for malformed-datagram counters.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum MalformedKind {
    /// [`ParseError::Truncated`].
    Truncated,
    /// [`ParseError::Magic`].
    Magic,
    /// [`ParseError::Version`].
    Version,
    /// [`ParseError::Kind`].
    Kind,
    /// [`ParseError::Padding`].
    Padding,
    /// [`ParseError::Field`].
    Field,
    /// [`ParseError::Text`].
    Text,
}

impl MalformedKind {
    /// Every kind, for per-kind counters.
    pub const ALL: [MalformedKind; 7] = [
        MalformedKind::Truncated,
        MalformedKind::Magic,
        MalformedKind::Version,
        MalformedKind::Kind,
        MalformedKind::Padding,
        MalformedKind::Field,
        MalformedKind::Text,
    ];
    /// Index into [`MalformedKind::ALL`].
    pub fn index(self) -> usize {
        self as usize
    }
    /// Snake-case name used in stats.
    pub fn name(self) -> &'static str {
        match self {
            MalformedKind::Truncated => "truncated",
            MalformedKind::Magic => "magic",
            MalformedKind::Version => "version",
            MalformedKind::Kind => "kind",
            MalformedKind::Padding => "padding",
            MalformedKind::Field => "field",
            MalformedKind::Text => "text",
        }
    }
}

impl ParseError {
    /// The counter this error is recorded under.
    pub fn kind(&self) -> MalformedKind {
        match self {
            ParseError::Truncated { .. } => MalformedKind::Truncated,
            ParseError::Magic { .. } => MalformedKind::Magic,
            ParseError::Version { .. } => MalformedKind::Version,
            ParseError::Kind { .. } => MalformedKind::Kind,
            ParseError::Padding { .. } => MalformedKind::Padding,
            ParseError::Field { .. } => MalformedKind::Field,
            ParseError::Text { .. } => MalformedKind::Text,
        }
    }
}

/// Error of an emitter whose buffer is too small.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct EmitError {
    /// What was being written.
    pub what: &'static str,
    /// Bytes needed.
    pub needed: usize,
    /// Bytes available.
    pub have: usize,
}

impl fmt::Display for EmitError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "buffer too small for {}: need {} bytes, have {}",
            self.what, self.needed, self.have
        )
    }
}

impl std::error::Error for EmitError {}

pub(crate) fn le_u16(b: &[u8]) -> u16 {
    u16::from_le_bytes([b[0], b[1]])
}
pub(crate) fn le_u32(b: &[u8]) -> u32 {
    u32::from_le_bytes([b[0], b[1], b[2], b[3]])
}
pub(crate) fn le_u64(b: &[u8]) -> u64 {
    let mut a = [0u8; 8];
    a.copy_from_slice(&b[..8]);
    u64::from_le_bytes(a)
}
fn le_f64s(b: &[u8]) -> [f64; MAX_PHASES] {
    let mut out = [0.0; MAX_PHASES];
    for (o, c) in out.iter_mut().zip(b.chunks_exact(8)) {
        *o = f64::from_bits(le_u64(c));
    }
    out
}
fn put_f64s(b: &mut [u8], v: &[f64; MAX_PHASES]) {
    for (c, x) in b.chunks_exact_mut(8).zip(v) {
        c.copy_from_slice(&x.to_le_bytes());
    }
}

/// A read view over any datagram of this protocol.
///
/// After [`Packet::new_checked`] succeeds (length ≥ 8, magic `CDSP`) the prefix accessors
/// never panic; body accessors are reached only through the `*Repr::parse` functions, which
/// check the length of their kind first.
#[derive(Debug, Clone, Copy)]
pub struct Packet<T: AsRef<[u8]>> {
    buf: T,
}

impl<T: AsRef<[u8]>> Packet<T> {
    /// Wraps `buf` after checking the length of the common prefix and the magic.
    ///
    /// # Errors
    /// [`ParseError::Truncated`] below 8 bytes, [`ParseError::Magic`] for other magic bytes.
    pub fn new_checked(buf: T) -> Result<Packet<T>, ParseError> {
        let b = buf.as_ref();
        if b.len() < field::PREFIX_END {
            return Err(ParseError::Truncated {
                what: "header",
                expected: field::PREFIX_END,
                got: b.len(),
            });
        }
        if b[field::MAGIC] != MAGIC {
            let mut got = [0u8; 4];
            got.copy_from_slice(&b[field::MAGIC]);
            return Err(ParseError::Magic { got });
        }
        Ok(Packet { buf })
    }
    /// Wraps `buf` without checks (for emission into a buffer you just sized).
    pub fn new_unchecked(buf: T) -> Packet<T> {
        Packet { buf }
    }
    /// The whole datagram.
    pub fn as_bytes(&self) -> &[u8] {
        self.buf.as_ref()
    }
    /// Total length.
    pub fn len(&self) -> usize {
        self.buf.as_ref().len()
    }
    /// Whether the buffer is empty (never true after `new_checked`).
    pub fn is_empty(&self) -> bool {
        self.buf.as_ref().is_empty()
    }
    /// Byte 4.
    pub fn version(&self) -> u8 {
        self.buf.as_ref()[field::VERSION]
    }
    /// Byte 5.
    pub fn kind(&self) -> Kind {
        Kind::from(self.buf.as_ref()[field::KIND])
    }
    /// The request id of a control message (bytes 8..12), if the datagram is that long.
    pub fn request_id(&self) -> Option<u32> {
        self.buf.as_ref().get(field::REQUEST_ID).map(le_u32)
    }
}

impl<T: AsRef<[u8]> + AsMut<[u8]>> Packet<T> {
    /// Writes magic, version, kind and zero reserved bytes.
    fn set_prefix(&mut self, kind: Kind) {
        let b = self.buf.as_mut();
        b[field::MAGIC].copy_from_slice(&MAGIC);
        b[field::VERSION] = VERSION;
        b[field::KIND] = kind.into();
        b[field::RESERVED].fill(0);
    }
    /// Writes the request id (bytes 8..12).
    fn set_request_id(&mut self, id: u32) {
        self.buf.as_mut()[field::REQUEST_ID].copy_from_slice(&id.to_le_bytes());
    }
}

/// SUBSCRIBE parameters.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SubscribeRepr {
    /// Requested encoding; `None` = the daemon's default (`publish.encoding`).
    pub encoding: Option<Encoding>,
    /// Phase filter code; v1 defines only 0 (none: every sample).
    pub filter: u8,
    /// Send every Nth sample (daemon seq multiple of N); 0 = the daemon's default.
    pub decimation: u16,
    /// Requested lease in ms; 0 = the daemon's default. The daemon clamps it.
    pub lease_ms: u32,
    /// [`subscribe_options`] bits (byte 20, formerly padding: 0 from older clients, ignored by
    /// older daemons). Unknown bits are ignored.
    pub options: u8,
}

/// Bits of the SUBSCRIBE `options` byte (offset 20).
pub mod subscribe_options {
    /// Also send this lease the link-health record (kind `0x12`, or JSON `"type":"health"`
    /// for JSON leases) once a second and when the warning level rises.
    pub const HEALTH: u8 = 1;
}

impl Default for SubscribeRepr {
    fn default() -> Self {
        SubscribeRepr {
            encoding: Some(Encoding::Binary),
            filter: 0,
            decimation: 1,
            lease_ms: 0,
            options: 0,
        }
    }
}

/// A client request.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RequestBody {
    /// Start a lease.
    Subscribe(SubscribeRepr),
    /// Extend (first time: confirm) a lease.
    Renew {
        /// The lease id from the ACK.
        lease_id: u64,
    },
    /// End a lease.
    Unsubscribe {
        /// The lease id from the ACK.
        lease_id: u64,
    },
    /// Ask for the status JSON.
    Status,
}

/// A client request with its id (echoed in the reply).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Request {
    /// Chosen by the client, echoed in the ACK/NAK/STATUS_REPLY.
    pub request_id: u32,
    /// What is asked.
    pub body: RequestBody,
}

impl Request {
    /// Parses a request datagram.
    ///
    /// # Errors
    /// A [`ParseError`] naming the field, offset and value. See [`RequestError::nak`] for
    /// which errors deserve a NAK.
    pub fn parse(buf: &[u8]) -> Result<Request, RequestError> {
        let pkt = Packet::new_checked(buf).map_err(RequestError::silent)?;
        let request_id = pkt
            .request_id()
            .ok_or(RequestError::silent(ParseError::Truncated {
                what: "control header",
                expected: field::CONTROL_HEADER_END,
                got: buf.len(),
            }))?;
        let kind = pkt.kind();
        if pkt.version() != VERSION {
            // Only requests are answered, so a foreign daemon's replies cannot start a loop.
            let nak = kind.is_request_range().then_some((
                request_id,
                NakReason::UnsupportedVersion,
                VERSION as u32,
            ));
            return Err(RequestError {
                error: ParseError::Version { got: pkt.version() },
                nak,
            });
        }
        let padded = |what: &'static str, min: usize| -> Result<(), RequestError> {
            if buf.len() < min {
                Err(RequestError {
                    error: ParseError::Padding {
                        what,
                        min,
                        got: buf.len(),
                    },
                    nak: Some((request_id, NakReason::TooShort, min as u32)),
                })
            } else {
                Ok(())
            }
        };
        let body = match kind {
            Kind::Subscribe => {
                padded("SUBSCRIBE", SUBSCRIBE_MIN_LEN)?;
                let enc = buf[field::SUB_ENCODING];
                let encoding = if enc == ENCODING_DEFAULT {
                    None
                } else {
                    Some(Encoding::from_code(enc).ok_or(RequestError {
                        error: ParseError::Field {
                            field: "encoding",
                            offset: field::SUB_ENCODING,
                            value: enc as u64,
                        },
                        nak: Some((request_id, NakReason::BadValue, field::SUB_ENCODING as u32)),
                    })?)
                };
                let filter = buf[field::SUB_FILTER];
                if filter != 0 {
                    return Err(RequestError {
                        error: ParseError::Field {
                            field: "filter",
                            offset: field::SUB_FILTER,
                            value: filter as u64,
                        },
                        nak: Some((request_id, NakReason::BadValue, field::SUB_FILTER as u32)),
                    });
                }
                RequestBody::Subscribe(SubscribeRepr {
                    encoding,
                    filter,
                    decimation: le_u16(&buf[field::SUB_DECIMATION]),
                    lease_ms: le_u32(&buf[field::SUB_LEASE_MS]),
                    options: buf[field::SUB_OPTIONS],
                })
            }
            Kind::Renew | Kind::Unsubscribe => {
                padded(
                    if kind == Kind::Renew {
                        "RENEW"
                    } else {
                        "UNSUBSCRIBE"
                    },
                    CONTROL_MIN_LEN,
                )?;
                let lease_id = le_u64(&buf[field::LEASE_ID]);
                if kind == Kind::Renew {
                    RequestBody::Renew { lease_id }
                } else {
                    RequestBody::Unsubscribe { lease_id }
                }
            }
            Kind::Status => {
                padded("STATUS", CONTROL_MIN_LEN)?;
                RequestBody::Status
            }
            other => {
                let code = u8::from(other);
                let nak = other.is_request_range().then_some((
                    request_id,
                    NakReason::UnknownKind,
                    code as u32,
                ));
                return Err(RequestError {
                    error: ParseError::Kind {
                        got: code,
                        expected: "a request (SUBSCRIBE, RENEW, UNSUBSCRIBE, STATUS)",
                    },
                    nak,
                });
            }
        };
        Ok(Request { request_id, body })
    }

    /// The size this request is padded to on emission.
    pub fn padded_len(&self) -> usize {
        match self.body {
            RequestBody::Subscribe(_) => SUBSCRIBE_MIN_LEN,
            _ => CONTROL_MIN_LEN,
        }
    }

    /// Writes the request, zero-padded to [`Request::padded_len`] (or to `pad_to` if larger,
    /// e.g. a STATUS request sized for a large answer). Returns the length written.
    ///
    /// # Errors
    /// [`EmitError`] if `buf` is shorter than the padded length.
    pub fn emit(&self, buf: &mut [u8], pad_to: usize) -> Result<usize, EmitError> {
        let len = self.padded_len().max(pad_to);
        if buf.len() < len {
            return Err(EmitError {
                what: "request",
                needed: len,
                have: buf.len(),
            });
        }
        let buf = &mut buf[..len];
        buf.fill(0);
        let mut pkt = Packet::new_unchecked(&mut *buf);
        let kind = match self.body {
            RequestBody::Subscribe(_) => Kind::Subscribe,
            RequestBody::Renew { .. } => Kind::Renew,
            RequestBody::Unsubscribe { .. } => Kind::Unsubscribe,
            RequestBody::Status => Kind::Status,
        };
        pkt.set_prefix(kind);
        pkt.set_request_id(self.request_id);
        match self.body {
            RequestBody::Subscribe(s) => {
                buf[field::SUB_ENCODING] = s.encoding.map_or(ENCODING_DEFAULT, Encoding::code);
                buf[field::SUB_FILTER] = s.filter;
                buf[field::SUB_DECIMATION].copy_from_slice(&s.decimation.to_le_bytes());
                buf[field::SUB_LEASE_MS].copy_from_slice(&s.lease_ms.to_le_bytes());
                buf[field::SUB_OPTIONS] = s.options;
            }
            RequestBody::Renew { lease_id } | RequestBody::Unsubscribe { lease_id } => {
                buf[field::LEASE_ID].copy_from_slice(&lease_id.to_le_bytes());
            }
            RequestBody::Status => {}
        }
        Ok(len)
    }
}

/// A request that could not be parsed, with the NAK it deserves (if any).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RequestError {
    /// What is wrong.
    pub error: ParseError,
    /// `(request_id, reason, detail)` when the header was a well-formed request of ours
    /// (then a NAK helps the sender); `None` for noise, which is ignored silently.
    pub nak: Option<(u32, NakReason, u32)>,
}

impl fmt::Display for RequestError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        self.error.fmt(f)
    }
}

impl std::error::Error for RequestError {}

impl RequestError {
    fn silent(error: ParseError) -> RequestError {
        RequestError { error, nak: None }
    }
    /// The NAK to send, if any (the caller still applies the amplification guard).
    pub fn nak(&self) -> Option<NakRepr> {
        self.nak.map(|(request_id, reason, detail)| NakRepr {
            request_id,
            reason,
            detail,
        })
    }
}

/// An ACK: the answer to an accepted SUBSCRIBE, RENEW or UNSUBSCRIBE.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct AckRepr<'a> {
    /// Echo of the request id.
    pub request_id: u32,
    /// The lease (64 random bits; never 0).
    pub lease_id: u64,
    /// Granted lease length in ms (0 in the answer to UNSUBSCRIBE).
    pub lease_ms: u32,
    /// Granted decimation.
    pub decimation: u16,
    /// Granted encoding.
    pub encoding: Encoding,
    /// Phase names, index = decision byte (only in the answer to SUBSCRIBE; empty otherwise).
    pub phases: PhaseNames<'a>,
}

/// Phase names as borrowed strings (emission) or as a parsed list (reception).
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum PhaseNames<'a> {
    /// Borrowed from the daemon's model.
    Borrowed(&'a [String]),
    /// Parsed from an ACK.
    Owned(Vec<String>),
}

impl PhaseNames<'_> {
    /// The names as string slices.
    pub fn iter(&self) -> impl Iterator<Item = &str> {
        let s: &[String] = match self {
            PhaseNames::Borrowed(b) => b,
            PhaseNames::Owned(o) => o,
        };
        s.iter().map(String::as_str)
    }
    /// Number of names.
    pub fn len(&self) -> usize {
        match self {
            PhaseNames::Borrowed(b) => b.len(),
            PhaseNames::Owned(o) => o.len(),
        }
    }
    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Owned copy of the names.
    pub fn to_vec(&self) -> Vec<String> {
        self.iter().map(str::to_owned).collect()
    }
}

/// `name` cut to at most [`MAX_PHASE_NAME_LEN`] bytes at a char boundary.
fn clip_name(name: &str) -> &str {
    if name.len() <= MAX_PHASE_NAME_LEN {
        return name;
    }
    let mut end = MAX_PHASE_NAME_LEN;
    while !name.is_char_boundary(end) {
        end -= 1;
    }
    &name[..end]
}

impl AckRepr<'_> {
    /// Bytes [`AckRepr::emit`] writes (at most [`ACK_MAX_LEN`]).
    pub fn len(&self) -> usize {
        ACK_MIN_LEN
            + self
                .phases
                .iter()
                .take(MAX_PHASES)
                .map(|n| 1 + clip_name(n).len())
                .sum::<usize>()
    }
    /// Always false (an ACK has a fixed part).
    pub fn is_empty(&self) -> bool {
        false
    }

    /// Writes the ACK; at most [`MAX_PHASES`] names, each clipped to [`MAX_PHASE_NAME_LEN`].
    ///
    /// # Errors
    /// [`EmitError`] if `buf` is shorter than [`AckRepr::len`].
    pub fn emit(&self, buf: &mut [u8]) -> Result<usize, EmitError> {
        let len = self.len();
        if buf.len() < len {
            return Err(EmitError {
                what: "ACK",
                needed: len,
                have: buf.len(),
            });
        }
        let mut pkt = Packet::new_unchecked(&mut *buf);
        pkt.set_prefix(Kind::Ack);
        pkt.set_request_id(self.request_id);
        buf[field::ACK_LEASE_ID].copy_from_slice(&self.lease_id.to_le_bytes());
        buf[field::ACK_LEASE_MS].copy_from_slice(&self.lease_ms.to_le_bytes());
        buf[field::ACK_DECIMATION].copy_from_slice(&self.decimation.to_le_bytes());
        buf[field::ACK_ENCODING] = self.encoding.code();
        let n = self.phases.len().min(MAX_PHASES);
        buf[field::ACK_N_PHASES] = n as u8;
        let mut at = field::ACK_NAMES;
        for name in self.phases.iter().take(MAX_PHASES) {
            let name = clip_name(name);
            buf[at] = name.len() as u8;
            buf[at + 1..at + 1 + name.len()].copy_from_slice(name.as_bytes());
            at += 1 + name.len();
        }
        Ok(at)
    }
}

impl AckRepr<'static> {
    /// Parses an ACK.
    ///
    /// # Errors
    /// [`ParseError`] naming the field and offset.
    pub fn parse(buf: &[u8]) -> Result<AckRepr<'static>, ParseError> {
        let pkt = Packet::new_checked(buf)?;
        check_reply(&pkt, Kind::Ack, "ACK")?;
        if buf.len() < ACK_MIN_LEN {
            return Err(ParseError::Truncated {
                what: "ACK",
                expected: ACK_MIN_LEN,
                got: buf.len(),
            });
        }
        let enc = buf[field::ACK_ENCODING];
        let encoding = Encoding::from_code(enc).ok_or(ParseError::Field {
            field: "encoding",
            offset: field::ACK_ENCODING,
            value: enc as u64,
        })?;
        let n = buf[field::ACK_N_PHASES] as usize;
        if n > MAX_PHASES {
            return Err(ParseError::Field {
                field: "n_phases",
                offset: field::ACK_N_PHASES,
                value: n as u64,
            });
        }
        let mut names = Vec::with_capacity(n);
        let mut at = field::ACK_NAMES;
        for _ in 0..n {
            let Some(&l) = buf.get(at) else {
                return Err(ParseError::Truncated {
                    what: "ACK phase name length",
                    expected: at + 1,
                    got: buf.len(),
                });
            };
            let end = at + 1 + l as usize;
            let Some(bytes) = buf.get(at + 1..end) else {
                return Err(ParseError::Truncated {
                    what: "ACK phase name",
                    expected: end,
                    got: buf.len(),
                });
            };
            let name = std::str::from_utf8(bytes).map_err(|_| ParseError::Text {
                field: "phase name",
                offset: at + 1,
                problem: "not UTF-8",
            })?;
            names.push(name.to_owned());
            at = end;
        }
        Ok(AckRepr {
            request_id: le_u32(&buf[field::REQUEST_ID]),
            lease_id: le_u64(&buf[field::ACK_LEASE_ID]),
            lease_ms: le_u32(&buf[field::ACK_LEASE_MS]),
            decimation: le_u16(&buf[field::ACK_DECIMATION]),
            encoding,
            phases: PhaseNames::Owned(names),
        })
    }
}

fn check_reply<T: AsRef<[u8]>>(
    pkt: &Packet<T>,
    kind: Kind,
    what: &'static str,
) -> Result<(), ParseError> {
    if pkt.version() != VERSION {
        return Err(ParseError::Version { got: pkt.version() });
    }
    if pkt.kind() != kind {
        return Err(ParseError::Kind {
            got: pkt.kind().into(),
            expected: what,
        });
    }
    if pkt.len() < field::CONTROL_HEADER_END {
        return Err(ParseError::Truncated {
            what,
            expected: field::CONTROL_HEADER_END,
            got: pkt.len(),
        });
    }
    Ok(())
}

/// A NAK: a refused request.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct NakRepr {
    /// Echo of the request id.
    pub request_id: u32,
    /// Why.
    pub reason: NakReason,
    /// Reason-specific number (see [`NakReason`]).
    pub detail: u32,
}

impl NakRepr {
    /// Writes the NAK ([`NAK_LEN`] bytes).
    ///
    /// # Errors
    /// [`EmitError`] if `buf` is shorter than [`NAK_LEN`].
    pub fn emit(&self, buf: &mut [u8]) -> Result<usize, EmitError> {
        if buf.len() < NAK_LEN {
            return Err(EmitError {
                what: "NAK",
                needed: NAK_LEN,
                have: buf.len(),
            });
        }
        let mut pkt = Packet::new_unchecked(&mut *buf);
        pkt.set_prefix(Kind::Nak);
        pkt.set_request_id(self.request_id);
        buf[field::NAK_REASON] = self.reason.code();
        buf[field::NAK_RESERVED].fill(0);
        buf[field::NAK_DETAIL].copy_from_slice(&self.detail.to_le_bytes());
        Ok(NAK_LEN)
    }

    /// Parses a NAK.
    ///
    /// # Errors
    /// [`ParseError`] naming the field and offset.
    pub fn parse(buf: &[u8]) -> Result<NakRepr, ParseError> {
        let pkt = Packet::new_checked(buf)?;
        check_reply(&pkt, Kind::Nak, "NAK")?;
        if buf.len() < NAK_LEN {
            return Err(ParseError::Truncated {
                what: "NAK",
                expected: NAK_LEN,
                got: buf.len(),
            });
        }
        Ok(NakRepr {
            request_id: le_u32(&buf[field::REQUEST_ID]),
            reason: NakReason::from_code(buf[field::NAK_REASON]),
            detail: le_u32(&buf[field::NAK_DETAIL]),
        })
    }
}

/// Writes a STATUS_REPLY header into `buf[..STATUS_REPLY_HEADER_LEN]`; the JSON follows.
///
/// # Errors
/// [`EmitError`] if `buf` is shorter than the header.
pub fn emit_status_header(request_id: u32, buf: &mut [u8]) -> Result<usize, EmitError> {
    if buf.len() < STATUS_REPLY_HEADER_LEN {
        return Err(EmitError {
            what: "STATUS_REPLY header",
            needed: STATUS_REPLY_HEADER_LEN,
            have: buf.len(),
        });
    }
    let mut pkt = Packet::new_unchecked(&mut *buf);
    pkt.set_prefix(Kind::StatusReply);
    pkt.set_request_id(request_id);
    Ok(STATUS_REPLY_HEADER_LEN)
}

/// Parses a STATUS_REPLY into `(request_id, json text)`.
///
/// # Errors
/// [`ParseError`] for a bad header or non-UTF-8 text.
pub fn parse_status_reply(buf: &[u8]) -> Result<(u32, &str), ParseError> {
    let pkt = Packet::new_checked(buf)?;
    check_reply(&pkt, Kind::StatusReply, "STATUS_REPLY")?;
    let text =
        std::str::from_utf8(&buf[STATUS_REPLY_HEADER_LEN..]).map_err(|e| ParseError::Text {
            field: "status JSON",
            offset: STATUS_REPLY_HEADER_LEN + e.valid_up_to(),
            problem: "not UTF-8",
        })?;
    Ok((le_u32(&buf[field::REQUEST_ID]), text))
}

/// The behaviour prior's output for one sample, as SAMPLE_PRIOR and JSON carry it.
///
/// Values are `f32` on the wire (the wrench itself arrives as `f32` over FRI). When
/// [`prior_flags::VALID`] is not set, `expected_wrench`, `expected_std` and `deviation` are NaN
/// (JSON `null`); `time_since_contact_s` is 0 out of contact.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PriorRepr {
    /// [`prior_flags`] bits.
    pub flags: u32,
    /// GMR conditional mean of the wrench, Fx Fy Fz (N) Tx Ty Tz (N m).
    pub expected_wrench: [f32; 6],
    /// Square root of the conditional covariance's diagonal.
    pub expected_std: [f32; 6],
    /// Mahalanobis distance of the EMA-filtered measured wrench (about √6 on nominal data).
    pub deviation: f32,
    /// Seconds since the prior's contact onset.
    pub time_since_contact_s: f32,
}

impl Default for PriorRepr {
    fn default() -> Self {
        PriorRepr::none()
    }
}

impl PriorRepr {
    /// The block of a daemon without a prior ([`prior_flags::NO_PRIOR`], NaN values).
    pub fn none() -> PriorRepr {
        PriorRepr {
            flags: prior_flags::NO_PRIOR,
            expected_wrench: [f32::NAN; 6],
            expected_std: [f32::NAN; 6],
            deviation: f32::NAN,
            time_since_contact_s: 0.0,
        }
    }
    /// [`prior_flags::VALID`].
    pub fn valid(&self) -> bool {
        self.flags & prior_flags::VALID != 0
    }
    /// [`prior_flags::IN_CONTACT`].
    pub fn in_contact(&self) -> bool {
        self.flags & prior_flags::IN_CONTACT != 0
    }
    /// [`prior_flags::ONSET`].
    pub fn onset(&self) -> bool {
        self.flags & prior_flags::ONSET != 0
    }
    /// [`prior_flags::BEYOND_HORIZON`].
    pub fn beyond_horizon(&self) -> bool {
        self.flags & prior_flags::BEYOND_HORIZON != 0
    }
    /// Bit-exact equality (NaN payloads included), for round-trip checks.
    pub fn same_bits(&self, other: &PriorRepr) -> bool {
        let eq = |a: &[f32], b: &[f32]| a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits());
        self.flags == other.flags
            && eq(&self.expected_wrench, &other.expected_wrench)
            && eq(&self.expected_std, &other.expected_std)
            && self.deviation.to_bits() == other.deviation.to_bits()
            && self.time_since_contact_s.to_bits() == other.time_since_contact_s.to_bits()
    }

    fn parse_block(buf: &[u8]) -> PriorRepr {
        PriorRepr {
            flags: le_u32(&buf[field::PRIOR_FLAGS]),
            expected_wrench: le_f32x6(&buf[field::PRIOR_EXPECTED_WRENCH]),
            expected_std: le_f32x6(&buf[field::PRIOR_EXPECTED_STD]),
            deviation: f32::from_bits(le_u32(&buf[field::PRIOR_DEVIATION])),
            time_since_contact_s: f32::from_bits(le_u32(&buf[field::PRIOR_TIME_SINCE_CONTACT])),
        }
    }

    fn emit_block(&self, buf: &mut [u8; SAMPLE_PRIOR_LEN]) {
        put_f32x6(
            &mut buf[field::PRIOR_EXPECTED_WRENCH],
            &self.expected_wrench,
        );
        put_f32x6(&mut buf[field::PRIOR_EXPECTED_STD], &self.expected_std);
        buf[field::PRIOR_DEVIATION].copy_from_slice(&self.deviation.to_le_bytes());
        buf[field::PRIOR_TIME_SINCE_CONTACT]
            .copy_from_slice(&self.time_since_contact_s.to_le_bytes());
        buf[field::PRIOR_FLAGS].copy_from_slice(&self.flags.to_le_bytes());
        buf[field::PRIOR_RESERVED].fill(0);
    }
}

fn le_f32x6(b: &[u8]) -> [f32; 6] {
    let mut out = [0.0; 6];
    for (o, c) in out.iter_mut().zip(b.chunks_exact(4)) {
        *o = f32::from_bits(le_u32(c));
    }
    out
}
fn put_f32x6(b: &mut [u8], v: &[f32; 6]) {
    for (c, x) in b.chunks_exact_mut(4).zip(v) {
        c.copy_from_slice(&x.to_le_bytes());
    }
}

/// One classified sample, as every subscriber receives it.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct SampleRepr {
    /// The daemon's sequence number (+1 per sample, including gap fills and lost markers).
    pub seq: u64,
    /// Wall-clock time the measurement was received, ns since the Unix epoch.
    pub recv_realtime_ns: u64,
    /// The controller's timestamp (s).
    pub fri_timestamp: f32,
    /// The controller's send sequence counter.
    pub fri_seq: u16,
    /// FRI state.
    pub state: WireState,
    /// FRI quality.
    pub quality: WireQuality,
    /// [`flags`] bits.
    pub flags: u32,
    /// Ground-truth phase label from the KRL truth slot (1..=N; 0 = none).
    pub truth_phase: i32,
    /// Measurements the controller's counter says were lost just before this one.
    pub missing_before: u32,
    /// Phases in use (≤ [`MAX_PHASES`]); slots past it are zero.
    pub n_phases: u8,
    /// Raw decision: phase index (0-based), or [`NO_DECISION`].
    pub decision: u8,
    /// Filtered decision: phase index (0-based), or [`NO_DECISION`].
    pub decision_filtered: u8,
    /// Whether the classifier produced an output for this sample.
    pub valid: bool,
    /// Log-likelihood of the best phase minus the second (raw).
    pub margin: f64,
    /// The same for the filtered posterior (log scale).
    pub margin_filtered: f64,
    /// Per-phase log-likelihood.
    pub log_likelihood: [f64; MAX_PHASES],
    /// Per-phase posterior (raw).
    pub posterior: [f64; MAX_PHASES],
    /// Per-phase posterior (temporally filtered).
    pub posterior_filtered: [f64; MAX_PHASES],
    /// The model's novelty score: the best phase's log-likelihood (nats); the sample is
    /// unknown contact ([`flags::UNKNOWN_CONTACT`]) when it is below the model's threshold.
    /// `None` for invalid outputs and from JSON of daemons that predate it. The binary SAMPLE
    /// has no field of its own for it: [`SampleRepr::parse`] takes the largest of
    /// `log_likelihood[..n_phases]`, which is the daemon's definition, and [`SampleRepr::emit`]
    /// ignores it.
    pub novelty: Option<f64>,
    /// The behaviour prior's block: `Some` from a SAMPLE_PRIOR, or from JSON when the daemon
    /// has a prior loaded; `None` from a v1 SAMPLE. The publisher sets it when a prior is
    /// loaded; [`SampleRepr::emit`] ignores it.
    pub prior: Option<PriorRepr>,
}

impl SampleRepr {
    /// The decision as a 1-based phase label (0 = none), comparable with `truth_phase`.
    pub fn decision_label(&self) -> i32 {
        label(self.decision, self.n_phases)
    }
    /// The filtered decision as a 1-based phase label (0 = none).
    pub fn decision_filtered_label(&self) -> i32 {
        label(self.decision_filtered, self.n_phases)
    }
    /// [`flags::UNKNOWN_CONTACT`]: the wrench is unlike every trained phase; the decisions
    /// name the nearest one.
    pub fn unknown(&self) -> bool {
        self.flags & flags::UNKNOWN_CONTACT != 0
    }

    /// Parses a binary SAMPLE (`0x10`) or SAMPLE_PRIOR (`0x11`) datagram; the latter fills
    /// [`SampleRepr::prior`].
    ///
    /// # Errors
    /// [`ParseError`] for a bad header, a length other than [`SAMPLE_LEN`] /
    /// [`SAMPLE_PRIOR_LEN`], more than [`MAX_PHASES`] phases, or a decision outside the phases.
    pub fn parse(buf: &[u8]) -> Result<SampleRepr, ParseError> {
        let pkt = Packet::new_checked(buf)?;
        if pkt.version() != VERSION {
            return Err(ParseError::Version { got: pkt.version() });
        }
        let (what, len) = match pkt.kind() {
            Kind::Sample => ("SAMPLE", SAMPLE_LEN),
            Kind::SamplePrior => ("SAMPLE_PRIOR", SAMPLE_PRIOR_LEN),
            other => {
                return Err(ParseError::Kind {
                    got: other.into(),
                    expected: "SAMPLE or SAMPLE_PRIOR",
                });
            }
        };
        if buf.len() != len {
            return Err(ParseError::Truncated {
                what,
                expected: len,
                got: buf.len(),
            });
        }
        let prior = (len == SAMPLE_PRIOR_LEN).then(|| PriorRepr::parse_block(buf));
        let n_phases = buf[field::N_PHASES];
        if n_phases as usize > MAX_PHASES {
            return Err(ParseError::Field {
                field: "n_phases",
                offset: field::N_PHASES,
                value: n_phases as u64,
            });
        }
        let decision_ok = |d: u8| d == NO_DECISION || d < n_phases;
        let decision = buf[field::DECISION];
        if !decision_ok(decision) {
            return Err(ParseError::Field {
                field: "decision",
                offset: field::DECISION,
                value: decision as u64,
            });
        }
        let decision_filtered = buf[field::DECISION_FILTERED];
        if !decision_ok(decision_filtered) {
            return Err(ParseError::Field {
                field: "decision_filtered",
                offset: field::DECISION_FILTERED,
                value: decision_filtered as u64,
            });
        }
        let valid = buf[field::VALID];
        if valid > 1 {
            return Err(ParseError::Field {
                field: "valid",
                offset: field::VALID,
                value: valid as u64,
            });
        }
        let log_likelihood = le_f64s(&buf[field::LOG_LIKELIHOOD]);
        Ok(SampleRepr {
            seq: le_u64(&buf[field::SEQ]),
            recv_realtime_ns: le_u64(&buf[field::RECV_REALTIME_NS]),
            fri_timestamp: f32::from_bits(le_u32(&buf[field::FRI_TIMESTAMP])),
            fri_seq: le_u16(&buf[field::FRI_SEQ]),
            state: WireState::from_code(buf[field::FRI_STATE]),
            quality: WireQuality::from_code(buf[field::FRI_QUALITY]),
            flags: le_u32(&buf[field::FLAGS]),
            truth_phase: le_u32(&buf[field::TRUTH_PHASE]) as i32,
            missing_before: le_u32(&buf[field::MISSING_BEFORE]),
            n_phases,
            decision,
            decision_filtered,
            valid: valid == 1,
            margin: f64::from_bits(le_u64(&buf[field::MARGIN])),
            margin_filtered: f64::from_bits(le_u64(&buf[field::MARGIN_FILTERED])),
            novelty: best_of(valid == 1, &log_likelihood[..usize::from(n_phases)]),
            log_likelihood,
            posterior: le_f64s(&buf[field::POSTERIOR]),
            posterior_filtered: le_f64s(&buf[field::POSTERIOR_FILTERED]),
            prior,
        })
    }

    /// Writes the binary SAMPLE datagram; every byte of `buf` is written. Never allocates.
    /// `n_phases` above [`MAX_PHASES`] is written as [`MAX_PHASES`]; `prior` is not sent.
    pub fn emit(&self, buf: &mut [u8; SAMPLE_LEN]) {
        self.emit_body(&mut buf[..], Kind::Sample);
    }

    /// Writes the SAMPLE_PRIOR datagram (encoding 2): the SAMPLE layout under kind `0x11`, then
    /// the prior block ([`PriorRepr::none`] when `prior` is `None`). Every byte of `buf` is
    /// written. Never allocates.
    pub fn emit_prior(&self, buf: &mut [u8; SAMPLE_PRIOR_LEN]) {
        self.emit_body(&mut buf[..], Kind::SamplePrior);
        self.prior.unwrap_or_else(PriorRepr::none).emit_block(buf);
    }

    /// The first [`SAMPLE_LEN`] bytes of either binary sample (`buf` is at least that long).
    fn emit_body(&self, buf: &mut [u8], kind: Kind) {
        let mut pkt = Packet::new_unchecked(&mut *buf);
        pkt.set_prefix(kind);
        buf[field::SEQ].copy_from_slice(&self.seq.to_le_bytes());
        buf[field::RECV_REALTIME_NS].copy_from_slice(&self.recv_realtime_ns.to_le_bytes());
        buf[field::FRI_TIMESTAMP].copy_from_slice(&self.fri_timestamp.to_le_bytes());
        buf[field::FRI_SEQ].copy_from_slice(&self.fri_seq.to_le_bytes());
        buf[field::FRI_STATE] = self.state.code();
        buf[field::FRI_QUALITY] = self.quality.code();
        buf[field::FLAGS].copy_from_slice(&self.flags.to_le_bytes());
        buf[field::TRUTH_PHASE].copy_from_slice(&self.truth_phase.to_le_bytes());
        buf[field::N_PHASES] = self.n_phases.min(MAX_PHASES as u8);
        buf[field::DECISION] = self.decision;
        buf[field::DECISION_FILTERED] = self.decision_filtered;
        buf[field::VALID] = self.valid as u8;
        buf[field::MISSING_BEFORE].copy_from_slice(&self.missing_before.to_le_bytes());
        buf[field::MARGIN].copy_from_slice(&self.margin.to_le_bytes());
        buf[field::MARGIN_FILTERED].copy_from_slice(&self.margin_filtered.to_le_bytes());
        put_f64s(&mut buf[field::LOG_LIKELIHOOD], &self.log_likelihood);
        put_f64s(&mut buf[field::POSTERIOR], &self.posterior);
        put_f64s(
            &mut buf[field::POSTERIOR_FILTERED],
            &self.posterior_filtered,
        );
    }

    /// Appends the JSON encoding (one object, no trailing newline) to `out`.
    /// Non-finite numbers become `null`. `phases` names the decisions (missing names print
    /// as `null`). Allocates only if `out` must grow.
    pub fn write_json(&self, phases: &[String], out: &mut Vec<u8>) {
        let n = (self.n_phases as usize).min(MAX_PHASES);
        let name = |d: u8| -> Option<&str> {
            if d == NO_DECISION {
                None
            } else {
                phases.get(d as usize).map(String::as_str)
            }
        };
        let idx = |d: u8| -> Option<u8> { (d != NO_DECISION).then_some(d) };
        let flag_names = FlagNames(self.flags);
        let json = JsonSampleOut {
            v: VERSION,
            kind: "sample",
            seq: self.seq,
            recv_realtime_ns: self.recv_realtime_ns,
            fri_timestamp: self.fri_timestamp,
            fri_seq: self.fri_seq,
            state: self.state.name(),
            state_code: self.state.code(),
            quality: self.quality.name(),
            quality_code: self.quality.code(),
            flags: self.flags,
            flag_names,
            truth_phase: self.truth_phase,
            missing_before: self.missing_before,
            valid: self.valid,
            n_phases: n as u8,
            decision: idx(self.decision),
            decision_name: name(self.decision),
            decision_filtered: idx(self.decision_filtered),
            decision_filtered_name: name(self.decision_filtered),
            margin: self.margin,
            margin_filtered: self.margin_filtered,
            log_likelihood: &self.log_likelihood[..n],
            posterior: &self.posterior[..n],
            posterior_filtered: &self.posterior_filtered[..n],
            unknown: self.unknown(),
            novelty: self.novelty,
            prior: self.prior.as_ref().map(|p| JsonPriorOut {
                flags: p.flags,
                flag_names: PriorFlagNames(p.flags),
                valid: p.valid(),
                in_contact: p.in_contact(),
                onset: p.onset(),
                beyond_horizon: p.beyond_horizon(),
                time_since_contact_s: p.time_since_contact_s,
                expected_wrench: p.expected_wrench,
                expected_std: p.expected_std,
                deviation: p.deviation,
            }),
        };
        // Writing into a Vec cannot fail and every field serialises.
        let _ = serde_json::to_writer(&mut *out, &json);
    }

    /// Parses the JSON encoding.
    ///
    /// # Errors
    /// [`ParseError::Text`] (with the column) for invalid JSON or a missing field,
    /// [`ParseError::Field`] for out-of-range values.
    pub fn from_json(buf: &[u8]) -> Result<SampleRepr, ParseError> {
        let j: JsonSampleIn = serde_json::from_slice(buf).map_err(|e| ParseError::Text {
            field: "JSON sample",
            offset: e.column(),
            problem: "invalid JSON or missing/ill-typed field",
        })?;
        if j.v != VERSION {
            return Err(ParseError::Version { got: j.v });
        }
        if j.kind != "sample" {
            return Err(ParseError::Text {
                field: "type",
                offset: 0,
                problem: "not \"sample\"",
            });
        }
        let n = j.log_likelihood.len();
        if n > MAX_PHASES || j.posterior.len() != n || j.posterior_filtered.len() != n {
            return Err(ParseError::Field {
                field: "n_phases",
                offset: 0,
                value: n as u64,
            });
        }
        let dec = |d: Option<u8>, field: &'static str| -> Result<u8, ParseError> {
            match d {
                None => Ok(NO_DECISION),
                Some(d) if (d as usize) < n => Ok(d),
                Some(d) => Err(ParseError::Field {
                    field,
                    offset: 0,
                    value: d as u64,
                }),
            }
        };
        let arr = |v: &[Option<f64>]| -> [f64; MAX_PHASES] {
            let mut a = [0.0; MAX_PHASES];
            for (o, x) in a.iter_mut().zip(v) {
                *o = x.unwrap_or(f64::NAN);
            }
            a
        };
        Ok(SampleRepr {
            seq: j.seq,
            recv_realtime_ns: j.recv_realtime_ns,
            fri_timestamp: j.fri_timestamp.unwrap_or(f32::NAN),
            fri_seq: j.fri_seq,
            state: WireState::from_code(j.state_code),
            quality: WireQuality::from_code(j.quality_code),
            flags: j.flags,
            truth_phase: j.truth_phase,
            missing_before: j.missing_before,
            n_phases: n as u8,
            decision: dec(j.decision, "decision")?,
            decision_filtered: dec(j.decision_filtered, "decision_filtered")?,
            valid: j.valid,
            margin: j.margin.unwrap_or(f64::NAN),
            margin_filtered: j.margin_filtered.unwrap_or(f64::NAN),
            log_likelihood: arr(&j.log_likelihood),
            posterior: arr(&j.posterior),
            posterior_filtered: arr(&j.posterior_filtered),
            novelty: j.novelty,
            prior: j.prior.map(|p| {
                let v = |x: Option<f32>| x.unwrap_or(f32::NAN);
                PriorRepr {
                    flags: p.flags,
                    expected_wrench: p.expected_wrench.map(v),
                    expected_std: p.expected_std.map(v),
                    deviation: v(p.deviation),
                    time_since_contact_s: v(p.time_since_contact_s),
                }
            }),
        })
    }
}

/// The largest of `v` for a valid output with phases (the binary SAMPLE's novelty), else
/// `None`.
fn best_of(valid: bool, v: &[f64]) -> Option<f64> {
    let best = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    (valid && !v.is_empty()).then_some(best)
}

fn label(d: u8, n: u8) -> i32 {
    if d == NO_DECISION || d >= n {
        0
    } else {
        d as i32 + 1
    }
}

impl fmt::Display for SampleRepr {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "seq {} fri_seq {} {}/{} decision {} filtered {} margin {:.3} flags {:#x} truth {}",
            self.seq,
            self.fri_seq,
            self.state.name(),
            self.quality.name(),
            self.decision_label(),
            self.decision_filtered_label(),
            self.margin,
            self.flags,
            self.truth_phase
        )
    }
}

/// Serialises the set flag names as a JSON array without allocating.
struct FlagNames(u32);

impl serde::Serialize for FlagNames {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(flags::names(self.0))
    }
}

/// Serialises the set prior flag names as a JSON array without allocating.
struct PriorFlagNames(u32);

impl serde::Serialize for PriorFlagNames {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(prior_flags::names(self.0))
    }
}

#[derive(serde::Serialize)]
struct JsonPriorOut {
    flags: u32,
    flag_names: PriorFlagNames,
    valid: bool,
    in_contact: bool,
    onset: bool,
    beyond_horizon: bool,
    time_since_contact_s: f32,
    expected_wrench: [f32; 6],
    expected_std: [f32; 6],
    deviation: f32,
}

#[derive(serde::Deserialize)]
struct JsonPriorIn {
    flags: u32,
    time_since_contact_s: Option<f32>,
    expected_wrench: [Option<f32>; 6],
    expected_std: [Option<f32>; 6],
    deviation: Option<f32>,
}

#[derive(serde::Serialize)]
struct JsonSampleOut<'a> {
    v: u8,
    #[serde(rename = "type")]
    kind: &'static str,
    seq: u64,
    recv_realtime_ns: u64,
    fri_timestamp: f32,
    fri_seq: u16,
    state: &'static str,
    state_code: u8,
    quality: &'static str,
    quality_code: u8,
    flags: u32,
    flag_names: FlagNames,
    truth_phase: i32,
    missing_before: u32,
    valid: bool,
    n_phases: u8,
    decision: Option<u8>,
    decision_name: Option<&'a str>,
    decision_filtered: Option<u8>,
    decision_filtered_name: Option<&'a str>,
    margin: f64,
    margin_filtered: f64,
    log_likelihood: &'a [f64],
    posterior: &'a [f64],
    posterior_filtered: &'a [f64],
    unknown: bool,
    /// `null` when absent (and, as every number here, when not finite).
    novelty: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    prior: Option<JsonPriorOut>,
}

#[derive(serde::Deserialize)]
struct JsonSampleIn {
    v: u8,
    #[serde(rename = "type")]
    kind: String,
    seq: u64,
    recv_realtime_ns: u64,
    fri_timestamp: Option<f32>,
    fri_seq: u16,
    state_code: u8,
    quality_code: u8,
    flags: u32,
    truth_phase: i32,
    missing_before: u32,
    valid: bool,
    decision: Option<u8>,
    decision_filtered: Option<u8>,
    margin: Option<f64>,
    margin_filtered: Option<f64>,
    log_likelihood: Vec<Option<f64>>,
    posterior: Vec<Option<f64>>,
    posterior_filtered: Vec<Option<f64>>,
    // Absent from daemons that predate it; `unknown` is read from `flags`, its one source.
    #[serde(default)]
    novelty: Option<f64>,
    #[serde(default)]
    prior: Option<JsonPriorIn>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn sample() -> SampleRepr {
        SampleRepr {
            seq: 0x0102_0304_0506_0708,
            recv_realtime_ns: 1_765_000_000_123_456_789,
            fri_timestamp: 12.5,
            fri_seq: 0xBEEF,
            state: WireState::Cmd,
            quality: WireQuality::Ok,
            flags: flags::GAP_FILLED | flags::CONTROLLER_RESTARTED,
            truth_phase: 3,
            missing_before: 2,
            n_phases: 5,
            decision: 2,
            decision_filtered: 1,
            valid: true,
            margin: 4.25,
            margin_filtered: 1.5,
            log_likelihood: [-1.0, -2.0, -0.5, -7.0, -9.0, 0.0, 0.0, 0.0],
            posterior: [0.1, 0.2, 0.6, 0.05, 0.05, 0.0, 0.0, 0.0],
            posterior_filtered: [0.1, 0.7, 0.1, 0.05, 0.05, 0.0, 0.0, 0.0],
            // The largest log-likelihood, as the binary parser derives it.
            novelty: Some(-0.5),
            prior: None,
        }
    }

    fn prior() -> PriorRepr {
        PriorRepr {
            flags: prior_flags::VALID | prior_flags::IN_CONTACT | prior_flags::BEYOND_HORIZON,
            expected_wrench: [-1.5, 0.25, 8.75, 0.0, 0.125, -0.5],
            expected_std: [0.5, 0.5, 1.25, 0.01, 0.02, 0.03],
            deviation: 2.5,
            time_since_contact_s: 61.5,
        }
    }

    #[test]
    fn layout_lengths_are_derived_from_fields() {
        assert_eq!(SAMPLE_LEN, 256);
        assert_eq!(SAMPLE_PRIOR_LEN, 320);
        assert_eq!(NAK_LEN, 20);
        assert_eq!(ACK_MIN_LEN, 28);
        assert_eq!(ACK_MAX_LEN, 420);
    }

    #[test]
    fn sample_bytes_at_documented_offsets() {
        let mut buf = [0xAAu8; SAMPLE_LEN];
        sample().emit(&mut buf);
        assert_eq!(&buf[0..8], b"CDSP\x01\x10\x00\x00");
        assert_eq!(&buf[8..16], &[8, 7, 6, 5, 4, 3, 2, 1]);
        assert_eq!(&buf[28..30], &[0xEF, 0xBE]);
        assert_eq!(buf[30], 2);
        assert_eq!(buf[31], 2);
        assert_eq!(&buf[32..36], &[17, 0, 0, 0]);
        assert_eq!(&buf[36..40], &[3, 0, 0, 0]);
        assert_eq!(&buf[40..44], &[5, 2, 1, 1]);
        assert_eq!(&buf[44..48], &[2, 0, 0, 0]);
        assert_eq!(&buf[48..56], &4.25f64.to_le_bytes());
        assert_eq!(&buf[64 + 16..64 + 24], &(-0.5f64).to_le_bytes());
        assert_eq!(&buf[192 + 8..192 + 16], &0.7f64.to_le_bytes());
        // Every byte written: a junk-prefilled buffer and a zeroed one give the same bytes.
        let mut zero = [0u8; SAMPLE_LEN];
        sample().emit(&mut zero);
        assert_eq!(buf, zero);
    }

    #[test]
    fn sample_prior_bytes_at_documented_offsets() {
        let mut s = sample();
        s.prior = Some(prior());
        let mut buf = [0xAAu8; SAMPLE_PRIOR_LEN];
        s.emit_prior(&mut buf);
        // The prefix names kind 0x11; bytes 8..256 are exactly the v1 SAMPLE body.
        assert_eq!(&buf[0..8], b"CDSP\x01\x11\x00\x00");
        let mut v1 = [0u8; SAMPLE_LEN];
        s.emit(&mut v1);
        assert_eq!(&buf[8..256], &v1[8..]);
        assert_eq!(&v1[0..8], b"CDSP\x01\x10\x00\x00", "v1 bytes are unchanged");
        let f = |x: f32| x.to_le_bytes();
        assert_eq!(&buf[256..260], &f(-1.5));
        assert_eq!(&buf[264..268], &f(8.75));
        assert_eq!(&buf[276..280], &f(-0.5));
        assert_eq!(&buf[280..284], &f(0.5));
        assert_eq!(&buf[288..292], &f(1.25));
        assert_eq!(&buf[300..304], &f(0.03));
        assert_eq!(&buf[304..308], &f(2.5));
        assert_eq!(&buf[308..312], &f(61.5));
        assert_eq!(&buf[312..316], &[11, 0, 0, 0]);
        assert_eq!(&buf[316..320], &[0, 0, 0, 0]);
        // docs/subscriber-protocol.md §7a, the example block.
        let doc: [u8; 64] = [
            0x00, 0x00, 0xc0, 0xbf, 0x00, 0x00, 0x80, 0x3e, 0x00, 0x00, 0x0c, 0x41, 0x00, 0x00,
            0x00, 0x00, 0x00, 0x00, 0x00, 0x3e, 0x00, 0x00, 0x00, 0xbf, 0x00, 0x00, 0x00, 0x3f,
            0x00, 0x00, 0x00, 0x3f, 0x00, 0x00, 0xa0, 0x3f, 0x0a, 0xd7, 0x23, 0x3c, 0x0a, 0xd7,
            0xa3, 0x3c, 0x8f, 0xc2, 0xf5, 0x3c, 0x00, 0x00, 0x20, 0x40, 0x00, 0x00, 0x76, 0x42,
            0x0b, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
        ];
        assert_eq!(&buf[256..], &doc[..]);
        // Every byte written.
        let mut zero = [0u8; SAMPLE_PRIOR_LEN];
        s.emit_prior(&mut zero);
        assert_eq!(buf, zero);
        let back = SampleRepr::parse(&buf).unwrap();
        assert!(back.prior.unwrap().same_bits(&prior()));
        assert_eq!(
            SampleRepr {
                prior: None,
                ..back
            },
            sample()
        );
        // A v1 SAMPLE parses without a prior.
        assert_eq!(SampleRepr::parse(&v1).unwrap().prior, None);
        // Without a prior the block says so and carries NaN.
        let mut none = [0u8; SAMPLE_PRIOR_LEN];
        sample().emit_prior(&mut none);
        assert_eq!(&none[312..316], &[16, 0, 0, 0]);
        let p = SampleRepr::parse(&none).unwrap().prior.unwrap();
        assert!(!p.valid() && p.deviation.is_nan() && p.expected_wrench.iter().all(|v| v.is_nan()));
        // Lengths are exact per kind.
        assert!(matches!(
            SampleRepr::parse(&buf[..SAMPLE_LEN]),
            Err(ParseError::Truncated {
                what: "SAMPLE_PRIOR",
                expected: 320,
                got: 256
            })
        ));
        let mut long = [0u8; SAMPLE_PRIOR_LEN];
        long[..SAMPLE_LEN].copy_from_slice(&v1);
        assert!(matches!(
            SampleRepr::parse(&long),
            Err(ParseError::Truncated { what: "SAMPLE", .. })
        ));
        // Unknown prior flag bits and reserved bytes are ignored on reception.
        let mut b = buf;
        b[315] = 0x80;
        b[319] = 7;
        assert_eq!(
            SampleRepr::parse(&b).unwrap().prior.unwrap().flags,
            11 | 0x8000_0000
        );
    }

    #[test]
    fn json_carries_the_prior_only_when_there_is_one() {
        let phases: Vec<String> = vec!["a".into(); 5];
        let mut out = Vec::new();
        sample().write_json(&phases, &mut out);
        let v: serde_json::Value = serde_json::from_slice(&out).unwrap();
        assert!(
            v.get("prior").is_none(),
            "v1 JSON unchanged without a prior"
        );
        let mut s = sample();
        s.prior = Some(prior());
        out.clear();
        s.write_json(&phases, &mut out);
        let v: serde_json::Value = serde_json::from_slice(&out).unwrap();
        let p = &v["prior"];
        assert_eq!(p["flags"], 11);
        assert_eq!(p["flag_names"][2], "beyond_horizon");
        assert_eq!(p["valid"], true);
        assert_eq!(p["onset"], false);
        assert_eq!(p["expected_wrench"][2], 8.75);
        assert_eq!(p["expected_std"][2], 1.25);
        assert_eq!(p["deviation"], 2.5);
        assert_eq!(p["time_since_contact_s"], 61.5);
        let back = SampleRepr::from_json(&out).unwrap();
        assert!(back.prior.unwrap().same_bits(&prior()));
        // Invalid: values are null and read back as NaN.
        s.prior = Some(PriorRepr::none());
        out.clear();
        s.write_json(&phases, &mut out);
        let v: serde_json::Value = serde_json::from_slice(&out).unwrap();
        assert!(v["prior"]["deviation"].is_null());
        assert!(v["prior"]["expected_wrench"][0].is_null());
        let back = SampleRepr::from_json(&out).unwrap().prior.unwrap();
        assert!(back.same_bits(&PriorRepr::none()));
        // A malformed prior object is an error, not a silent None.
        let bad = String::from_utf8(out.clone()).unwrap().replace(
            "\"expected_std\":[null,null,null,null,null,null]",
            "\"expected_std\":[1]",
        );
        assert!(SampleRepr::from_json(bad.as_bytes()).is_err());
    }

    #[test]
    fn sample_round_trip_binary_and_json() {
        let s = sample();
        let mut buf = [0u8; SAMPLE_LEN];
        s.emit(&mut buf);
        assert_eq!(SampleRepr::parse(&buf).unwrap(), s);
        let phases: Vec<String> = ["approach", "contact", "sliding", "chamfer", "insertion"]
            .iter()
            .map(|s| s.to_string())
            .collect();
        let mut out = Vec::new();
        s.write_json(&phases, &mut out);
        let v: serde_json::Value = serde_json::from_slice(&out).unwrap();
        assert_eq!(v["decision_name"], "sliding");
        assert_eq!(v["decision_filtered_name"], "contact");
        assert_eq!(v["state"], "CMD");
        assert_eq!(v["flag_names"][1], "controller_restarted");
        assert_eq!(SampleRepr::from_json(&out).unwrap(), s);
    }

    /// UNKNOWN_CONTACT is the next free flag bit; it survives both encodings, JSON names it and
    /// carries `unknown` and `novelty`, and nothing else of the v1 layout moves.
    #[test]
    fn unknown_contact_flag_and_novelty_round_trip() {
        assert_eq!(flags::UNKNOWN_CONTACT, 128);
        let all: u32 = flags::NAMES.iter().map(|(b, _)| b).sum();
        assert_eq!(all, 255, "one bit each, no gap, no overlap");
        let mut s = sample();
        s.flags = flags::UNKNOWN_CONTACT | flags::GAP_FILLED;
        s.log_likelihood[..5].copy_from_slice(&[-41.5, -44.0, -42.0, -47.0, -49.0]);
        s.novelty = Some(-41.5);
        assert!(s.unknown());
        let mut buf = [0u8; SAMPLE_LEN];
        s.emit(&mut buf);
        assert_eq!(
            &buf[32..36],
            &[129, 0, 0, 0],
            "bit 7 of the flags word at offset 32"
        );
        let mut plain = [0u8; SAMPLE_LEN];
        sample().emit(&mut plain);
        let differ: Vec<usize> = (0..SAMPLE_LEN).filter(|&i| buf[i] != plain[i]).collect();
        assert_eq!(
            differ
                .iter()
                .filter(|&&i| !(64..104).contains(&i))
                .collect::<Vec<_>>(),
            vec![&32],
            "only the flags byte and the log-likelihoods changed"
        );
        let back = SampleRepr::parse(&buf).unwrap();
        assert_eq!(back, s);
        assert!(back.unknown());
        assert_eq!(back.novelty, Some(-41.5), "binary: the best log-likelihood");
        let mut out = Vec::new();
        s.write_json(&vec!["a".to_owned(); 5], &mut out);
        let v: serde_json::Value = serde_json::from_slice(&out).unwrap();
        assert_eq!(v["unknown"], true);
        assert_eq!(v["novelty"], -41.5);
        assert_eq!(v["flag_names"][1], "unknown_contact");
        let back = SampleRepr::from_json(&out).unwrap();
        assert!(back.unknown());
        assert_eq!(back.novelty, Some(-41.5));
        // Not unknown: the flag is clear and JSON says false.
        let mut out = Vec::new();
        sample().write_json(&[], &mut out);
        let v: serde_json::Value = serde_json::from_slice(&out).unwrap();
        assert_eq!(v["unknown"], false);
        assert!(!SampleRepr::from_json(&out).unwrap().unknown());
        // Invalid output: no novelty, null in JSON, None from both encodings.
        let mut inv = sample();
        inv.valid = false;
        inv.decision = NO_DECISION;
        inv.decision_filtered = NO_DECISION;
        inv.novelty = None;
        let mut out = Vec::new();
        inv.write_json(&[], &mut out);
        let v: serde_json::Value = serde_json::from_slice(&out).unwrap();
        assert!(v["novelty"].is_null());
        assert_eq!(SampleRepr::from_json(&out).unwrap().novelty, None);
        inv.emit(&mut buf);
        assert_eq!(SampleRepr::parse(&buf).unwrap().novelty, None);
        // JSON of a daemon that predates the keys still parses (no novelty, flag from flags).
        let old = String::from_utf8(out)
            .unwrap()
            .replace(",\"unknown\":false,\"novelty\":null", "");
        assert!(!old.contains("novelty"), "{old}");
        let back = SampleRepr::from_json(old.as_bytes()).unwrap();
        assert_eq!(back.novelty, None);
    }

    #[test]
    fn json_non_finite_is_null_and_no_decision_is_null() {
        let mut s = sample();
        s.log_likelihood[0] = f64::NEG_INFINITY;
        s.decision = NO_DECISION;
        s.valid = false;
        let mut out = Vec::new();
        s.write_json(&[], &mut out);
        let v: serde_json::Value = serde_json::from_slice(&out).unwrap();
        assert!(v["log_likelihood"][0].is_null());
        assert!(v["decision"].is_null());
        let back = SampleRepr::from_json(&out).unwrap();
        assert!(back.log_likelihood[0].is_nan());
        assert_eq!(back.decision, NO_DECISION);
    }

    #[test]
    fn sample_parse_errors_name_field_and_offset() {
        let mut buf = [0u8; SAMPLE_LEN];
        sample().emit(&mut buf);
        let mut b = buf;
        b[41] = 5;
        assert_eq!(
            SampleRepr::parse(&b),
            Err(ParseError::Field {
                field: "decision",
                offset: 41,
                value: 5
            })
        );
        let mut b = buf;
        b[40] = 9;
        assert!(matches!(
            SampleRepr::parse(&b),
            Err(ParseError::Field {
                field: "n_phases",
                ..
            })
        ));
        assert!(matches!(
            SampleRepr::parse(&buf[..100]),
            Err(ParseError::Truncated { .. })
        ));
        let mut b = buf;
        b[0] = b'X';
        assert!(matches!(
            SampleRepr::parse(&b),
            Err(ParseError::Magic { .. })
        ));
        let msg = SampleRepr::parse(&b).unwrap_err().to_string();
        assert!(msg.contains("offset 0"), "{msg}");
    }

    #[test]
    fn requests_round_trip_padded() {
        let reqs = [
            Request {
                request_id: 7,
                body: RequestBody::Subscribe(SubscribeRepr {
                    encoding: Some(Encoding::Json),
                    filter: 0,
                    decimation: 10,
                    lease_ms: 3000,
                    options: subscribe_options::HEALTH,
                }),
            },
            Request {
                request_id: 8,
                body: RequestBody::Subscribe(SubscribeRepr {
                    encoding: None,
                    ..Default::default()
                }),
            },
            Request {
                request_id: 9,
                body: RequestBody::Renew { lease_id: u64::MAX },
            },
            Request {
                request_id: 10,
                body: RequestBody::Unsubscribe { lease_id: 1 },
            },
            Request {
                request_id: 11,
                body: RequestBody::Status,
            },
        ];
        let mut buf = [0xAAu8; 2048];
        for r in reqs {
            let n = r.emit(&mut buf, 0).unwrap();
            assert_eq!(n, r.padded_len());
            assert_eq!(Request::parse(&buf[..n]).unwrap(), r);
            // Larger padding is fine.
            let n = r.emit(&mut buf, 1500).unwrap();
            assert_eq!(n, 1500);
            assert_eq!(Request::parse(&buf[..n]).unwrap(), r);
        }
        let mut small = [0u8; 100];
        assert!(reqs[0].emit(&mut small, 0).is_err());
    }

    #[test]
    fn short_or_foreign_requests_say_whether_to_nak() {
        let mut buf = [0u8; 600];
        let r = Request {
            request_id: 5,
            body: RequestBody::Subscribe(SubscribeRepr::default()),
        };
        r.emit(&mut buf, 0).unwrap();
        let e = Request::parse(&buf[..100]).unwrap_err();
        assert_eq!(
            e.nak,
            Some((5, NakReason::TooShort, SUBSCRIBE_MIN_LEN as u32))
        );
        // Unknown encoding and filter values are NAKed with the offset.
        let mut b = buf;
        b[12] = 7;
        let e = Request::parse(&b[..512]).unwrap_err();
        assert_eq!(e.nak, Some((5, NakReason::BadValue, 12)));
        let mut b = buf;
        b[13] = 1;
        assert_eq!(
            Request::parse(&b[..512]).unwrap_err().nak,
            Some((5, NakReason::BadValue, 13))
        );
        // Version 2 request: NAK with the supported version.
        let mut b = buf;
        b[4] = 2;
        assert_eq!(
            Request::parse(&b[..512]).unwrap_err().nak,
            Some((5, NakReason::UnsupportedVersion, 1))
        );
        // Replies and samples reflected at us are never answered.
        let mut ack = [0u8; 64];
        let n = AckRepr {
            request_id: 1,
            lease_id: 2,
            lease_ms: 3,
            decimation: 1,
            encoding: Encoding::Binary,
            phases: PhaseNames::Owned(vec![]),
        }
        .emit(&mut ack)
        .unwrap();
        assert_eq!(Request::parse(&ack[..n]).unwrap_err().nak, None);
        let mut s = [0u8; SAMPLE_LEN];
        sample().emit(&mut s);
        assert_eq!(Request::parse(&s).unwrap_err().nak, None);
        // Noise.
        assert_eq!(
            Request::parse(b"hello world, this is noise")
                .unwrap_err()
                .nak,
            None
        );
        assert_eq!(Request::parse(b"CDSP").unwrap_err().nak, None);
    }

    #[test]
    fn ack_and_nak_round_trip() {
        let phases: Vec<String> = vec!["approach".into(), "é".repeat(40), "x".into()];
        let ack = AckRepr {
            request_id: 99,
            lease_id: 0xDEAD_BEEF_0000_0001,
            lease_ms: 5000,
            decimation: 3,
            encoding: Encoding::Json,
            phases: PhaseNames::Borrowed(&phases),
        };
        let mut buf = [0u8; ACK_MAX_LEN];
        let n = ack.emit(&mut buf).unwrap();
        assert_eq!(n, ack.len());
        let back = AckRepr::parse(&buf[..n]).unwrap();
        assert_eq!(back.lease_id, ack.lease_id);
        assert_eq!(back.encoding, Encoding::Json);
        let names = back.phases.to_vec();
        assert_eq!(names[0], "approach");
        // 80-byte name clipped to 48 bytes on a char boundary.
        assert_eq!(names[1], "é".repeat(24));
        assert_eq!(names[2], "x");

        let nak = NakRepr {
            request_id: 3,
            reason: NakReason::Full,
            detail: 16,
        };
        let mut buf = [0u8; NAK_LEN];
        assert_eq!(nak.emit(&mut buf).unwrap(), NAK_LEN);
        assert_eq!(NakRepr::parse(&buf).unwrap(), nak);
        assert!(NakRepr::parse(&buf[..19]).is_err());
    }

    #[test]
    fn doc_example_bytes() {
        // docs/subscriber-protocol.md §10.
        let phases: Vec<String> = vec!["approach".into(), "contact".into()];
        let mut buf = [0u8; ACK_MAX_LEN];
        let n = AckRepr {
            request_id: 7,
            lease_id: 0x1122_3344_5566_7788,
            lease_ms: 5000,
            decimation: 1,
            encoding: Encoding::Binary,
            phases: PhaseNames::Borrowed(&phases),
        }
        .emit(&mut buf)
        .unwrap();
        let mut want =
            b"CDSP\x01\x81\0\0\x07\0\0\0\x88\x77\x66\x55\x44\x33\x22\x11\x88\x13\0\0\x01\0\0\x02"
                .to_vec();
        want.extend_from_slice(b"\x08approach\x07contact");
        assert_eq!(&buf[..n], &want[..]);
        assert_eq!(n, 45);
        let mut sub = [0u8; SUBSCRIBE_MIN_LEN];
        Request {
            request_id: 7,
            body: RequestBody::Subscribe(SubscribeRepr::default()),
        }
        .emit(&mut sub, 0)
        .unwrap();
        assert_eq!(&sub[..20], b"CDSP\x01\x01\0\0\x07\0\0\0\0\0\x01\0\0\0\0\0");
        let mut nak = [0u8; NAK_LEN];
        NakRepr {
            request_id: 9,
            reason: NakReason::Full,
            detail: 16,
        }
        .emit(&mut nak)
        .unwrap();
        assert_eq!(&nak, b"CDSP\x01\x82\0\0\x09\0\0\0\x02\0\0\0\x10\0\0\0");
    }

    #[test]
    fn longest_ack_fits_in_smallest_subscribe() {
        let phases: Vec<String> = (0..12).map(|_| "p".repeat(200)).collect();
        let ack = AckRepr {
            request_id: 0,
            lease_id: 1,
            lease_ms: 1,
            decimation: 1,
            encoding: Encoding::Binary,
            phases: PhaseNames::Borrowed(&phases),
        };
        assert_eq!(ack.len(), ACK_MAX_LEN);
        assert!(ack.len() <= SUBSCRIBE_MIN_LEN);
    }

    #[test]
    fn status_reply_round_trip() {
        let mut buf = vec![0u8; STATUS_REPLY_HEADER_LEN];
        emit_status_header(42, &mut buf).unwrap();
        buf.extend_from_slice(br#"{"ok":true}"#);
        let (id, text) = parse_status_reply(&buf).unwrap();
        assert_eq!(id, 42);
        assert_eq!(text, r#"{"ok":true}"#);
    }

    fn arb_sample() -> impl Strategy<Value = SampleRepr> {
        (
            any::<(u64, u64, u16, u8, u8, u32, i32, u32)>(),
            (0u8..=8),
            any::<(u8, u8, bool)>(),
            proptest::array::uniform8(-1e6f64..1e6),
            proptest::array::uniform8(0f64..1.0),
            any::<f32>().prop_filter("finite", |x| x.is_finite()),
        )
            .prop_map(|(a, n, (d, df, valid), ll, p, ts)| {
                let dec = |d: u8| {
                    if n == 0 || d == NO_DECISION {
                        NO_DECISION
                    } else {
                        d % n
                    }
                };
                let mut ll2 = [0.0; MAX_PHASES];
                let mut p2 = [0.0; MAX_PHASES];
                ll2[..n as usize].copy_from_slice(&ll[..n as usize]);
                p2[..n as usize].copy_from_slice(&p[..n as usize]);
                SampleRepr {
                    seq: a.0,
                    recv_realtime_ns: a.1,
                    fri_timestamp: ts,
                    fri_seq: a.2,
                    state: WireState::from_code(a.3),
                    quality: WireQuality::from_code(a.4),
                    flags: a.5,
                    truth_phase: a.6,
                    missing_before: a.7,
                    n_phases: n,
                    decision: dec(d),
                    decision_filtered: dec(df),
                    valid,
                    margin: ll[0],
                    margin_filtered: ll[1],
                    log_likelihood: ll2,
                    posterior: p2,
                    posterior_filtered: p2,
                    novelty: best_of(valid, &ll2[..n as usize]),
                    prior: None,
                }
            })
    }

    fn arb_prior() -> impl Strategy<Value = PriorRepr> {
        (
            any::<u32>(),
            proptest::array::uniform6(any::<f32>()),
            proptest::array::uniform6(any::<f32>()),
            any::<(f32, f32)>(),
        )
            .prop_map(|(flags, w, s, (d, t))| PriorRepr {
                flags,
                expected_wrench: w,
                expected_std: s,
                deviation: d,
                time_since_contact_s: t,
            })
    }

    proptest! {
        #[test]
        fn parsers_never_panic(data in proptest::collection::vec(any::<u8>(), 0..700)) {
            let _ = Request::parse(&data);
            let _ = SampleRepr::parse(&data);
            let _ = SampleRepr::from_json(&data);
            let _ = AckRepr::parse(&data);
            let _ = NakRepr::parse(&data);
            let _ = parse_status_reply(&data);
        }

        #[test]
        fn parsers_never_panic_on_valid_prefix(kind in any::<u8>(), version in 0u8..3,
                                               rest in proptest::collection::vec(any::<u8>(), 0..600)) {
            let mut data = b"CDSP".to_vec();
            data.push(version);
            data.push(kind);
            data.extend_from_slice(&rest);
            let _ = Request::parse(&data);
            let _ = SampleRepr::parse(&data);
            let _ = AckRepr::parse(&data);
            let _ = NakRepr::parse(&data);
            let _ = parse_status_reply(&data);
            // A NAK, if deserved, is always for a request-range kind.
            if let Err(e) = Request::parse(&data) && e.nak.is_some() {
                prop_assert!(kind < 0x10);
            }
        }

        #[test]
        fn sample_round_trips(s in arb_sample()) {
            let mut buf = [0u8; SAMPLE_LEN];
            s.emit(&mut buf);
            prop_assert_eq!(SampleRepr::parse(&buf).unwrap(), s);
            let mut out = Vec::new();
            s.write_json(&[], &mut out);
            // serde_json (without `float_roundtrip`) may be 1 ulp off when reading floats.
            let back = SampleRepr::from_json(&out).unwrap();
            let close = |a: &[f64], b: &[f64]| a.iter().zip(b).all(|(x, y)| (x - y).abs() <= 1e-12 * x.abs().max(1.0));
            prop_assert!(close(&back.log_likelihood, &s.log_likelihood));
            prop_assert!(close(&back.posterior, &s.posterior));
            prop_assert!(close(&back.posterior_filtered, &s.posterior_filtered));
            prop_assert!(close(&[back.margin, back.margin_filtered], &[s.margin, s.margin_filtered]));
            prop_assert_eq!(back.novelty.is_some(), s.novelty.is_some());
            prop_assert!(close(&[back.novelty.unwrap_or(0.0)], &[s.novelty.unwrap_or(0.0)]));
            let strip = |mut x: SampleRepr| { x.log_likelihood = [0.0; 8]; x.posterior = [0.0; 8];
                x.posterior_filtered = [0.0; 8]; x.margin = 0.0; x.margin_filtered = 0.0;
                x.novelty = None; x };
            prop_assert_eq!(strip(back), strip(s));
        }

        #[test]
        fn sample_prior_round_trips(mut s in arb_sample(), p in proptest::option::of(arb_prior())) {
            s.prior = p;
            let mut buf = [0u8; SAMPLE_PRIOR_LEN];
            s.emit_prior(&mut buf);
            let back = SampleRepr::parse(&buf).unwrap();
            let want = p.unwrap_or_else(PriorRepr::none);
            prop_assert!(back.prior.unwrap().same_bits(&want));
            prop_assert_eq!(SampleRepr { prior: None, ..back }, SampleRepr { prior: None, ..s });
            // JSON: flags exact, finite values exact (f32 through JSON), non-finite -> NaN.
            let mut out = Vec::new();
            s.write_json(&[], &mut out);
            let j = SampleRepr::from_json(&out).unwrap();
            match (p, j.prior) {
                (None, None) => {}
                (Some(a), Some(b)) => {
                    prop_assert_eq!(a.flags, b.flags);
                    let same = |x: f32, y: f32| if x.is_finite() { x == y } else { y.is_nan() };
                    for k in 0..6 {
                        prop_assert!(same(a.expected_wrench[k], b.expected_wrench[k]));
                        prop_assert!(same(a.expected_std[k], b.expected_std[k]));
                    }
                    prop_assert!(same(a.deviation, b.deviation));
                    prop_assert!(same(a.time_since_contact_s, b.time_since_contact_s));
                }
                (a, b) => prop_assert!(false, "prior {:?} came back as {:?}", a, b),
            }
        }

        #[test]
        fn subscribe_round_trips(id in any::<u32>(), enc in proptest::option::of(0u8..3),
                                 dec in any::<u16>(), lease in any::<u32>(), opt in any::<u8>(),
                                 pad in 0usize..1400) {
            let r = Request { request_id: id, body: RequestBody::Subscribe(SubscribeRepr {
                encoding: enc.and_then(Encoding::from_code), filter: 0, decimation: dec, lease_ms: lease,
                options: opt }) };
            let mut buf = [0u8; 1500];
            let n = r.emit(&mut buf, pad).unwrap();
            prop_assert_eq!(Request::parse(&buf[..n]).unwrap(), r);
        }
    }
}
