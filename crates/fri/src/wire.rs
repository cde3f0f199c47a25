//! Zero-copy views and typed values for the two FRI datagrams.
//!
//! Layout: `docs/fri-protocol.md` §4 (measurement, 916 B, id `0x2006`) and §5 (command, 376 B,
//! id `0x1005`). Every integer and float is little-endian; floats are IEEE-754 binary32.
//!
//! Two layers, smoltcp style:
//!
//! * [`MsrPacket`] / [`CmdPacket`] wrap a byte buffer. [`MsrPacket::new_checked`] checks the length
//!   once (exactly [`MSR_LEN`] / [`CMD_LEN`]); after that **no accessor panics**. Getters need
//!   `AsRef<[u8]>`, setters `AsMut<[u8]>`, so a read-only view cannot write.
//! * [`MsrRepr`] / [`CmdRepr`] hold the values. `parse` validates meaning (length, datagram id,
//!   packetSize, state 0..=2, quality 0..=3, every float finite) and returns a [`DecodeError`]
//!   naming the field, its byte offset and the value found. `emit` writes **every** byte of a
//!   caller-owned `&mut [u8; N]` (including `krl.fill` = 0) and never allocates.
//!
//! Nothing in this module allocates, performs I/O or panics on any input.
//!
//! ```
//! use contactd_fri::wire::{CmdRepr, CMD_LEN};
//! let mut cmd = CmdRepr::default();
//! cmd.send_seq = 7;
//! cmd.refl_seq = 65535;
//! let mut buf = [0u8; CMD_LEN];
//! cmd.emit(&mut buf);
//! assert_eq!(CmdRepr::parse(&buf), Ok(cmd));
//! ```

use core::fmt;
use core::ops::Range;

use nalgebra::{Isometry3, Matrix3, Matrix3x4, Rotation3, SMatrix, Translation3, UnitQuaternion};

/// Byte ranges of every field, in wire order. Lengths are derived from the last field.
mod field {
    use core::ops::Range;

    /// Header, identical in both directions.
    pub(crate) const SEND_SEQ: Range<usize> = 0..2;
    pub(crate) const REFL_SEQ: Range<usize> = 2..4;
    pub(crate) const PACKET_SIZE: Range<usize> = 4..6;
    pub(crate) const DATAGRAM_ID: Range<usize> = 6..8;
    /// KRL block `tFriKrlData`, identical in both directions.
    pub(crate) const KRL_REAL: Range<usize> = 8..72;
    pub(crate) const KRL_INT: Range<usize> = 72..136;
    pub(crate) const KRL_BOOL: Range<usize> = 136..138;
    pub(crate) const KRL_FILL: Range<usize> = 138..140;

    /// §4: measurement-only fields.
    pub(crate) mod msr {
        use core::ops::Range;
        pub(crate) const TIMESTAMP: Range<usize> = 140..144;
        pub(crate) const STATE: Range<usize> = 144..146;
        pub(crate) const QUALITY: Range<usize> = 146..148;
        pub(crate) const DESIRED_MSR_SAMPLE_TIME: Range<usize> = 148..152;
        pub(crate) const DESIRED_CMD_SAMPLE_TIME: Range<usize> = 152..156;
        pub(crate) const SAFETY_LIMITS: Range<usize> = 156..160;
        pub(crate) const ANSWER_RATE: Range<usize> = 160..164;
        pub(crate) const LATENCY: Range<usize> = 164..168;
        pub(crate) const JITTER: Range<usize> = 168..172;
        pub(crate) const MISS_RATE: Range<usize> = 172..176;
        pub(crate) const MISS_COUNTER: Range<usize> = 176..180;
        pub(crate) const POWER: Range<usize> = 180..182;
        pub(crate) const CONTROL: Range<usize> = 182..184;
        pub(crate) const ERROR: Range<usize> = 184..186;
        pub(crate) const WARNING: Range<usize> = 186..188;
        pub(crate) const TEMPERATURE: Range<usize> = 188..216;
        pub(crate) const MSR_JNT_POS: Range<usize> = 216..244;
        pub(crate) const MSR_CART_POS: Range<usize> = 244..292;
        pub(crate) const CMD_JNT_POS: Range<usize> = 292..320;
        pub(crate) const CMD_JNT_POS_FRI_OFFSET: Range<usize> = 320..348;
        pub(crate) const CMD_CART_POS: Range<usize> = 348..396;
        pub(crate) const CMD_CART_POS_FRI_OFFSET: Range<usize> = 396..444;
        pub(crate) const MSR_JNT_TRQ: Range<usize> = 444..472;
        pub(crate) const EST_EXT_JNT_TRQ: Range<usize> = 472..500;
        pub(crate) const EST_EXT_TCP_FT: Range<usize> = 500..524;
        pub(crate) const JACOBIAN: Range<usize> = 524..692;
        pub(crate) const MASS_MATRIX: Range<usize> = 692..888;
        pub(crate) const GRAVITY: Range<usize> = 888..916;
    }

    /// §5: command-only fields.
    pub(crate) mod cmd {
        use core::ops::Range;
        pub(crate) const CMD_FLAGS: Range<usize> = 140..144;
        pub(crate) const JNT_POS: Range<usize> = 144..172;
        pub(crate) const CART_POS: Range<usize> = 172..220;
        pub(crate) const ADD_JNT_TRQ: Range<usize> = 220..248;
        pub(crate) const ADD_TCP_FT: Range<usize> = 248..272;
        pub(crate) const JNT_STIFFNESS: Range<usize> = 272..300;
        pub(crate) const JNT_DAMPING: Range<usize> = 300..328;
        pub(crate) const CART_STIFFNESS: Range<usize> = 328..352;
        pub(crate) const CART_DAMPING: Range<usize> = 352..376;
    }
}

/// Size of a measurement datagram `tFriMsrData` in bytes.
pub const MSR_LEN: usize = field::msr::GRAVITY.end;
/// Size of a command datagram `tFriCmdData` in bytes.
pub const CMD_LEN: usize = field::cmd::CART_DAMPING.end;
/// `FRI_DATAGRAM_ID_MSR`.
pub const MSR_DATAGRAM_ID: u16 = 0x2006;
/// `FRI_DATAGRAM_ID_CMD`.
pub const CMD_DATAGRAM_ID: u16 = 0x1005;

const _: () = assert!(MSR_LEN == 916 && CMD_LEN == 376);

/// Command flag bits (`cmd.cmdFlags`, §3). Use the names, not the numbers.
pub mod cmd_flags {
    /// Selects `cmd.jntPos`.
    pub const JNT_POS: u32 = 0x0001;
    /// Selects `cmd.addJntTrq`.
    pub const JNT_TRQ: u32 = 0x0004;
    /// Selects `cmd.jntStiffness`.
    pub const JNT_STIFF: u32 = 0x0010;
    /// Selects `cmd.jntDamping`.
    pub const JNT_DAMP: u32 = 0x0020;
    /// Selects `cmd.cartPos`.
    pub const CART_POS: u32 = 0x0100;
    /// Selects `cmd.addTcpFT`.
    pub const TCP_FT: u32 = 0x0400;
    /// Selects `cmd.cartStiffness`.
    pub const CART_STIFF: u32 = 0x1000;
    /// Selects `cmd.cartDamping`.
    pub const CART_DAMP: u32 = 0x2000;
    /// Every bit the KRC supports (JNTVEL 0x2 and CARTVEL 0x200 are reserved, "not supported").
    pub const SUPPORTED: u32 =
        JNT_POS | JNT_TRQ | JNT_STIFF | JNT_DAMP | CART_POS | TCP_FT | CART_STIFF | CART_DAMP;
    /// Position control.
    pub const POSITION: u32 = JNT_POS;
    /// Joint impedance control.
    pub const JNT_IMPEDANCE: u32 = JNT_POS | JNT_STIFF | JNT_DAMP | JNT_TRQ;
    /// Cartesian impedance control.
    pub const CART_IMPEDANCE: u32 = CART_POS | CART_STIFF | CART_DAMP | TCP_FT;
}

