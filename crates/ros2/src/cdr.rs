//! XCDR1 little endian (`CDR_LE`), the encoding ROS 2 puts on the wire and in MCAP/rosbag2
//! files: a 4-byte encapsulation header `00 01 00 00`, then the fields in declaration order.
//!
//! Alignment is relative to the first byte after the encapsulation header (as Fast-CDR,
//! `rmw_zenoh`, `mcap_ros2` and `rosbags` do): every primitive aligns to its own size, `f64`,
//! `u64` and `i64` to 8. A string is a `u32` length that counts the terminating NUL, the bytes,
//! then the NUL. A sequence is a `u32` element count, then the elements. `docs/ros2.md` has the
//! byte offsets of our messages.

use thiserror::Error;

/// `00 01 00 00`: CDR, little endian, no options.
pub const ENCAPSULATION: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Why a payload could not be read. Offsets count from the first byte of the payload
/// (the encapsulation header included).
#[derive(Clone, Debug, Error, PartialEq, Eq)]
pub enum CdrError {
    /// The payload is shorter than the encapsulation header.
    #[error("{0} bytes: too short for a CDR message")]
    TooShort(usize),
    /// The encapsulation is not little-endian plain CDR.
    #[error("encapsulation {0:02x?} is not CDR_LE (00 01 00 00)")]
    NotCdrLe([u8; 4]),
    /// A field runs past the end of the payload.
    #[error("payload ends at byte {end} but {need} more bytes are needed at byte {at}")]
    Truncated {
        /// Length of the payload.
        end: usize,
        /// Bytes the field needs.
        need: usize,
        /// Where the field starts.
        at: usize,
    },
    /// A string whose length is 0 has no room for its terminating NUL.
    #[error("string at byte {0} has length 0 (no terminator)")]
    EmptyString(usize),
    /// A string is not UTF-8 or lacks its terminating NUL.
    #[error("string at byte {0} is not NUL-terminated UTF-8")]
    BadString(usize),
    /// A sequence claims more elements than the payload can hold.
    #[error("sequence length {0} exceeds the payload")]
    SequenceTooLong(usize),
    /// A `bool` byte other than 0 or 1.
    #[error("bool at byte {at} is {value}, not 0 or 1")]
    BadBool {
        /// Where the byte is.
        at: usize,
        /// What it holds.
        value: u8,
    },
    /// Bytes left after the last field.
    #[error("{0} bytes left after the last field")]
    TrailingBytes(usize),
}

/// `builtin_interfaces/msg/Time`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Time {
    /// Seconds since the Unix epoch.
    pub sec: i32,
    /// Nanoseconds, `0..1e9`.
    pub nanosec: u32,
}

impl Time {
    /// The stamp for `ns` since the epoch (times beyond year 2038 saturate `sec`).
    pub fn from_ns(ns: u64) -> Time {
        Time {
            sec: i32::try_from(ns / 1_000_000_000).unwrap_or(i32::MAX),
            nanosec: (ns % 1_000_000_000) as u32,
        }
    }

    /// Nanoseconds since the epoch; `None` for a negative stamp or nanosec >= 1e9.
    pub fn ns(&self) -> Option<u64> {
        if self.sec < 0 || self.nanosec >= 1_000_000_000 {
            return None;
        }
        Some(self.sec as u64 * 1_000_000_000 + u64::from(self.nanosec))
    }
}

/// A `std_msgs/msg/Header` (stamp + frame id), owned (decoders return it).
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Header {
    /// Seconds of the stamp.
    pub sec: i32,
    /// Nanoseconds of the stamp.
    pub nanosec: u32,
    /// The frame id.
    pub frame_id: String,
}

impl Header {
    /// The header for `ns` since the epoch (times beyond year 2038 saturate `sec`).
    pub fn from_ns(ns: u64, frame_id: &str) -> Header {
        let t = Time::from_ns(ns);
        Header {
            sec: t.sec,
            nanosec: t.nanosec,
            frame_id: frame_id.to_string(),
        }
    }

