//! Controller loss and restart (issue 8, item 3), against the real daemon over 127.0.0.1:
//! silence is detected within the watchdog's 3 cycles and published; a restarted controller
//! (new counters) is taken up without restarting the daemon; a CMD→MON fallback is reported
//! and handled (the daemon keeps answering, mirroring the setpoint).

use std::net::UdpSocket;
use std::sync::atomic::Ordering::Relaxed;
use std::time::{Duration, Instant};

use contactd_daemon::telemetry::Snapshot;
use contactd_daemon::{Daemon, DaemonHandle};
use contactd_emulator::{Emulator, EmulatorConfig, ScriptStep};
use contactd_fri::wire::{CMD_LEN, CmdRepr, FriQuality, FriState, MSR_LEN, MsrRepr};
use contactd_subscriber::SampleRepr;
use contactd_subscriber::client::{Message, Subscriber};
use contactd_subscriber::protocol::flags;
use contactd_tests::{
    StallMeter, bundled_run, first_samples, loopback_config, loopback_raw, subscribe, valid,
};

/// A hand-driven controller: one socket, explicit counters, states and timing.
struct Krc {
    sock: UdpSocket,
    msr: MsrRepr,
}

impl Krc {
    fn new(daemon: &DaemonHandle, period_s: f32) -> Krc {
        let sock = UdpSocket::bind("127.0.0.1:0").expect("bind");
        sock.connect(daemon.fri_addr()).expect("connect");
        sock.set_read_timeout(Some(Duration::from_secs(2)))
            .expect("timeout");
        let mut msr = MsrRepr {
            desired_msr_sample_time: period_s,
            desired_cmd_sample_time: period_s,
            power: 0x7f,
            ..MsrRepr::default()
        };
        msr.cmd_jnt_pos = [0.1, -0.2, 0.3, 1.2, 0.0, -0.5, 0.25];
        msr.cmd_jnt_pos_fri_offset = [0.01; 7];
        msr.set_wrench([1.0, 2.0, -5.0, 0.1, 0.2, 0.3]);
        Krc { sock, msr }
    }

    /// Sends one measurement with counter `seq` in `state` and returns the daemon's reply.
    fn cycle(&mut self, seq: u16, state: FriState) -> CmdRepr {
        self.msr.send_seq = seq;
        self.msr.state = state;
        self.msr.quality = FriQuality::Perfect;
        self.msr.timestamp += self.msr.desired_msr_sample_time;
        let mut buf = [0u8; MSR_LEN];
        self.msr.emit(&mut buf);
        self.sock.send(&buf).expect("send");
        let mut rx = [0u8; 1024];
        let n = self.sock.recv(&mut rx).expect("a reply within 2 s");
        assert_eq!(n, CMD_LEN);
        let cmd = CmdRepr::parse(&rx[..n]).expect("a valid command");
        assert_eq!(
            cmd.refl_seq, seq,
            "reply reflects the measurement's counter"
        );
        cmd
    }

    /// `n` cycles at the period, counters from `first`.
    fn run(&mut self, first: u16, n: u16, state: FriState) -> Instant {
        let period = Duration::from_secs_f32(self.msr.desired_msr_sample_time);
        let mut next = Instant::now();
        for k in 0..n {
            let _ = self.cycle(first.wrapping_add(k), state);
            next += period;
            std::thread::sleep(next.saturating_duration_since(Instant::now()));
        }
        Instant::now()
    }
}

/// Every sample published until `until` holds for one of them (or 5 s pass).
fn collect(sub: &mut Subscriber, until: impl Fn(&SampleRepr) -> bool) -> Vec<SampleRepr> {
    let deadline = Instant::now() + Duration::from_secs(5);
    let mut out = Vec::new();
    while Instant::now() < deadline {
        if let Ok(Some(Message::Sample(s))) = sub.recv(Duration::from_millis(20)) {
            let stop = until(&s);
            out.push(s);
            if stop {
                return out;
            }
        }
    }
    panic!("the awaited sample never came; got {} samples", out.len());
}

#[test]
fn silence_is_detected_within_3_cycles_and_published() {
    let mut raw = loopback_raw(None, None);
    raw.fri.watchdog_cycles = Some(3);
    let handle = Daemon::start(valid(raw)).expect("daemon");
    let mut sub = subscribe(&handle);
    let period = 0.010_f32;
    let mut krc = Krc::new(&handle, period);
    let meter = StallMeter::start();
    krc.run(100, 30, FriState::Mon);
    let got = collect(&mut sub, |s| s.flags & flags::CONTROLLER_LOST != 0);
    let stalls = meter.finish();
    let marker = got.last().expect("marker");
    let last = got
        .iter()
        .rev()
        .find(|s| s.flags & flags::CONTROLLER_LOST == 0)
        .expect("a measurement before the marker");
    assert_eq!(last.fri_seq, 129, "the marker follows the last measurement");
    assert_eq!(
        marker.fri_seq, last.fri_seq,
        "the marker names the last counter seen"
    );
    // Receive time of the last measurement → time the marker was raised.
    let silent_ms = (marker.recv_realtime_ns - last.recv_realtime_ns) as f64 / 1e6;
    let watchdog_ms = 3.0 * f64::from(period) * 1e3;
    eprintln!(
        "controller lost after {silent_ms:.2} ms of silence (watchdog {watchdog_ms} ms); host \
         stalls {:?}",
        stalls.0
    );
    assert!(
        silent_ms >= watchdog_ms - 0.5,
        "raised early: {silent_ms} ms"
    );
    // Detected within the 3 cycles; the slack is the OS waking the FRI thread on a loaded
    // machine, one period at most, plus any stall of the host the meter saw.
    let slack_ms = f64::from(period) * 1e3 + stalls.worst().as_secs_f64() * 1e3;
    assert!(
        silent_ms <= watchdog_ms + slack_ms,
        "raised late: {silent_ms} ms (slack {slack_ms:.1} ms)"
    );
    let t = handle.telemetry();
    assert_eq!(t.fri.session.lost.load(Relaxed), 1);
    assert!(!t.fri.connected.load(Relaxed));
    assert_eq!(t.fri.replied.load(Relaxed), 30);
    // The status query (what `contactd watch` and operators see) says so too.
    let status = contactd_subscriber::client::status(handle.publish_addr()).expect("status");
    let status: Snapshot = serde_json::from_value(status).expect("a typed snapshot");
    assert_eq!(status.controller_lost, 1);
    assert!(!status.fri.connected);
    let _ = sub.close();
    assert!(handle.shutdown().failures.is_empty());
}