/// The joint-space mass matrix type.
pub type Matrix7 = SMatrix<f32, 7, 7>;
/// The 6×7 geometric Jacobian type.
pub type Jacobian = SMatrix<f32, 6, 7>;

// ---------------------------------------------------------------------------------------------
// Little-endian primitives. Each takes a slice of exactly the field's length (the views slice
// with the field ranges); `chunks_exact` keeps them panic-free even if that were ever violated.

trait WireValue: Sized {
    fn read(b: &[u8]) -> Self;
    fn write(&self, b: &mut [u8]);
}

impl WireValue for u16 {
    #[inline]
    fn read(b: &[u8]) -> Self {
        match b {
            [a, c, ..] => u16::from_le_bytes([*a, *c]),
            _ => 0,
        }
    }
    #[inline]
    fn write(&self, b: &mut [u8]) {
        for (d, s) in b.iter_mut().zip(self.to_le_bytes()) {
            *d = s;
        }
    }
}

macro_rules! wire_word {
    ($ty:ty) => {
        impl WireValue for $ty {
            #[inline]
            fn read(b: &[u8]) -> Self {
                match b {
                    [a, c, d, e, ..] => <$ty>::from_le_bytes([*a, *c, *d, *e]),
                    _ => <$ty>::default(),
                }
            }
            #[inline]
            fn write(&self, b: &mut [u8]) {
                for (d, s) in b.iter_mut().zip(self.to_le_bytes()) {
                    *d = s;
                }
            }
        }
        impl<const N: usize> WireValue for [$ty; N] {
            #[inline]
            fn read(b: &[u8]) -> Self {
                let mut out = [<$ty>::default(); N];
                for (o, c) in out.iter_mut().zip(b.chunks_exact(4)) {
                    *o = <$ty>::from_le_bytes([c[0], c[1], c[2], c[3]]);
                }
                out
            }
            #[inline]
            fn write(&self, b: &mut [u8]) {
                for (c, v) in b.chunks_exact_mut(4).zip(self.iter()) {
                    c.copy_from_slice(&v.to_le_bytes());
                }
            }
        }
    };
}
wire_word!(u32);
wire_word!(i32);
wire_word!(f32);

