//! The messages we record, in XCDR1 little endian (`CDR_LE`): three ROS 2 types and our own
//! `contactd_msgs/msg/ClassifierOutput` (layout in `docs/recording-format.md`). The CDR writer
//! and reader and the `WrenchStamped` encoder are `contactd-ros2`'s, shared with the daemon's
//! ROS 2 publisher, so a recorded message and a published one are the same bytes.

pub(crate) use contactd_ros2::cdr::Header;
use contactd_ros2::cdr::{CdrError, CdrReader, CdrWriter};
use contactd_ros2::msgs::{decode_wrench_stamped, encode_wrench_stamped};

/// Our readers report errors as text naming the channel and offset.
fn text(e: CdrError) -> String {
    e.to_string()
}

/// `geometry_msgs/msg/WrenchStamped`.
pub(crate) fn encode_wrench(buf: &mut Vec<u8>, h: &Header, w: &[f64; 6]) {
    encode_wrench_stamped(buf, h.stamp(), &h.frame_id, w);
}

pub(crate) fn decode_wrench(data: &[u8]) -> Result<(Header, [f64; 6]), String> {
    decode_wrench_stamped(data).map_err(text)
}

/// `geometry_msgs/msg/PoseStamped` from a 3x4 row-major frame (rotation → unit quaternion).
pub(crate) fn encode_pose(buf: &mut Vec<u8>, h: &Header, frame: &[f64; 12]) {
    let q = quat_from_matrix(frame);
    let mut c = CdrWriter::new(buf);
    c.header(h);
    c.f64(frame[3]);
    c.f64(frame[7]);
    c.f64(frame[11]);
    for v in q {
        c.f64(v);
    }
}

pub(crate) fn decode_pose(data: &[u8]) -> Result<(Header, [f64; 12]), String> {
    decode_pose_cdr(data).map_err(text)
}

fn decode_pose_cdr(data: &[u8]) -> Result<(Header, [f64; 12]), CdrError> {
    let mut c = CdrReader::new(data)?;
    let h = c.header()?;
    let p = [c.f64()?, c.f64()?, c.f64()?];
    let q = [c.f64()?, c.f64()?, c.f64()?, c.f64()?];
    let r = matrix_from_quat(q);
    Ok((
        h,
        [
            r[0], r[1], r[2], p[0], r[3], r[4], r[5], p[1], r[6], r[7], r[8], p[2],
        ],
    ))
}

/// `sensor_msgs/msg/JointState` with names, positions and empty velocity/effort.
pub(crate) fn encode_joints(buf: &mut Vec<u8>, h: &Header, names: &[String], q: &[f64; 7]) {
    let mut c = CdrWriter::new(buf);
    c.header(h);
    c.string_seq(names);
    c.f64_seq(q);
    c.f64_seq(&[]);
    c.f64_seq(&[]);
}

pub(crate) fn decode_joints(data: &[u8]) -> Result<(Header, [f64; 7]), String> {
    let (h, pos) = decode_joints_cdr(data).map_err(text)?;
    let q: [f64; 7] = pos
        .as_slice()
        .try_into()
        .map_err(|_| format!("position has {} values, expected 7", pos.len()))?;
    Ok((h, q))
}

fn decode_joints_cdr(data: &[u8]) -> Result<(Header, Vec<f64>), CdrError> {
    let mut c = CdrReader::new(data)?;
    let h = c.header()?;
    let _names = c.string_seq()?;
    let mut pos = Vec::new();
    c.f64_seq(&mut pos)?;
    Ok((h, pos))
}

/// One `contactd_msgs/msg/ClassifierOutput` as the writer takes it (values narrowed to `f32` on
/// the way out; see `docs/recording-format.md` for why that is enough).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ClassifierOutputMsg<'a> {
    /// Raw decision, 0-based into the phase names.
    pub phase_index: u8,
    /// Decision of the causal filter, 0-based.
    pub phase_filtered_index: u8,
    /// Raw posterior of `phase_index`.
    pub confidence: f64,
    /// Subscriber-protocol flag bits of the sample.
    pub flags: u32,
    /// Per-phase log-likelihoods (`-inf` stays `-inf`).
    pub log_likelihood: &'a [f64],
    /// Per-phase posteriors of the sample alone.
    pub posterior: &'a [f64],
    /// Per-phase posteriors of the causal filter.
    pub posterior_filtered: &'a [f64],
}

