//! Writes the committed seed corpora `fuzz/seeds/<target>/` from real artefacts: datagrams the
//! emulator and the FRI session really send, requests and replies of the subscriber protocol,
//! `config/contactd.toml`, a model trained on a bundled run, a short CSV and small MCAPs cut from
//! `sim/runs/`. Deterministic: same tree, same seeds.
//!
//! `cargo run --manifest-path fuzz/Cargo.toml --example make_seeds` (from the repository root).

use std::path::{Path, PathBuf};
use std::time::Duration;

use contactd_subscriber::Encoding;
use contactd_subscriber::protocol::{
    AckRepr, NakReason, NakRepr, PhaseNames, Request, RequestBody, SAMPLE_LEN, SampleRepr,
    SubscribeRepr, WireQuality, WireState, emit_status_header,
};
use contactd_classifier::train::{TrainConfig, train};
use contactd_classifier::{Covariance, MixtureConfig};
use contactd_emulator::{EmulatorConfig, Krc};
use contactd_fri::session::{Session, SessionConfig};
use contactd_fri::wire::{CMD_LEN, MSR_LEN, MsrRepr};
use contactd_gmm::GmmParams;
use contactd_recording::mcap::{SessionWriter, WriterOptions, read_mcap, write_mcap};
use contactd_recording::{Run, csv::to_csv_string};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn put(target: &str, name: &str, bytes: &[u8]) {
    let dir = root().join("fuzz/seeds").join(target);
    std::fs::create_dir_all(&dir).expect("create seed dir");
    std::fs::write(dir.join(name), bytes).expect("write seed");
}

/// The first `n` samples of a run (metadata kept).
fn head(run: &Run, n: usize) -> Run {
    let n = n.min(run.len());
    Run {
        meta: run.meta.clone(),
        t: run.t[..n].to_vec(),
        wrench: run.wrench[..n].to_vec(),
        phase: run.phase.as_ref().map(|p| p[..n].to_vec()),
        pose: run.pose.as_ref().map(|p| p[..n].to_vec()),
        joints: run.joints.as_ref().map(|p| p[..n].to_vec()),
    }
}

/// Runs the emulator against a session in memory; returns every MSR and CMD datagram.
fn fri_traffic(run: &Run) -> (Vec<Vec<u8>>, Vec<Vec<u8>>) {
    let mut krc = Krc::new(EmulatorConfig::default(), run.clone()).expect("emulator config");
    let mut session = Session::new(SessionConfig::default());
    let (mut msr_buf, mut cmd_buf) = ([0u8; MSR_LEN], [0u8; CMD_LEN]);
    let (mut msrs, mut cmds) = (Vec::new(), Vec::new());
    while let Some(now) = krc.poll_timeout() {
        if krc.poll_transmit(now, &mut msr_buf).is_some() {
            msrs.push(msr_buf.to_vec());
            let msr = MsrRepr::parse(&msr_buf).expect("emulator datagram parses");
            let _ = session.on_measurement(now, &msr);
            if let Some(n) = session.poll_transmit(now, &mut cmd_buf) {
                cmds.push(cmd_buf[..n].to_vec());
                krc.on_reply(now + Duration::from_micros(100), &cmd_buf[..n]);
            }
        }
    }
    (msrs, cmds)
}