/// Generates one getter (on `AsRef`) and one setter (on `AsMut`) per field.
macro_rules! view_fields {
    ($view:ident { $( $(#[$doc:meta])* $get:ident, $set:ident : $ty:ty = $range:expr ; )* }) => {
        impl<T: AsRef<[u8]>> $view<T> {
            $(
                $(#[$doc])*
                #[doc = concat!("\n\nBytes `", stringify!($range), "`.")]
                #[inline]
                #[must_use]
                pub fn $get(&self) -> $ty {
                    <$ty as WireValue>::read(&self.buffer.as_ref()[$range])
                }
            )*
        }
        impl<T: AsRef<[u8]> + AsMut<[u8]>> $view<T> {
            $(
                #[doc = concat!("Writes the field read by [`Self::", stringify!($get), "`].")]
                #[inline]
                pub fn $set(&mut self, value: $ty) {
                    WireValue::write(&value, &mut self.buffer.as_mut()[$range]);
                }
            )*
        }
    };
}

// ---------------------------------------------------------------------------------------------
// Views.

/// A read (and, with `AsMut`, write) view over a measurement datagram (§4).
///
/// Contract: built by [`MsrPacket::new_checked`] the buffer is exactly [`MSR_LEN`] bytes long and
/// no accessor panics. [`MsrPacket::new_unchecked`] skips the check; accessors then panic on a
/// shorter buffer (use it only on a buffer you sized yourself).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MsrPacket<T: AsRef<[u8]>> {
    buffer: T,
}

impl<T: AsRef<[u8]>> MsrPacket<T> {
    /// Wraps `buffer` after checking that it is exactly [`MSR_LEN`] bytes.
    pub fn new_checked(buffer: T) -> Result<Self, DecodeError> {
        let got = buffer.as_ref().len();
        if got == MSR_LEN {
            Ok(Self { buffer })
        } else {
            Err(DecodeError::Length {
                expected: MSR_LEN,
                got,
            })
        }
    }
    /// Wraps `buffer` without a length check.
    pub const fn new_unchecked(buffer: T) -> Self {
        Self { buffer }
    }
    /// Returns the wrapped buffer.
    pub fn into_inner(self) -> T {
        self.buffer
    }
}

view_fields!(MsrPacket {
    /// `head.sendSeqCount`: the KRC's counter.
    send_seq, set_send_seq: u16 = field::SEND_SEQ;
    /// `head.reflSeqCount`: the KRC's copy of our last `sendSeqCount`.
    refl_seq, set_refl_seq: u16 = field::REFL_SEQ;
    /// `head.packetSize` (916 when valid).
    packet_size, set_packet_size: u16 = field::PACKET_SIZE;
    /// `head.datagramId` (`0x2006` when valid).
    datagram_id, set_datagram_id: u16 = field::DATAGRAM_ID;
    /// `krl.realData` = `$FRI_TO_REA[1..16]`.
    krl_real, set_krl_real: [f32; 16] = field::KRL_REAL;
    /// `krl.intData` = `$FRI_TO_INT[1..16]`.
    krl_int, set_krl_int: [i32; 16] = field::KRL_INT;
    /// `krl.boolData`: bit i = `$FRI_TO_BOOL[i+1]`.
    krl_bool, set_krl_bool: u16 = field::KRL_BOOL;
    /// `krl.fill` (padding, 0).
    krl_fill, set_krl_fill: u16 = field::KRL_FILL;
    /// `intf.timestamp` in s.
    timestamp, set_timestamp: f32 = field::msr::TIMESTAMP;
    /// `intf.state`, raw (0 OFF, 1 MON, 2 CMD).
    state_raw, set_state_raw: u16 = field::msr::STATE;
    /// `intf.quality`, raw (0..=3).
    quality_raw, set_quality_raw: u16 = field::msr::QUALITY;
    /// `intf.desiredMsrSampleTime` in s.
    desired_msr_sample_time, set_desired_msr_sample_time: f32 = field::msr::DESIRED_MSR_SAMPLE_TIME;
    /// `intf.desiredCmdSampleTime` in s.
    desired_cmd_sample_time, set_desired_cmd_sample_time: f32 = field::msr::DESIRED_CMD_SAMPLE_TIME;
    /// `intf.safetyLimits`.
    safety_limits, set_safety_limits: f32 = field::msr::SAFETY_LIMITS;
    /// `intf.stat.answerRate`.
    answer_rate, set_answer_rate: f32 = field::msr::ANSWER_RATE;
    /// `intf.stat.latency` in s.
    latency, set_latency: f32 = field::msr::LATENCY;
    /// `intf.stat.jitter` in s.
    jitter, set_jitter: f32 = field::msr::JITTER;
    /// `intf.stat.missRate`.
    miss_rate, set_miss_rate: f32 = field::msr::MISS_RATE;
    /// `intf.stat.missCounter`.
    miss_counter, set_miss_counter: u32 = field::msr::MISS_COUNTER;
    /// `robot.power` (bit per drive; 0 = all off).
    power, set_power: u16 = field::msr::POWER;
    /// `robot.control` (FRI_CTRL).
    control, set_control: u16 = field::msr::CONTROL;
    /// `robot.error`.
    error, set_error: u16 = field::msr::ERROR;
    /// `robot.warning`.
    warning, set_warning: u16 = field::msr::WARNING;
    /// `robot.temperature`.
    temperature, set_temperature: [f32; 7] = field::msr::TEMPERATURE;
    /// `data.msrJntPos` in rad.
    msr_jnt_pos, set_msr_jnt_pos: [f32; 7] = field::msr::MSR_JNT_POS;
    /// `data.msrCartPos`: 3×4 row-major frame.
    msr_cart_pos, set_msr_cart_pos: [f32; 12] = field::msr::MSR_CART_POS;
    /// `data.cmdJntPos` in rad.
    cmd_jnt_pos, set_cmd_jnt_pos: [f32; 7] = field::msr::CMD_JNT_POS;
    /// `data.cmdJntPosFriOffset` in rad.
    cmd_jnt_pos_fri_offset, set_cmd_jnt_pos_fri_offset: [f32; 7] = field::msr::CMD_JNT_POS_FRI_OFFSET;
    /// `data.cmdCartPos`: 3×4 row-major frame.
    cmd_cart_pos, set_cmd_cart_pos: [f32; 12] = field::msr::CMD_CART_POS;
    /// `data.cmdCartPosFriOffset`.
    cmd_cart_pos_fri_offset, set_cmd_cart_pos_fri_offset: [f32; 12] = field::msr::CMD_CART_POS_FRI_OFFSET;
    /// `data.msrJntTrq` in Nm.
    msr_jnt_trq, set_msr_jnt_trq: [f32; 7] = field::msr::MSR_JNT_TRQ;
    /// `data.estExtJntTrq` in Nm.
    est_ext_jnt_trq, set_est_ext_jnt_trq: [f32; 7] = field::msr::EST_EXT_JNT_TRQ;
    /// `data.estExtTcpFT` in **wire order** `[Fx, Fy, Fz, Tz, Ty, Tx]`.
    est_ext_tcp_ft, set_est_ext_tcp_ft: [f32; 6] = field::msr::EST_EXT_TCP_FT;
    /// `data.jacobian`, row-major 6×7, rows `[X, Y, Z, RZ, RY, RX]`.
    jacobian, set_jacobian: [f32; 42] = field::msr::JACOBIAN;
    /// `data.massMatrix`, row-major 7×7.
    mass_matrix, set_mass_matrix: [f32; 49] = field::msr::MASS_MATRIX;
    /// `data.gravity`: per-joint gravity torques in Nm.
    gravity, set_gravity: [f32; 7] = field::msr::GRAVITY;
});

/// A read (and, with `AsMut`, write) view over a command datagram (§5). Same contract as
/// [`MsrPacket`], with [`CMD_LEN`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CmdPacket<T: AsRef<[u8]>> {
    buffer: T,
}

impl<T: AsRef<[u8]>> CmdPacket<T> {
    /// Wraps `buffer` after checking that it is exactly [`CMD_LEN`] bytes.
    pub fn new_checked(buffer: T) -> Result<Self, DecodeError> {
        let got = buffer.as_ref().len();
        if got == CMD_LEN {
            Ok(Self { buffer })
        } else {
            Err(DecodeError::Length {
                expected: CMD_LEN,
                got,
            })
        }
    }
    /// Wraps `buffer` without a length check.
    pub const fn new_unchecked(buffer: T) -> Self {
        Self { buffer }
    }
    /// Returns the wrapped buffer.
    pub fn into_inner(self) -> T {
        self.buffer
    }
}

view_fields!(CmdPacket {
    /// `head.sendSeqCount`: our counter.
    send_seq, set_send_seq: u16 = field::SEND_SEQ;
    /// `head.reflSeqCount`: copy of the answered measurement's `sendSeqCount`.
    refl_seq, set_refl_seq: u16 = field::REFL_SEQ;
    /// `head.packetSize` (376 when valid).
    packet_size, set_packet_size: u16 = field::PACKET_SIZE;
    /// `head.datagramId` (`0x1005` when valid).
    datagram_id, set_datagram_id: u16 = field::DATAGRAM_ID;
    /// `krl.realData` = `$FRI_FRM_REA[1..16]`.
    krl_real, set_krl_real: [f32; 16] = field::KRL_REAL;
    /// `krl.intData` = `$FRI_FRM_INT[1..16]`.
    krl_int, set_krl_int: [i32; 16] = field::KRL_INT;
    /// `krl.boolData`: bit i = `$FRI_FRM_BOOL[i+1]`.
    krl_bool, set_krl_bool: u16 = field::KRL_BOOL;
    /// `krl.fill` (padding, 0).
    krl_fill, set_krl_fill: u16 = field::KRL_FILL;
    /// `cmd.cmdFlags` (see [`cmd_flags`]).
    cmd_flags, set_cmd_flags: u32 = field::cmd::CMD_FLAGS;
    /// `cmd.jntPos` in rad.
    jnt_pos, set_jnt_pos: [f32; 7] = field::cmd::JNT_POS;
    /// `cmd.cartPos`: 3×4 row-major frame.
    cart_pos, set_cart_pos: [f32; 12] = field::cmd::CART_POS;
    /// `cmd.addJntTrq` in Nm.
    add_jnt_trq, set_add_jnt_trq: [f32; 7] = field::cmd::ADD_JNT_TRQ;
    /// `cmd.addTcpFT` in **wire order** `[Fx, Fy, Fz, Tz, Ty, Tx]`.
    add_tcp_ft, set_add_tcp_ft: [f32; 6] = field::cmd::ADD_TCP_FT;
    /// `cmd.jntStiffness` in Nm/rad.
    jnt_stiffness, set_jnt_stiffness: [f32; 7] = field::cmd::JNT_STIFFNESS;
    /// `cmd.jntDamping`, normalised.
    jnt_damping, set_jnt_damping: [f32; 7] = field::cmd::JNT_DAMPING;
    /// `cmd.cartStiffness` `[Cx, Cy, Cz, Ca(Rz), Cb(Ry), Cc(Rx)]`.
    cart_stiffness, set_cart_stiffness: [f32; 6] = field::cmd::CART_STIFFNESS;
    /// `cmd.cartDamping` `[Dx, Dy, Dz, Da(Rz), Db(Ry), Dc(Rx)]`, normalised.
    cart_damping, set_cart_damping: [f32; 6] = field::cmd::CART_DAMPING;
});

// ---------------------------------------------------------------------------------------------
// Errors.

/// Why a datagram was rejected. Every variant names the field and byte offset where known.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum DecodeError {
    /// The datagram is not exactly one struct long.
    #[error("datagram is {got} B long, expected exactly {expected} B")]
    Length {
        /// Required length.
        expected: usize,
        /// Received length.
        got: usize,
    },
    /// `head.datagramId` is not the expected id.
    #[error("head.datagramId at byte {offset} is {got:#06x}, expected {expected:#06x}")]
    DatagramId {
        /// Byte offset of the field.
        offset: usize,
        /// Required id.
        expected: u16,
        /// Found id.
        got: u16,
    },
    /// `head.packetSize` does not match the struct size.
    #[error("head.packetSize at byte {offset} is {got}, expected {expected}")]
    PacketSize {
        /// Byte offset of the field.
        offset: usize,
        /// Required size.
        expected: u16,
        /// Found size.
        got: u16,
    },
    /// `intf.state` is outside 0..=2.
    #[error("intf.state at byte {offset} is {value}, valid 0 (OFF), 1 (MON), 2 (CMD)")]
    State {
        /// Byte offset of the field.
        offset: usize,
        /// Found raw value.
        value: u16,
    },
    /// `intf.quality` is outside 0..=3.
    #[error("intf.quality at byte {offset} is {value}, valid 0..=3 (UNACCEPTABLE..PERFECT)")]
    Quality {
        /// Byte offset of the field.
        offset: usize,
        /// Found raw value.
        value: u16,
    },
    /// A float is NaN or infinite.
    #[error("{field}[{index}] at byte {offset} is {value} (not finite)")]
    NonFinite {
        /// Spec name of the field, e.g. `data.estExtTcpFT`.
        field: &'static str,
        /// Element index within the field (0 for scalars).
        index: usize,
        /// Byte offset of the element.
        offset: usize,
        /// The value found.
        value: f32,
    },
}

/// A small `Copy` classification of [`DecodeError`], for per-reason counters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum RejectReason {
    /// Shorter than the struct.
    TooShort,
    /// Longer than the struct (a receive buffer larger than the struct makes this visible).
    Oversized,
    /// Wrong `datagramId`.
    DatagramId,
    /// Wrong `packetSize`.
    PacketSize,
    /// `state` out of range.
    State,
    /// `quality` out of range.
    Quality,
    /// A NaN or infinite float.
    NonFinite,
}