/// `contactd_msgs/msg/ClassifierOutput` (schema text: `schemas::CLASSIFIER_OUTPUT`).
pub(crate) fn encode_classifier_output(
    buf: &mut Vec<u8>,
    sec: i32,
    nanosec: u32,
    m: &ClassifierOutputMsg<'_>,
) {
    let mut c = CdrWriter::new(buf);
    c.i32(sec);
    c.u32(nanosec);
    c.u8(m.phase_index);
    c.u8(m.phase_filtered_index);
    c.f32(m.confidence as f32);
    c.u32(m.flags);
    for vs in [m.log_likelihood, m.posterior, m.posterior_filtered] {
        c.f32_seq(vs.iter().map(|&v| v as f32));
    }
}

/// The decoded form of [`encode_classifier_output`]: `(sec, nanosec, phase_index,
/// phase_filtered_index, confidence, flags, [log_likelihood, posterior, posterior_filtered])`.
#[cfg(test)]
pub(crate) type DecodedClassifierOutput = (i32, u32, u8, u8, f32, u32, [Vec<f32>; 3]);

#[cfg(test)]
pub(crate) fn decode_classifier_output(data: &[u8]) -> Result<DecodedClassifierOutput, String> {
    decode_classifier_output_cdr(data).map_err(text)
}

#[cfg(test)]
fn decode_classifier_output_cdr(data: &[u8]) -> Result<DecodedClassifierOutput, CdrError> {
    let mut c = CdrReader::new(data)?;
    let sec = c.i32()?;
    let nanosec = c.u32()?;
    let phase = c.u8()?;
    let filtered = c.u8()?;
    let confidence = c.f32()?;
    let flags = c.u32()?;
    let mut arrays: [Vec<f32>; 3] = Default::default();
    for a in &mut arrays {
        c.f32_seq(a)?;
    }
    Ok((sec, nanosec, phase, filtered, confidence, flags, arrays))
}