    /// Nanoseconds of the stamp; `None` for a negative stamp or nanosec >= 1e9.
    pub fn ns(&self) -> Option<u64> {
        self.stamp().ns()
    }

    /// The stamp alone.
    pub fn stamp(&self) -> Time {
        Time {
            sec: self.sec,
            nanosec: self.nanosec,
        }
    }
}

/// Serialises into a reusable buffer: [`CdrWriter::new`] clears it and writes the
/// encapsulation header; once the buffer has grown to the largest message, writing allocates
/// nothing.
#[derive(Debug)]
pub struct CdrWriter<'a> {
    buf: &'a mut Vec<u8>,
}

impl<'a> CdrWriter<'a> {
    /// Starts a message in `buf` (cleared first).
    pub fn new(buf: &'a mut Vec<u8>) -> Self {
        buf.clear();
        buf.extend_from_slice(&ENCAPSULATION);
        CdrWriter { buf }
    }
    fn align(&mut self, n: usize) {
        let pos = self.buf.len() - ENCAPSULATION.len();
        let pad = (n - pos % n) % n;
        self.buf.extend(std::iter::repeat_n(0u8, pad));
    }
    /// `uint8` / `byte` / `char`.
    pub fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }
    /// `bool`: one byte, 0 or 1.
    pub fn bool(&mut self, v: bool) {
        self.buf.push(u8::from(v));
    }
    /// `uint16`.
    pub fn u16(&mut self, v: u16) {
        self.align(2);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    /// `uint32`.
    pub fn u32(&mut self, v: u32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    /// `int32`.
    pub fn i32(&mut self, v: i32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    /// `uint64`.
    pub fn u64(&mut self, v: u64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    /// `float32`.
    pub fn f32(&mut self, v: f32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    /// `float64`.
    pub fn f64(&mut self, v: f64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    /// `string`: length with the NUL, bytes, NUL.
    pub fn string(&mut self, s: &str) {
        self.u32(s.len() as u32 + 1);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
    }
    /// A sequence length (`u32` element count).
    pub fn seq_len(&mut self, n: usize) {
        self.u32(n as u32);
    }
    /// `string[]`.
    pub fn string_seq<S: AsRef<str>>(&mut self, vs: &[S]) {
        self.seq_len(vs.len());
        for s in vs {
            self.string(s.as_ref());
        }
    }
    /// `float32[]` from any exact-size iterator (callers narrow `f64` on the way).
    pub fn f32_seq(&mut self, vs: impl ExactSizeIterator<Item = f32>) {
        self.seq_len(vs.len());
        for v in vs {
            self.f32(v);
        }
    }
    /// `float64[]`.
    pub fn f64_seq(&mut self, vs: &[f64]) {
        self.seq_len(vs.len());
        for &v in vs {
            self.f64(v);
        }
    }
    /// `builtin_interfaces/Time`.
    pub fn time(&mut self, t: Time) {
        self.i32(t.sec);
        self.u32(t.nanosec);
    }
    /// `std_msgs/Header` from its parts (no owned [`Header`] needed on a hot path).
    pub fn header_parts(&mut self, stamp: Time, frame_id: &str) {
        self.time(stamp);
        self.string(frame_id);
    }
    /// `std_msgs/Header`.
    pub fn header(&mut self, h: &Header) {
        self.header_parts(h.stamp(), &h.frame_id);
    }
    /// Bytes written so far, the encapsulation header included.
    pub fn len(&self) -> usize {
        self.buf.len()
    }
    /// Never true: the encapsulation header is always there.
    pub fn is_empty(&self) -> bool {
        self.buf.is_empty()
    }
}

/// Reads CDR; every method returns a [`CdrError`] naming the byte offset instead of panicking.
#[derive(Debug)]
pub struct CdrReader<'a> {
    data: &'a [u8],
    pos: usize,
}

impl<'a> CdrReader<'a> {
    /// Checks the encapsulation header.
    ///
    /// # Errors
    /// [`CdrError::TooShort`], [`CdrError::NotCdrLe`].
    pub fn new(data: &'a [u8]) -> Result<Self, CdrError> {
        match data.get(..4) {
            Some(&[0x00, 0x01, _, _]) => Ok(CdrReader {
                data: &data[4..],
                pos: 0,
            }),
            Some(&[a, b, c, d]) => Err(CdrError::NotCdrLe([a, b, c, d])),
            _ => Err(CdrError::TooShort(data.len())),
        }
    }
    fn take(&mut self, align: usize, n: usize) -> Result<&'a [u8], CdrError> {
        let start = self.pos.div_ceil(align) * align;
        let end = start
            .checked_add(n)
            .filter(|&e| e <= self.data.len())
            .ok_or(CdrError::Truncated {
                end: self.data.len() + 4,
                need: n,
                at: start + 4,
            })?;
        self.pos = end;
        Ok(&self.data[start..end])
    }
    fn array<const N: usize>(&mut self) -> Result<[u8; N], CdrError> {
        let b = self.take(N, N)?;
        let mut a = [0u8; N];
        a.copy_from_slice(b);
        Ok(a)
    }
    /// `uint8`.
    pub fn u8(&mut self) -> Result<u8, CdrError> {
        Ok(self.take(1, 1)?[0])
    }
    /// `bool` (0 or 1, anything else is an error).
    pub fn bool(&mut self) -> Result<bool, CdrError> {
        let at = self.pos + 4;
        match self.u8()? {
            0 => Ok(false),
            1 => Ok(true),
            value => Err(CdrError::BadBool { at, value }),
        }
    }
    /// `uint16`.
    pub fn u16(&mut self) -> Result<u16, CdrError> {
        Ok(u16::from_le_bytes(self.array()?))
    }
    /// `uint32`.
    pub fn u32(&mut self) -> Result<u32, CdrError> {
        Ok(u32::from_le_bytes(self.array()?))
    }
    /// `int32`.
    pub fn i32(&mut self) -> Result<i32, CdrError> {
        Ok(i32::from_le_bytes(self.array()?))
    }
    /// `uint64`.
    pub fn u64(&mut self) -> Result<u64, CdrError> {
        Ok(u64::from_le_bytes(self.array()?))
    }
    /// `float32`.
    pub fn f32(&mut self) -> Result<f32, CdrError> {
        Ok(f32::from_le_bytes(self.array()?))
    }
    /// `float64`.
    pub fn f64(&mut self) -> Result<f64, CdrError> {
        Ok(f64::from_le_bytes(self.array()?))
    }
    /// `string` (invalid UTF-8 is replaced, as the recording reader always did).
    pub fn string(&mut self) -> Result<String, CdrError> {
        let at = self.pos + 4;
        let len = self.u32()? as usize;
        if len == 0 {
            return Err(CdrError::EmptyString(at));
        }
        let b = self.take(1, len)?;
        Ok(String::from_utf8_lossy(&b[..len - 1]).into_owned())
    }
    /// A sequence length, checked against the bytes left (each element takes at least
    /// `min_elem` bytes).
    pub fn seq_len(&mut self, min_elem: usize) -> Result<usize, CdrError> {
        let n = self.u32()? as usize;
        if n > self.data.len() / min_elem.max(1) + 1 {
            return Err(CdrError::SequenceTooLong(n));
        }
        Ok(n)
    }
    /// `string[]`.
    pub fn string_seq(&mut self) -> Result<Vec<String>, CdrError> {
        let n = self.seq_len(5)?;
        (0..n).map(|_| self.string()).collect()
    }
    /// `float32[]` into `out` (cleared first).
    pub fn f32_seq(&mut self, out: &mut Vec<f32>) -> Result<(), CdrError> {
        let n = self.seq_len(4)?;
        out.clear();
        for _ in 0..n {
            out.push(self.f32()?);
        }
        Ok(())
    }
    /// `float64[]` into `out` (cleared first).
    pub fn f64_seq(&mut self, out: &mut Vec<f64>) -> Result<(), CdrError> {
        let n = self.seq_len(8)?;
        out.clear();
        for _ in 0..n {
            out.push(self.f64()?);
        }
        Ok(())
    }
    /// `builtin_interfaces/Time`.
    pub fn time(&mut self) -> Result<Time, CdrError> {
        Ok(Time {
            sec: self.i32()?,
            nanosec: self.u32()?,
        })
    }
    /// `std_msgs/Header`.
    pub fn header(&mut self) -> Result<Header, CdrError> {
        let t = self.time()?;
        Ok(Header {
            sec: t.sec,
            nanosec: t.nanosec,
            frame_id: self.string()?,
        })
    }
    /// Bytes not read yet.
    pub fn remaining(&self) -> usize {
        self.data.len() - self.pos
    }
    /// Errors unless every byte was read (up to 7 bytes of trailing zero padding are
    /// allowed: some writers pad the payload to a multiple of 4 or 8).
    pub fn finish(&self) -> Result<(), CdrError> {
        let rest = &self.data[self.pos..];
        if rest.len() < 8 && rest.iter().all(|&b| b == 0) {
            Ok(())
        } else {
            Err(CdrError::TrailingBytes(rest.len()))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn alignment_is_relative_to_the_body() {
        let mut buf = Vec::new();
        let mut w = CdrWriter::new(&mut buf);
        w.u8(7);
        w.u16(0x0102);
        w.u8(1);
        w.u64(3);
        w.bool(true);
        w.f32(1.5);
        // body: u8 @0, pad @1, u16 @2..4, u8 @4, pad 5..8, u64 @8..16, bool @16, pad, f32 @20.
        assert_eq!(buf.len(), 4 + 24);
        assert_eq!(&buf[4..12], &[7, 0, 2, 1, 1, 0, 0, 0]);
        assert_eq!(&buf[12..20], &3u64.to_le_bytes());
        assert_eq!(buf[20], 1);
        assert_eq!(&buf[24..28], &1.5f32.to_le_bytes());
        let mut r = CdrReader::new(&buf).unwrap();
        assert_eq!(r.u8().unwrap(), 7);
        assert_eq!(r.u16().unwrap(), 0x0102);
        assert_eq!(r.u8().unwrap(), 1);
        assert_eq!(r.u64().unwrap(), 3);
        assert!(r.bool().unwrap());
        assert_eq!(r.f32().unwrap(), 1.5);
        r.finish().unwrap();
    }

    #[test]
    fn bad_input_is_an_error_not_a_panic() {
        assert_eq!(CdrReader::new(&[0, 1]).unwrap_err(), CdrError::TooShort(2));
        let e = CdrReader::new(&[0, 0, 0, 0]).unwrap_err();
        assert!(e.to_string().contains("CDR_LE"));
        let mut r = CdrReader::new(&[0, 1, 0, 0, 0, 0, 0, 0]).unwrap();
        assert_eq!(r.string().unwrap_err(), CdrError::EmptyString(4));
        let mut r = CdrReader::new(&[0, 1, 0, 0, 0xff, 0xff, 0xff, 0x7f]).unwrap();
        assert!(matches!(
            r.string_seq().unwrap_err(),
            CdrError::SequenceTooLong(_)
        ));
        let mut r = CdrReader::new(&[0, 1, 0, 0, 2]).unwrap();
        assert_eq!(r.bool().unwrap_err(), CdrError::BadBool { at: 4, value: 2 });
        let mut r = CdrReader::new(&[0, 1, 0, 0, 1, 2]).unwrap();
        assert!(matches!(
            r.u32().unwrap_err(),
            CdrError::Truncated { need: 4, .. }
        ));
    }

    #[test]
    fn time_saturates_and_rejects_bad_stamps() {
        assert_eq!(Time::from_ns(u64::MAX).sec, i32::MAX);
        assert_eq!(Time::from_ns(1_500_000_000).ns(), Some(1_500_000_000));
        assert_eq!(
            Time {
                sec: -1,
                nanosec: 0
            }
            .ns(),
            None
        );
    }
}