impl RejectReason {
    /// Every reason, in a stable order (index = counter slot).
    pub const ALL: [RejectReason; 7] = [
        RejectReason::TooShort,
        RejectReason::Oversized,
        RejectReason::DatagramId,
        RejectReason::PacketSize,
        RejectReason::State,
        RejectReason::Quality,
        RejectReason::NonFinite,
    ];
    /// A stable snake_case name for counters and logs.
    #[must_use]
    pub const fn as_str(self) -> &'static str {
        match self {
            RejectReason::TooShort => "too_short",
            RejectReason::Oversized => "oversized",
            RejectReason::DatagramId => "datagram_id",
            RejectReason::PacketSize => "packet_size",
            RejectReason::State => "state",
            RejectReason::Quality => "quality",
            RejectReason::NonFinite => "non_finite",
        }
    }
    /// Position in [`RejectReason::ALL`].
    #[must_use]
    pub const fn index(self) -> usize {
        self as usize
    }
}

impl fmt::Display for RejectReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl DecodeError {
    /// The counter class of this error.
    #[must_use]
    pub const fn kind(&self) -> RejectReason {
        match self {
            DecodeError::Length { expected, got } => {
                if *got < *expected {
                    RejectReason::TooShort
                } else {
                    RejectReason::Oversized
                }
            }
            DecodeError::DatagramId { .. } => RejectReason::DatagramId,
            DecodeError::PacketSize { .. } => RejectReason::PacketSize,
            DecodeError::State { .. } => RejectReason::State,
            DecodeError::Quality { .. } => RejectReason::Quality,
            DecodeError::NonFinite { .. } => RejectReason::NonFinite,
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Enumerations.

/// `intf.state` (FRI_STATE). INVALID (-1) is local-only and never valid on the wire.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum FriState {
    /// 0: no active interface.
    Off,
    /// 1: monitor mode; commands are not executed.
    Mon,
    /// 2: command mode; commands selected by `cmdFlags` are executed.
    Cmd,
}

impl FriState {
    /// Decodes the wire value.
    #[must_use]
    pub const fn from_wire(v: u16) -> Option<Self> {
        match v {
            0 => Some(FriState::Off),
            1 => Some(FriState::Mon),
            2 => Some(FriState::Cmd),
            _ => None,
        }
    }
    /// The wire value.
    #[must_use]
    pub const fn to_wire(self) -> u16 {
        match self {
            FriState::Off => 0,
            FriState::Mon => 1,
            FriState::Cmd => 2,
        }
    }
    /// KRL-style name.
    #[must_use]
    pub const fn as_str(self) -> &'static str {
        match self {
            FriState::Off => "OFF",
            FriState::Mon => "MON",
            FriState::Cmd => "CMD",
        }
    }
}

impl fmt::Display for FriState {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// `intf.quality` (FRI_QUALITY); ordered from worst to best.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum FriQuality {
    /// 0: commanding not allowed.
    Unacceptable,
    /// 1: commanding allowed.
    Bad,
    /// 2: commanding allowed.
    Ok,
    /// 3: commanding allowed; KRL usually waits for this before `friStart`.
    Perfect,
}

impl FriQuality {
    /// Decodes the wire value.
    #[must_use]
    pub const fn from_wire(v: u16) -> Option<Self> {
        match v {
            0 => Some(FriQuality::Unacceptable),
            1 => Some(FriQuality::Bad),
            2 => Some(FriQuality::Ok),
            3 => Some(FriQuality::Perfect),
            _ => None,
        }
    }
    /// The wire value.
    #[must_use]
    pub const fn to_wire(self) -> u16 {
        self as u16
    }
    /// Whether the header marks this quality as "commanding is allowed".
    #[must_use]
    pub const fn commanding_allowed(self) -> bool {
        !matches!(self, FriQuality::Unacceptable)
    }
    /// KRL-style name.
    #[must_use]
    pub const fn as_str(self) -> &'static str {
        match self {
            FriQuality::Unacceptable => "UNACCEPTABLE",
            FriQuality::Bad => "BAD",
            FriQuality::Ok => "OK",
            FriQuality::Perfect => "PERFECT",
        }
    }
}

impl fmt::Display for FriQuality {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

// ---------------------------------------------------------------------------------------------
// Typed values.

/// The KRL exchange block `tFriKrlData` (same layout both ways). C index = KRL index − 1.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct KrlData {
    /// `realData[16]`.
    pub real: [f32; 16],
    /// `intData[16]`.
    pub int: [i32; 16],
    /// `boolData`: bit i = KRL bool i+1.
    pub bools: u16,
}