/// Shepperd's method: numerically stable for every rotation; `[x, y, z, w]`, `w >= 0`.
fn quat_from_matrix(f: &[f64; 12]) -> [f64; 4] {
    let (m00, m01, m02) = (f[0], f[1], f[2]);
    let (m10, m11, m12) = (f[4], f[5], f[6]);
    let (m20, m21, m22) = (f[8], f[9], f[10]);
    let tr = m00 + m11 + m22;
    let q = if tr > 0.0 {
        let s = (tr + 1.0).sqrt() * 2.0;
        [(m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s, 0.25 * s]
    } else if m00 > m11 && m00 > m22 {
        let s = (1.0 + m00 - m11 - m22).sqrt() * 2.0;
        [0.25 * s, (m01 + m10) / s, (m02 + m20) / s, (m21 - m12) / s]
    } else if m11 > m22 {
        let s = (1.0 + m11 - m00 - m22).sqrt() * 2.0;
        [(m01 + m10) / s, 0.25 * s, (m12 + m21) / s, (m02 - m20) / s]
    } else {
        let s = (1.0 + m22 - m00 - m11).sqrt() * 2.0;
        [(m02 + m20) / s, (m12 + m21) / s, 0.25 * s, (m10 - m01) / s]
    };
    let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    let sign = if q[3] < 0.0 { -1.0 } else { 1.0 };
    if n > 0.0 && n.is_finite() {
        q.map(|v| sign * v / n)
    } else {
        [0.0, 0.0, 0.0, 1.0]
    }
}

fn matrix_from_quat(q: [f64; 4]) -> [f64; 9] {
    let [x, y, z, w] = q;
    [
        1.0 - 2.0 * (y * y + z * z),
        2.0 * (x * y - z * w),
        2.0 * (x * z + y * w),
        2.0 * (x * y + z * w),
        1.0 - 2.0 * (x * x + z * z),
        2.0 * (y * z - x * w),
        2.0 * (x * z - y * w),
        2.0 * (y * z + x * w),
        1.0 - 2.0 * (x * x + y * y),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrench_layout_matches_xcdr1_alignment() {
        let mut buf = Vec::new();
        let h = Header {
            sec: 1,
            nanosec: 2,
            frame_id: "ab".into(),
        };
        encode_wrench(&mut buf, &h, &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        // Body: sec 4 + nsec 4 + len 4 + "ab\0" 3 = 15, padded to 16 (8-aligned relative to the
        // byte after the encapsulation), then 48 bytes of f64.
        assert_eq!(&buf[..4], &[0, 1, 0, 0]);
        assert_eq!(&buf[12..16], &3u32.to_le_bytes());
        assert_eq!(&buf[16..19], b"ab\0");
        assert_eq!(buf.len(), 4 + 16 + 48);
        assert_eq!(buf[19], 0);
        assert_eq!(&buf[20..28], &1.0f64.to_le_bytes());
        let (h2, w) = decode_wrench(&buf).unwrap();
        assert_eq!(h2, h);
        assert_eq!(w, [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
    }

    #[test]
    fn truncated_or_foreign_payloads_are_errors() {
        let mut buf = Vec::new();
        encode_wrench(&mut buf, &Header::from_ns(5, "f"), &[0.0; 6]);
        for n in 0..buf.len() {
            assert!(decode_wrench(&buf[..n]).is_err(), "len {n}");
        }
        let mut be = buf.clone();
        be[1] = 0;
        assert!(decode_wrench(&be).unwrap_err().contains("CDR_LE"));
    }

    #[test]
    fn pose_round_trips_orthonormal_frames() {
        // 120 degrees about (1,1,1)/sqrt3 permutes the axes; plus a small generic rotation.
        let frames = [
            [0.0, 0.0, 1.0, 0.1, 1.0, 0.0, 0.0, 0.2, 0.0, 1.0, 0.0, 0.3],
            [1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.5],
            {
                let (a, b): (f64, f64) = (0.3, -1.2);
                [
                    a.cos(),
                    -a.sin(),
                    0.0,
                    1.0,
                    a.sin() * b.cos(),
                    a.cos() * b.cos(),
                    -b.sin(),
                    2.0,
                    a.sin() * b.sin(),
                    a.cos() * b.sin(),
                    b.cos(),
                    3.0,
                ]
            },
        ];
        for f in frames {
            let mut buf = Vec::new();
            encode_pose(&mut buf, &Header::from_ns(1, "base"), &f);
            let (_, back) = decode_pose(&buf).unwrap();
            for k in 0..12 {
                assert!(
                    (back[k] - f[k]).abs() < 1e-12,
                    "{k}: {} vs {}",
                    back[k],
                    f[k]
                );
            }
        }
    }

    #[test]
    fn classifier_output_layout_is_xcdr1() {
        let ll = [-1.5, f64::NEG_INFINITY, -3.25];
        let post = [0.75, 0.0, 0.25];
        let m = ClassifierOutputMsg {
            phase_index: 0,
            phase_filtered_index: 2,
            confidence: 0.75,
            flags: 0x11,
            log_likelihood: &ll,
            posterior: &post,
            posterior_filtered: &post,
        };
        let mut buf = Vec::new();
        encode_classifier_output(&mut buf, 7, 9, &m);
        // stamp 8, two u8 at 8..10, pad to 12, f32 at 12, u32 at 16, then 3 x (u32 + 3 f32).
        assert_eq!(buf.len(), 4 + 20 + 3 * 16);
        assert_eq!(&buf[4..8], &7i32.to_le_bytes());
        assert_eq!(&buf[12..14], &[0, 2]);
        assert_eq!(&buf[16..20], &0.75f32.to_le_bytes());
        assert_eq!(&buf[20..24], &0x11u32.to_le_bytes());
        assert_eq!(&buf[24..28], &3u32.to_le_bytes());
        let (sec, ns, p, f, c, fl, a) = decode_classifier_output(&buf).unwrap();
        assert_eq!((sec, ns, p, f, c, fl), (7, 9, 0, 2, 0.75, 0x11));
        assert_eq!(a[0], vec![-1.5, f32::NEG_INFINITY, -3.25]);
        assert_eq!(a[2], vec![0.75, 0.0, 0.25]);
        for n in 0..buf.len() {
            assert!(decode_classifier_output(&buf[..n]).is_err(), "len {n}");
        }
    }

    #[test]
    fn joints_round_trip_exactly() {
        let names: Vec<String> = (1..=7).map(|i| format!("lwr_a{i}")).collect();
        let q = [0.1, -0.2, 0.3, 1.0 / 3.0, 5.0, -6.0, 7.5];
        let mut buf = Vec::new();
        encode_joints(
            &mut buf,
            &Header::from_ns(3_000_000_001, "base"),
            &names,
            &q,
        );
        let (h, back) = decode_joints(&buf).unwrap();
        assert_eq!(h.ns(), Some(3_000_000_001));
        assert_eq!(back, q);
    }
}