#[test]
fn restarted_controller_is_taken_up_without_restarting_the_daemon() {
    // Two real emulator sessions back to back; the second is a rebooted KRC whose counter
    // starts elsewhere. The daemon stays up throughout.
    let handle = Daemon::start(loopback_config(None, None)).expect("daemon");
    let mut sub = subscribe(&handle);
    let run = first_samples(&bundled_run("shore30", 0), 300);
    let session = |seq_start: u16| {
        let cfg = EmulatorConfig {
            period_ms: 10,
            seq_start,
            script: vec![
                ScriptStep::FriOpen { seq: None },
                ScriptStep::Wait { seconds: 0.3 },
                ScriptStep::FriClose,
            ],
            ..EmulatorConfig::default()
        };
        let report = Emulator::new(cfg, run.clone())
            .expect("emulator")
            .run_blocking(handle.fri_addr(), Duration::from_secs(20))
            .expect("emulator run");
        assert_eq!(report.answered, report.sent, "{}", report.summary());
        // Late replies are timing on a shared machine; any other violation is a wrong answer.
        let v = &report.violations;
        assert_eq!(v.total() - v.late_reply, 0, "{v:?}");
        report
    };
    let first = session(1000);
    // Silence between the sessions: the old controller is lost.
    let lost = collect(&mut sub, |s| s.flags & flags::CONTROLLER_LOST != 0);
    assert!(
        lost.iter()
            .any(|s| s.fri_seq.wrapping_sub(1000) < first.sent as u16)
    );
    let second = session(40_000);
    let got = collect(&mut sub, |s| s.flags & flags::CONTROLLER_LOST != 0);
    let restarted: Vec<_> = got
        .iter()
        .filter(|s| s.flags & flags::CONTROLLER_RESTARTED != 0)
        .collect();
    assert_eq!(restarted.len(), 1, "one restart flagged");
    assert_eq!(
        restarted[0].fri_seq, 40_000,
        "flagged on the new session's first measurement"
    );
    let t = handle.telemetry();
    assert_eq!(t.fri.session.restarts.load(Relaxed), 1);
    // The RT thread pushes the lost marker before it copies its session counters into the
    // telemetry, and the marker reaches us through two other threads: on a stalled host the
    // copy can come after the marker does. Wait for it (bounded) instead of racing it.
    let until = Instant::now() + Duration::from_secs(5);
    while t.fri.session.lost.load(Relaxed) < 2 && Instant::now() < until {
        std::thread::sleep(Duration::from_millis(10));
    }
    assert_eq!(t.fri.session.lost.load(Relaxed), 2);
    assert_eq!(
        t.fri.replied.load(Relaxed),
        first.sent + second.sent,
        "every measurement of both sessions answered"
    );
    let _ = sub.close();
    assert!(handle.shutdown().failures.is_empty());
}

#[test]
fn fallback_from_cmd_to_mon_is_reported_and_handled() {
    let handle = Daemon::start(loopback_config(None, None)).expect("daemon");
    let mut sub = subscribe(&handle);
    let mut krc = Krc::new(&handle, 0.005);
    krc.run(7, 20, FriState::Mon);
    krc.run(27, 20, FriState::Cmd);
    // The KRC drops to MON on its own (bad quality): the daemon reports it and answers on,
    // mirroring the setpoint as MON requires.
    for k in 0..20u16 {
        let cmd = krc.cycle(47 + k, FriState::Mon);
        assert_eq!(
            cmd.jnt_pos,
            krc.msr.mirrored_jnt_pos(),
            "MON reply mirrors the setpoint"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    let got = collect(&mut sub, |s| s.fri_seq == 66);
    let fell: Vec<_> = got
        .iter()
        .filter(|s| s.flags & flags::FALLBACK_TO_MON != 0)
        .collect();
    assert_eq!(fell.len(), 1, "one fallback flagged");
    assert_eq!(
        fell[0].fri_seq, 47,
        "flagged on the first MON measurement after CMD"
    );
    let t = handle.telemetry();
    assert_eq!(t.fri.session.fallbacks.load(Relaxed), 1);
    assert_eq!(t.fri.replied.load(Relaxed), 60);
    assert_eq!(t.fri.state.load(Relaxed), 1, "state MON");
    let _ = sub.close();
    assert!(handle.shutdown().failures.is_empty());
}