impl KrlData {
    /// KRL bool `krl_index` (1..=16); `None` outside that range.
    #[must_use]
    pub const fn bool(&self, krl_index: usize) -> Option<bool> {
        if krl_index >= 1 && krl_index <= 16 {
            Some(self.bools & (1 << (krl_index - 1)) != 0)
        } else {
            None
        }
    }
    /// Sets KRL bool `krl_index` (1..=16); returns `false` (and changes nothing) outside it.
    pub const fn set_bool(&mut self, krl_index: usize, value: bool) -> bool {
        if krl_index >= 1 && krl_index <= 16 {
            let bit = 1u16 << (krl_index - 1);
            if value {
                self.bools |= bit;
            } else {
                self.bools &= !bit;
            }
            true
        } else {
            false
        }
    }
}

/// `intf.stat`: statistics over the last 100 packets.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct IntfStat {
    /// `answerRate` (close to 1 when healthy).
    pub answer_rate: f32,
    /// `latency` in s.
    pub latency: f32,
    /// `jitter` in s.
    pub jitter: f32,
    /// `missRate`.
    pub miss_rate: f32,
    /// `missCounter`: total answers missed.
    pub miss_counter: u32,
}

/// Identity 3×4 frame, row-major.
pub const IDENTITY_FRAME: [f32; 12] = [1., 0., 0., 0., 0., 1., 0., 0., 0., 0., 1., 0.];

/// Every field of a measurement datagram (§4), decoded.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MsrRepr {
    /// `head.sendSeqCount`.
    pub send_seq: u16,
    /// `head.reflSeqCount`.
    pub refl_seq: u16,
    /// `krl.*` (`$FRI_TO_*`).
    pub krl: KrlData,
    /// `intf.timestamp` in s.
    pub timestamp: f32,
    /// `intf.state`.
    pub state: FriState,
    /// `intf.quality`.
    pub quality: FriQuality,
    /// `intf.desiredMsrSampleTime` in s.
    pub desired_msr_sample_time: f32,
    /// `intf.desiredCmdSampleTime` in s.
    pub desired_cmd_sample_time: f32,
    /// `intf.safetyLimits`.
    pub safety_limits: f32,
    /// `intf.stat`.
    pub stat: IntfStat,
    /// `robot.power` (0 = drives off).
    pub power: u16,
    /// `robot.control` (FRI_CTRL).
    pub control: u16,
    /// `robot.error`.
    pub error: u16,
    /// `robot.warning`.
    pub warning: u16,
    /// `robot.temperature`.
    pub temperature: [f32; 7],
    /// `data.msrJntPos` in rad.
    pub msr_jnt_pos: [f32; 7],
    /// `data.msrCartPos`, 3×4 row-major.
    pub msr_cart_pos: [f32; 12],
    /// `data.cmdJntPos` in rad.
    pub cmd_jnt_pos: [f32; 7],
    /// `data.cmdJntPosFriOffset` in rad.
    pub cmd_jnt_pos_fri_offset: [f32; 7],
    /// `data.cmdCartPos`, 3×4 row-major.
    pub cmd_cart_pos: [f32; 12],
    /// `data.cmdCartPosFriOffset`, 3×4 row-major.
    pub cmd_cart_pos_fri_offset: [f32; 12],
    /// `data.msrJntTrq` in Nm.
    pub msr_jnt_trq: [f32; 7],
    /// `data.estExtJntTrq` in Nm.
    pub est_ext_jnt_trq: [f32; 7],
    /// `data.estExtTcpFT`, **wire order** `[Fx, Fy, Fz, Tz, Ty, Tx]`; see [`MsrRepr::wrench`].
    pub est_ext_tcp_ft: [f32; 6],
    /// `data.jacobian`, row-major 6×7, rows `[X, Y, Z, RZ, RY, RX]`; see [`MsrRepr::jacobian`].
    pub jacobian: [f32; 42],
    /// `data.massMatrix`, row-major 7×7.
    pub mass_matrix: [f32; 49],
    /// `data.gravity`: gravity torques in Nm.
    pub gravity: [f32; 7],
}

impl Default for MsrRepr {
    /// A healthy MON baseline: zeros, state MON, quality PERFECT, 100 Hz (`friOpen(10)`),
    /// all drives on (0x7F), position control, answer rate 1, identity frames, identity
    /// mass matrix.
    fn default() -> Self {
        let mut mass = [0.0; 49];
        for i in 0..7 {
            mass[i * 8] = 1.0;
        }
        MsrRepr {
            send_seq: 0,
            refl_seq: 0,
            krl: KrlData::default(),
            timestamp: 0.0,
            state: FriState::Mon,
            quality: FriQuality::Perfect,
            desired_msr_sample_time: 0.01,
            desired_cmd_sample_time: 0.01,
            safety_limits: 1.0,
            stat: IntfStat {
                answer_rate: 1.0,
                ..IntfStat::default()
            },
            power: 0x7F,
            control: 1,
            error: 0,
            warning: 0,
            temperature: [0.0; 7],
            msr_jnt_pos: [0.0; 7],
            msr_cart_pos: IDENTITY_FRAME,
            cmd_jnt_pos: [0.0; 7],
            cmd_jnt_pos_fri_offset: [0.0; 7],
            cmd_cart_pos: IDENTITY_FRAME,
            cmd_cart_pos_fri_offset: [0.0; 12],
            msr_jnt_trq: [0.0; 7],
            est_ext_jnt_trq: [0.0; 7],
            est_ext_tcp_ft: [0.0; 6],
            jacobian: [0.0; 42],
            mass_matrix: mass,
            gravity: [0.0; 7],
        }
    }
}

/// Float fields of the measurement, for the finiteness check (name, bytes).
const MSR_FLOATS: [(&str, Range<usize>); 22] = [
    ("krl.realData", field::KRL_REAL),
    ("intf.timestamp", field::msr::TIMESTAMP),
    (
        "intf.desiredMsrSampleTime",
        field::msr::DESIRED_MSR_SAMPLE_TIME,
    ),
    (
        "intf.desiredCmdSampleTime",
        field::msr::DESIRED_CMD_SAMPLE_TIME,
    ),
    ("intf.safetyLimits", field::msr::SAFETY_LIMITS),
    ("intf.stat.answerRate", field::msr::ANSWER_RATE),
    ("intf.stat.latency", field::msr::LATENCY),
    ("intf.stat.jitter", field::msr::JITTER),
    ("intf.stat.missRate", field::msr::MISS_RATE),
    ("robot.temperature", field::msr::TEMPERATURE),
    ("data.msrJntPos", field::msr::MSR_JNT_POS),
    ("data.msrCartPos", field::msr::MSR_CART_POS),
    ("data.cmdJntPos", field::msr::CMD_JNT_POS),
    (
        "data.cmdJntPosFriOffset",
        field::msr::CMD_JNT_POS_FRI_OFFSET,
    ),
    ("data.cmdCartPos", field::msr::CMD_CART_POS),
    (
        "data.cmdCartPosFriOffset",
        field::msr::CMD_CART_POS_FRI_OFFSET,
    ),
    ("data.msrJntTrq", field::msr::MSR_JNT_TRQ),
    ("data.estExtJntTrq", field::msr::EST_EXT_JNT_TRQ),
    ("data.estExtTcpFT", field::msr::EST_EXT_TCP_FT),
    ("data.jacobian", field::msr::JACOBIAN),
    ("data.massMatrix", field::msr::MASS_MATRIX),
    ("data.gravity", field::msr::GRAVITY),
];

