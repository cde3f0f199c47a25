//! The per-sample work the daemon's ROS 2 publisher does at up to 1 kHz allocates nothing once
//! the buffer is warm: both encoders and the attachment (counted by the shared counting
//! allocator).

use contactd_ros2::msgs::{ContactState, contact_state as cs};
use contactd_ros2::{Time, attachment, encode_contact_state, encode_wrench_stamped};

#[global_allocator]
static GLOBAL: contactd_test_support::CountingAllocator = contactd_test_support::CountingAllocator;

#[test]
fn encoders_and_attachment_do_not_allocate_when_warm() {
    contactd_test_support::assert_installed();
    let phases: Vec<String> = (0..8).map(|i| format!("phase_{i}")).collect();
    let values = [0.125; 8];
    let m = ContactState {
        stamp: Time::from_ns(1_767_225_600_000_000_000),
        frame_id: "lwr",
        seq: 1,
        fri_seq: 1,
        fri_state: cs::FRI_STATE_CMD,
        fri_quality: cs::FRI_QUALITY_PERFECT,
        fri_timestamp: 1.0,
        flags: 0,
        valid: true,
        unknown: false,
        decision: 7,
        decision_filtered: 7,
        margin: 1.0,
        margin_filtered: 1.0,
        novelty: -1.0,
        phases: &phases,
        log_likelihood: &values,
        posterior: &values,
        posterior_filtered: &values,
        wrench: [1.0; 6],
    };
    let gid = [7u8; 16];
    let mut wrench_buf = Vec::new();
    let mut state_buf = Vec::new();
    encode_wrench_stamped(&mut wrench_buf, m.stamp, m.frame_id, &m.wrench);
    encode_contact_state(&mut state_buf, &m);
    let ((), counts) = contactd_test_support::count(|| {
        for seq in 1..=1000u64 {
            let stamp = Time::from_ns(1_767_225_600_000_000_000 + seq * 1_000_000);
            encode_wrench_stamped(&mut wrench_buf, stamp, "lwr", &m.wrench);
            encode_contact_state(&mut state_buf, &ContactState { stamp, seq, ..m });
            std::hint::black_box(attachment(seq as i64, seq as i64, &gid));
        }
    });
    assert_eq!(counts.total(), 0, "{counts:?}");
}