fn main() {
    let bundled = root().join("sim/runs/shore30/run_00.mcap");
    let (full, _) = read_mcap(&bundled).expect("read a bundled run");
    let short = head(&full, 400);

    // FRI: a spread of real datagrams over the life cycle (OFF, MON, CMD, stop).
    let (msrs, cmds) = fri_traffic(&short);
    let pick = |v: &[Vec<u8>]| -> Vec<Vec<u8>> {
        [0, 1, v.len() / 4, v.len() / 2, 3 * v.len() / 4, v.len() - 1]
            .iter()
            .map(|&i| v[i].clone())
            .collect()
    };
    for (i, d) in pick(&msrs).iter().enumerate() {
        put("msr_parse", &format!("emulator_{i}.bin"), d);
    }
    for (i, d) in pick(&cmds).iter().enumerate() {
        put("cmd_parse", &format!("session_reply_{i}.bin"), d);
    }
    // Session scripts: in order, a gap, a duplicate, reordering, a wrap, silence, a restart.
    let step = |seq: u16, state: u8, dt: u16| -> [u8; 8] {
        let [s0, s1] = seq.to_le_bytes();
        let [d0, d1] = dt.to_le_bytes();
        [0, s0, s1, d0, d1, state | (3 << 2) | (1 << 4), 1, 2]
    };
    let mut script = vec![3u8];
    for seq in [65530u16, 65531, 65533, 65533, 65532, 65535, 0, 1] {
        script.extend_from_slice(&step(seq, 2, 1000));
    }
    script.extend_from_slice(&[2, 0, 0, 0x30, 0x75, 0, 0, 0]); // 30 ms of silence, watchdog
    script.extend_from_slice(&step(7, 1, 1000));
    put("fri_session", "lifecycle.bin", &script);

    // Subscriber protocol: mode 0 (parsers) gets every message kind.
    let mut buf = vec![0u8; 1024];
    let proto = |name: &str, bytes: &[u8]| {
        let mut v = vec![0u8];
        v.extend_from_slice(bytes);
        put("subscriber_protocol", name, &v);
    };
    let bodies = [
        (
            "subscribe",
            RequestBody::Subscribe(SubscribeRepr::default()),
        ),
        (
            "renew",
            RequestBody::Renew {
                lease_id: 0x1122_3344_5566_7788,
            },
        ),
        ("unsubscribe", RequestBody::Unsubscribe { lease_id: 9 }),
        ("status", RequestBody::Status),
    ];
    for (name, body) in bodies {
        let n = Request {
            request_id: 7,
            body,
        }
        .emit(&mut buf, 0)
        .expect("emit");
        proto(&format!("{name}.bin"), &buf[..n]);
    }
    let phases: Vec<String> = full.meta.phase_names.clone();
    let ack = AckRepr {
        request_id: 7,
        lease_id: 0x1122_3344_5566_7788,
        lease_ms: 5000,
        decimation: 1,
        encoding: Encoding::Binary,
        phases: PhaseNames::Borrowed(&phases),
    };
    let n = ack.emit(&mut buf).expect("emit");
    proto("ack.bin", &buf[..n]);
    let nak = NakRepr {
        request_id: 9,
        reason: NakReason::Full,
        detail: 16,
    };
    let n = nak.emit(&mut buf).expect("emit");
    proto("nak.bin", &buf[..n]);
    let n = emit_status_header(3, &mut buf).expect("emit");
    let mut status = buf[..n].to_vec();
    status.extend_from_slice(br#"{"publisher":{"subscribers":1}}"#);
    proto("status_reply.bin", &status);
    let mut sample = SampleRepr {
        seq: 1234,
        recv_realtime_ns: 1_765_000_000_123_456_789,
        fri_timestamp: 12.5,
        fri_seq: 1234,
        state: WireState::from_code(2),
        quality: WireQuality::from_code(3),
        flags: 1,
        truth_phase: 2,
        missing_before: 1,
        n_phases: 5,
        decision: 1,
        decision_filtered: 1,
        valid: true,
        margin: 4.25,
        margin_filtered: 1.5,
        ..SampleRepr::default()
    };
    sample.log_likelihood[..5].copy_from_slice(&[-7.1, -2.0, -9.3, -12.0, f64::NEG_INFINITY]);
    sample.posterior[..5].copy_from_slice(&[0.01, 0.97, 0.01, 0.005, 0.005]);
    sample.posterior_filtered[..5].copy_from_slice(&[0.02, 0.95, 0.01, 0.01, 0.01]);
    let mut bin = [0u8; SAMPLE_LEN];
    sample.emit(&mut bin);
    proto("sample.bin", &bin);
    let mut json = Vec::new();
    sample.write_json(&phases, &mut json);
    proto("sample.json", &json);
    // Mode 1 (control plane): subscribe, confirm, status, renew from a foreign source,
    // a raw 20-byte junk datagram, unsubscribe. Header: [op, source, dt, a, b, c].
    let script: Vec<u8> = [
        [2u8, 0, 1, 1, 2, 0],
        [3, 0, 1, 2, 0, 0],
        [7, 1, 1, 3, 10, 200],
        [3, 20, 1, 4, 0, 0],
        [2, 24, 1, 5, 0, 0],
        [5, 0, 50, 6, 0, 0],
    ]
    .concat();
    let mut v = vec![1u8];
    v.extend_from_slice(&script);
    v.extend_from_slice(&[0, 0, 1, 20, 0, 0]);
    v.extend_from_slice(&buf[..20]);
    put("subscriber_protocol", "control_script.bin", &v);

    // Config: the shipped file, an empty one, a small override.
    let toml = std::fs::read(root().join("config/contactd.toml")).expect("config/contactd.toml");
    put("config_parse", "contactd.toml", &toml);
    put("config_parse", "empty.toml", b"");
    put(
        "config_parse",
        "small.toml",
        b"[fri]\nlisten = \"127.0.0.1:49938\"\nallow = [\"127.0.0.1\"]\n\n[publish]\nmax_subscribers = 4\n",
    );

    // Models: a classifier trained on the short run (fixed mixture, quick) and a bare GMM.
    let cfg = TrainConfig {
        fixed: Some(MixtureConfig::wrench(2, Covariance::Full, 1e-3)),
        leak_grid: vec![1e-3],
        tempering_grid: vec![0.2],
        max_iter: 30,
        max_fit_samples: 1000,
        ..TrainConfig::default()
    };
    let second = read_mcap(&root().join("sim/runs/shore30/run_01.mcap"))
        .expect("run_01")
        .0;
    let (model, _) = train(&cfg, &[full.clone(), second], None).expect("train a seed model");
    let mut m = vec![0u8];
    m.extend_from_slice(model.to_json().as_bytes());
    put("model_load", "classifier.json", &m);
    let data: Vec<f64> = full.wrench[..500]
        .iter()
        .flat_map(|w| w[..3].to_vec())
        .collect();
    let gmm = GmmParams::new(2)
        .fit(&data, 3)
        .expect("fit a seed GMM")
        .model;
    let mut g = vec![1u8];
    g.extend_from_slice(gmm.to_json().as_bytes());
    put("model_load", "gmm.json", &g);

    // CSV: 40 samples of the bundled run, with and without labels.
    let csv = to_csv_string(&head(&full, 40));
    put(
        "csv_import",
        "run_head.csv",
        &[&[5u8][..], csv.as_bytes()].concat(),
    );
    let mut unlabelled = head(&full, 10);
    unlabelled.phase = None;
    put(
        "csv_import",
        "unlabelled.csv",
        &[&[5u8][..], to_csv_string(&unlabelled).as_bytes()].concat(),
    );

    // MCAP: a 150-sample cut of the bundled run, a session recording with classifier topics,
    // and seeds for the cut-and-damage and structured modes.
    let tmp = std::env::temp_dir().join(format!("contactd-seeds-{}", std::process::id()));
    std::fs::create_dir_all(&tmp).expect("temp dir");
    let small = tmp.join("small.mcap");
    write_mcap(&head(&full, 150), &small).expect("write small mcap");
    put(
        "mcap_read",
        "bundled_head.mcap",
        &std::fs::read(&small).expect("read back"),
    );
    let sess = tmp.join("session.mcap");
    let mut w = SessionWriter::create(
        &sess,
        WriterOptions {
            phase_names: phases.clone(),
            chunk_size: 2048,
            ..WriterOptions::default()
        },
    )
    .expect("session writer");
    for i in 0..40u64 {
        let t = i * 10_000_000;
        w.write_wrench(t, t, &full.wrench[i as usize])
            .expect("wrench");
        w.write_label(t, 1 + (i / 10) as u8).expect("label");
        w.write_likelihoods(t, t, &phases, &[-1.0; 5], &[0.2; 5], &[0.2; 5])
            .expect("lik");
        w.write_decision(t, t, 1, &phases[1], 1, 0.9, 0)
            .expect("decision");
    }
    w.attach("contactd.toml", "application/toml", &toml)
        .expect("attach");
    let sess = w.finish().expect("finish");
    let bytes = std::fs::read(&sess).expect("read back");
    put("mcap_read", "session.mcap", &bytes);
    put(
        "mcap_read",
        "session_cut.mcap",
        &bytes[..bytes.len() * 2 / 3],
    );
    put("mcap_read", "mode_cut.bin", &[1, 0x00, 0x20, 0, 0]);
    put(
        "mcap_read",
        "mode_cut_damage.bin",
        &[1, 0x00, 0x30, 0, 0, 0x00, 0x10, 0, 0, 0x40],
    );
    let mut structured = vec![2u8];
    for i in 0..20u8 {
        structured.extend_from_slice(&[6, 56, 10]);
        let mut body = [0u8; 56];
        body[4..8].copy_from_slice(&(u32::from(i) * 10_000_000).to_le_bytes());
        body[8..16].copy_from_slice(&1.5f64.to_le_bytes());
        structured.extend_from_slice(&body);
        structured.extend_from_slice(&[5, 1, 0, 1 + i / 7]);
    }
    structured.extend_from_slice(&[7, 9, 2]);
    structured.extend_from_slice(br#"["a","b"]"#);
    put("mcap_read", "mode_structured.bin", &structured);
    let _ = std::fs::remove_dir_all(&tmp);
    println!("seeds written to {}", root().join("fuzz/seeds").display());
}