/// Float fields of the command, for the finiteness check.
const CMD_FLOATS: [(&str, Range<usize>); 9] = [
    ("krl.realData", field::KRL_REAL),
    ("cmd.jntPos", field::cmd::JNT_POS),
    ("cmd.cartPos", field::cmd::CART_POS),
    ("cmd.addJntTrq", field::cmd::ADD_JNT_TRQ),
    ("cmd.addTcpFT", field::cmd::ADD_TCP_FT),
    ("cmd.jntStiffness", field::cmd::JNT_STIFFNESS),
    ("cmd.jntDamping", field::cmd::JNT_DAMPING),
    ("cmd.cartStiffness", field::cmd::CART_STIFFNESS),
    ("cmd.cartDamping", field::cmd::CART_DAMPING),
];

/// Checks every binary32 in `fields` for NaN/inf. `buf` must be the full datagram.
#[inline]
fn check_finite(buf: &[u8], fields: &[(&'static str, Range<usize>)]) -> Result<(), DecodeError> {
    for (name, range) in fields {
        let Some(bytes) = buf.get(range.clone()) else {
            continue; // unreachable after the length check; never index out of bounds
        };
        // Fast path without early exit (vectorises): exponent all ones = inf or NaN.
        let bad = bytes.chunks_exact(4).fold(false, |acc, c| {
            acc | (u32::from_le_bytes([c[0], c[1], c[2], c[3]]) & 0x7f80_0000 == 0x7f80_0000)
        });
        if !bad {
            continue;
        }
        for (index, c) in bytes.chunks_exact(4).enumerate() {
            let bits = u32::from_le_bytes([c[0], c[1], c[2], c[3]]);
            if bits & 0x7f80_0000 == 0x7f80_0000 {
                return Err(DecodeError::NonFinite {
                    field: name,
                    index,
                    offset: range.start + 4 * index,
                    value: f32::from_bits(bits),
                });
            }
        }
    }
    Ok(())
}

fn check_header(buf: &[u8], len: usize, id: u16) -> Result<(), DecodeError> {
    if buf.len() != len {
        return Err(DecodeError::Length {
            expected: len,
            got: buf.len(),
        });
    }
    let got_id = u16::read(&buf[field::DATAGRAM_ID]);
    if got_id != id {
        return Err(DecodeError::DatagramId {
            offset: field::DATAGRAM_ID.start,
            expected: id,
            got: got_id,
        });
    }
    let size = u16::read(&buf[field::PACKET_SIZE]);
    // `len` is 916 or 376, both fit in u16.
    let expected = len as u16;
    if size != expected {
        return Err(DecodeError::PacketSize {
            offset: field::PACKET_SIZE.start,
            expected,
            got: size,
        });
    }
    Ok(())
}

impl MsrRepr {
    /// Validates and decodes a measurement datagram.
    ///
    /// Checks, in order: length == [`MSR_LEN`], `datagramId` == [`MSR_DATAGRAM_ID`],
    /// `packetSize` == 916, `state` ∈ 0..=2, `quality` ∈ 0..=3, every float finite (wire
    /// order; the first offender is reported). Never panics, never allocates.
    pub fn parse(buf: &[u8]) -> Result<MsrRepr, DecodeError> {
        check_header(buf, MSR_LEN, MSR_DATAGRAM_ID)?;
        let p = MsrPacket::new_unchecked(buf);
        let state = FriState::from_wire(p.state_raw()).ok_or(DecodeError::State {
            offset: field::msr::STATE.start,
            value: p.state_raw(),
        })?;
        let quality = FriQuality::from_wire(p.quality_raw()).ok_or(DecodeError::Quality {
            offset: field::msr::QUALITY.start,
            value: p.quality_raw(),
        })?;
        check_finite(buf, &MSR_FLOATS)?;
        Ok(MsrRepr {
            send_seq: p.send_seq(),
            refl_seq: p.refl_seq(),
            krl: KrlData {
                real: p.krl_real(),
                int: p.krl_int(),
                bools: p.krl_bool(),
            },
            timestamp: p.timestamp(),
            state,
            quality,
            desired_msr_sample_time: p.desired_msr_sample_time(),
            desired_cmd_sample_time: p.desired_cmd_sample_time(),
            safety_limits: p.safety_limits(),
            stat: IntfStat {
                answer_rate: p.answer_rate(),
                latency: p.latency(),
                jitter: p.jitter(),
                miss_rate: p.miss_rate(),
                miss_counter: p.miss_counter(),
            },
            power: p.power(),
            control: p.control(),
            error: p.error(),
            warning: p.warning(),
            temperature: p.temperature(),
            msr_jnt_pos: p.msr_jnt_pos(),
            msr_cart_pos: p.msr_cart_pos(),
            cmd_jnt_pos: p.cmd_jnt_pos(),
            cmd_jnt_pos_fri_offset: p.cmd_jnt_pos_fri_offset(),
            cmd_cart_pos: p.cmd_cart_pos(),
            cmd_cart_pos_fri_offset: p.cmd_cart_pos_fri_offset(),
            msr_jnt_trq: p.msr_jnt_trq(),
            est_ext_jnt_trq: p.est_ext_jnt_trq(),
            est_ext_tcp_ft: p.est_ext_tcp_ft(),
            jacobian: p.jacobian(),
            mass_matrix: p.mass_matrix(),
            gravity: p.gravity(),
        })
    }

    /// Writes every byte of `buf`: header (with `packetSize` 916 and id `0x2006`), `krl.fill` = 0
    /// and all fields. Never allocates. (Used by emulators; the daemon only parses.)
    pub fn emit(&self, buf: &mut [u8; MSR_LEN]) {
        let mut p = MsrPacket::new_unchecked(&mut buf[..]);
        p.set_send_seq(self.send_seq);
        p.set_refl_seq(self.refl_seq);
        p.set_packet_size(MSR_LEN as u16);
        p.set_datagram_id(MSR_DATAGRAM_ID);
        p.set_krl_real(self.krl.real);
        p.set_krl_int(self.krl.int);
        p.set_krl_bool(self.krl.bools);
        p.set_krl_fill(0);
        p.set_timestamp(self.timestamp);
        p.set_state_raw(self.state.to_wire());
        p.set_quality_raw(self.quality.to_wire());
        p.set_desired_msr_sample_time(self.desired_msr_sample_time);
        p.set_desired_cmd_sample_time(self.desired_cmd_sample_time);
        p.set_safety_limits(self.safety_limits);
        p.set_answer_rate(self.stat.answer_rate);
        p.set_latency(self.stat.latency);
        p.set_jitter(self.stat.jitter);
        p.set_miss_rate(self.stat.miss_rate);
        p.set_miss_counter(self.stat.miss_counter);
        p.set_power(self.power);
        p.set_control(self.control);
        p.set_error(self.error);
        p.set_warning(self.warning);
        p.set_temperature(self.temperature);
        p.set_msr_jnt_pos(self.msr_jnt_pos);
        p.set_msr_cart_pos(self.msr_cart_pos);
        p.set_cmd_jnt_pos(self.cmd_jnt_pos);
        p.set_cmd_jnt_pos_fri_offset(self.cmd_jnt_pos_fri_offset);
        p.set_cmd_cart_pos(self.cmd_cart_pos);
        p.set_cmd_cart_pos_fri_offset(self.cmd_cart_pos_fri_offset);
        p.set_msr_jnt_trq(self.msr_jnt_trq);
        p.set_est_ext_jnt_trq(self.est_ext_jnt_trq);
        p.set_est_ext_tcp_ft(self.est_ext_tcp_ft);
        p.set_jacobian(self.jacobian);
        p.set_mass_matrix(self.mass_matrix);
        p.set_gravity(self.gravity);
    }

    /// The external TCP wrench in **natural order** `[Fx, Fy, Fz, Tx, Ty, Tz]` (N, Nm, in
    /// `$STIFFNESS.TASKFRAME`). The wire order is `[Fx, Fy, Fz, Tz, Ty, Tx]`.
    #[must_use]
    pub const fn wrench(&self) -> [f32; 6] {
        wire_to_natural(self.est_ext_tcp_ft)
    }

    /// Sets `est_ext_tcp_ft` from a natural-order wrench `[Fx, Fy, Fz, Tx, Ty, Tz]`.
    pub const fn set_wrench(&mut self, natural: [f32; 6]) {
        self.est_ext_tcp_ft = wire_to_natural(natural);
    }

    /// The Jacobian as on the wire: rows `[X, Y, Z, RZ, RY, RX]`, columns joints A1..A6
    /// (`J[i][j] = jacobian[i*7+j]`).
    #[must_use]
    pub fn jacobian_wire(&self) -> Jacobian {
        Jacobian::from_row_slice(&self.jacobian)
    }

    /// The Jacobian with rows in **natural order** `[X, Y, Z, RX, RY, RZ]`: wire rows 3 (RZ) and
    /// 5 (RX) swapped, as RCPRG's driver does. Rows 0..3 and 4 are unchanged.
    #[must_use]
    pub fn jacobian(&self) -> Jacobian {
        let mut j = self.jacobian_wire();
        j.swap_rows(3, 5);
        j
    }

    /// The measured TCP frame (`msrCartPos`) as a 3×4 matrix `[R | t]`.
    #[must_use]
    pub fn msr_cart_frame(&self) -> Matrix3x4<f32> {
        Matrix3x4::from_row_slice(&self.msr_cart_pos)
    }

    /// The KRC's commanded TCP frame (`cmdCartPos`) as a 3×4 matrix `[R | t]`.
    #[must_use]
    pub fn cmd_cart_frame(&self) -> Matrix3x4<f32> {
        Matrix3x4::from_row_slice(&self.cmd_cart_pos)
    }

    /// The measured TCP pose as an isometry, or `None` if the rotation part is not
    /// orthonormal within 1e-3 (a frame the KRC would never send).
    #[must_use]
    pub fn msr_cart_isometry(&self) -> Option<Isometry3<f32>> {
        frame_to_isometry(&self.msr_cart_pos)
    }

    /// The 7×7 joint-space mass matrix (row-major on the wire; symmetric).
    #[must_use]
    pub fn mass_matrix(&self) -> Matrix7 {
        Matrix7::from_row_slice(&self.mass_matrix)
    }

    /// The joint setpoint inside the robot, `cmdJntPos + cmdJntPosFriOffset`, the value to mirror
    /// in MON and with drives off. An element whose sum overflows to infinity falls back to
    /// `cmdJntPos` so the reply stays finite.
    #[must_use]
    pub fn mirrored_jnt_pos(&self) -> [f32; 7] {
        add_finite(&self.cmd_jnt_pos, &self.cmd_jnt_pos_fri_offset)
    }

    /// The Cartesian setpoint, `cmdCartPos + cmdCartPosFriOffset` element-wise (as the spec
    /// states it), with the same overflow fallback.
    #[must_use]
    pub fn mirrored_cart_pos(&self) -> [f32; 12] {
        add_finite(&self.cmd_cart_pos, &self.cmd_cart_pos_fri_offset)
    }
}

fn add_finite<const N: usize>(a: &[f32; N], b: &[f32; N]) -> [f32; N] {
    let mut out = *a;
    for (o, d) in out.iter_mut().zip(b) {
        let s = *o + *d;
        if s.is_finite() {
            *o = s;
        }
    }
    out
}

/// Swaps elements 3 and 5: the map is its own inverse.
const fn wire_to_natural(v: [f32; 6]) -> [f32; 6] {
    [v[0], v[1], v[2], v[5], v[4], v[3]]
}

fn frame_to_isometry(frame: &[f32; 12]) -> Option<Isometry3<f32>> {
    let m = Matrix3x4::from_row_slice(frame);
    let r: Matrix3<f32> = m.fixed_view::<3, 3>(0, 0).into_owned();
    let err = (r.transpose() * r - Matrix3::identity()).abs().max();
    if err.is_nan() || err > 1e-3 || r.determinant() <= 0.0 {
        return None;
    }
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    let q = UnitQuaternion::new_normalize(q.into_inner());
    Some(Isometry3::from_parts(
        Translation3::new(frame[3], frame[7], frame[11]),
        q,
    ))
}

impl fmt::Display for MsrRepr {
    /// One line: seq, state, quality, power and the natural-order wrench.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let w = self.wrench();
        write!(
            f,
            "msr seq={} refl={} t={:.3}s {}/{} power={:#04x} F=[{:.2} {:.2} {:.2}]N T=[{:.3} {:.3} {:.3}]Nm",
            self.send_seq,
            self.refl_seq,
            self.timestamp,
            self.state,
            self.quality,
            self.power,
            w[0],
            w[1],
            w[2],
            w[3],
            w[4],
            w[5]
        )
    }
}

/// Every field of a command datagram (§5).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CmdRepr {
    /// `head.sendSeqCount`: the remote's counter.
    pub send_seq: u16,
    /// `head.reflSeqCount`: the answered measurement's `sendSeqCount`.
    pub refl_seq: u16,
    /// `krl.*` (`$FRI_FRM_*`).
    pub krl: KrlData,
    /// `cmd.cmdFlags` (see [`cmd_flags`]).
    pub cmd_flags: u32,
    /// `cmd.jntPos` in rad.
    pub jnt_pos: [f32; 7],
    /// `cmd.cartPos`, 3×4 row-major.
    pub cart_pos: [f32; 12],
    /// `cmd.addJntTrq` in Nm.
    pub add_jnt_trq: [f32; 7],
    /// `cmd.addTcpFT`, **wire order** `[Fx, Fy, Fz, Tz, Ty, Tx]`.
    pub add_tcp_ft: [f32; 6],
    /// `cmd.jntStiffness` in Nm/rad.
    pub jnt_stiffness: [f32; 7],
    /// `cmd.jntDamping`, normalised.
    pub jnt_damping: [f32; 7],
    /// `cmd.cartStiffness` `[Cx, Cy, Cz (N/m), Ca(Rz), Cb(Ry), Cc(Rx) (Nm/rad)]`.
    pub cart_stiffness: [f32; 6],
    /// `cmd.cartDamping` `[Dx, Dy, Dz, Da(Rz), Db(Ry), Dc(Rx)]`, normalised.
    pub cart_damping: [f32; 6],
}

/// Default joint stiffness, Nm/rad (a moderate value the KRC accepts).
pub const DEFAULT_JNT_STIFFNESS: [f32; 7] = [1000.0; 7];
/// Default joint damping (normalised; 0.7 is the usual default).
pub const DEFAULT_JNT_DAMPING: [f32; 7] = [0.7; 7];
/// Default Cartesian stiffness: 2000 N/m translational, 200 Nm/rad rotational.
pub const DEFAULT_CART_STIFFNESS: [f32; 6] = [2000.0, 2000.0, 2000.0, 200.0, 200.0, 200.0];
/// Default Cartesian damping (normalised).
pub const DEFAULT_CART_DAMPING: [f32; 6] = [0.7; 6];

impl Default for CmdRepr {
    /// No flags, identity frame, zero setpoints and additive terms, valid default
    /// stiffness/damping ([`DEFAULT_JNT_STIFFNESS`] etc.).
    fn default() -> Self {
        CmdRepr {
            send_seq: 0,
            refl_seq: 0,
            krl: KrlData::default(),
            cmd_flags: 0,
            jnt_pos: [0.0; 7],
            cart_pos: IDENTITY_FRAME,
            add_jnt_trq: [0.0; 7],
            add_tcp_ft: [0.0; 6],
            jnt_stiffness: DEFAULT_JNT_STIFFNESS,
            jnt_damping: DEFAULT_JNT_DAMPING,
            cart_stiffness: DEFAULT_CART_STIFFNESS,
            cart_damping: DEFAULT_CART_DAMPING,
        }
    }
}

impl CmdRepr {
    /// Validates and decodes a command datagram: length == [`CMD_LEN`], `datagramId` ==
    /// [`CMD_DATAGRAM_ID`], `packetSize` == 376, every float finite. Never panics or allocates.
    pub fn parse(buf: &[u8]) -> Result<CmdRepr, DecodeError> {
        check_header(buf, CMD_LEN, CMD_DATAGRAM_ID)?;
        check_finite(buf, &CMD_FLOATS)?;
        let p = CmdPacket::new_unchecked(buf);
        Ok(CmdRepr {
            send_seq: p.send_seq(),
            refl_seq: p.refl_seq(),
            krl: KrlData {
                real: p.krl_real(),
                int: p.krl_int(),
                bools: p.krl_bool(),
            },
            cmd_flags: p.cmd_flags(),
            jnt_pos: p.jnt_pos(),
            cart_pos: p.cart_pos(),
            add_jnt_trq: p.add_jnt_trq(),
            add_tcp_ft: p.add_tcp_ft(),
            jnt_stiffness: p.jnt_stiffness(),
            jnt_damping: p.jnt_damping(),
            cart_stiffness: p.cart_stiffness(),
            cart_damping: p.cart_damping(),
        })
    }

    /// Writes every byte of `buf`: header (with `packetSize` 376 and id `0x1005`), `krl.fill` = 0
    /// and all fields. Never allocates.
    pub fn emit(&self, buf: &mut [u8; CMD_LEN]) {
        let mut p = CmdPacket::new_unchecked(&mut buf[..]);
        p.set_send_seq(self.send_seq);
        p.set_refl_seq(self.refl_seq);
        p.set_packet_size(CMD_LEN as u16);
        p.set_datagram_id(CMD_DATAGRAM_ID);
        p.set_krl_real(self.krl.real);
        p.set_krl_int(self.krl.int);
        p.set_krl_bool(self.krl.bools);
        p.set_krl_fill(0);
        p.set_cmd_flags(self.cmd_flags);
        p.set_jnt_pos(self.jnt_pos);
        p.set_cart_pos(self.cart_pos);
        p.set_add_jnt_trq(self.add_jnt_trq);
        p.set_add_tcp_ft(self.add_tcp_ft);
        p.set_jnt_stiffness(self.jnt_stiffness);
        p.set_jnt_damping(self.jnt_damping);
        p.set_cart_stiffness(self.cart_stiffness);
        p.set_cart_damping(self.cart_damping);
    }

    /// `add_tcp_ft` in natural order `[Fx, Fy, Fz, Tx, Ty, Tz]`.
    #[must_use]
    pub const fn add_wrench(&self) -> [f32; 6] {
        wire_to_natural(self.add_tcp_ft)
    }

    /// Sets `add_tcp_ft` from a natural-order wrench `[Fx, Fy, Fz, Tx, Ty, Tz]`.
    pub const fn set_add_wrench(&mut self, natural: [f32; 6]) {
        self.add_tcp_ft = wire_to_natural(natural);
    }

    /// The commanded frame (`cartPos`) as a 3×4 matrix `[R | t]`.
    #[must_use]
    pub fn cart_frame(&self) -> Matrix3x4<f32> {
        Matrix3x4::from_row_slice(&self.cart_pos)
    }
}

impl fmt::Display for CmdRepr {
    /// One line: seq, refl, flags and the joint setpoint.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let q = &self.jnt_pos;
        write!(
            f,
            "cmd seq={} refl={} flags={:#06x} q=[{:.4} {:.4} {:.4} {:.4} {:.4} {:.4} {:.4}]rad",
            self.send_seq, self.refl_seq, self.cmd_flags, q[0], q[1], q[2], q[3], q[4], q[5], q[6]
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lengths_derive_from_last_field() {
        assert_eq!(MSR_LEN, 916);
        assert_eq!(CMD_LEN, 376);
        assert_eq!(field::msr::EST_EXT_TCP_FT, 500..524);
        // Fields tile the datagrams without holes or overlap.
        let mut end = field::KRL_FILL.end;
        for (_, r) in MSR_FLOATS.iter().skip(1) {
            assert!(r.start >= end, "{r:?} overlaps");
            end = r.end;
        }
        assert_eq!(end, MSR_LEN);
    }

    #[test]
    fn view_rejects_wrong_length() {
        assert_eq!(
            MsrPacket::new_checked(&[0u8; 915][..]).unwrap_err().kind(),
            RejectReason::TooShort
        );
        assert_eq!(
            CmdPacket::new_checked(&[0u8; 377][..]).unwrap_err().kind(),
            RejectReason::Oversized
        );
        assert!(MsrPacket::new_checked(&[0u8; MSR_LEN][..]).is_ok());
    }

    #[test]
    fn msr_round_trip_default() {
        let m = MsrRepr::default();
        let mut buf = [0xAAu8; MSR_LEN];
        m.emit(&mut buf);
        assert_eq!(MsrRepr::parse(&buf), Ok(m));
    }

    #[test]
    fn wrench_order_swaps_torques() {
        let mut m = MsrRepr {
            est_ext_tcp_ft: [1., 2., 3., 4., 5., 6.],
            ..MsrRepr::default()
        };
        assert_eq!(m.wrench(), [1., 2., 3., 6., 5., 4.]);
        m.set_wrench([1., 2., 3., 6., 5., 4.]);
        assert_eq!(m.est_ext_tcp_ft, [1., 2., 3., 4., 5., 6.]);
    }

    #[test]
    fn isometry_rejects_non_rotation() {
        let mut m = MsrRepr::default();
        m.msr_cart_pos[3] = 0.5;
        let iso = m.msr_cart_isometry().expect("identity frame");
        assert_eq!(iso.translation.vector.x, 0.5);
        m.msr_cart_pos = [0.0; 12];
        assert!(m.msr_cart_isometry().is_none());
    }
}
