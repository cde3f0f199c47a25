//! `contactd-emulator`: a software KUKA KRC 2lr, the controller's side of FRI (LWR 4+,
//! `friComm.h` 1.17), that replays recorded peg-in-hole runs over UDP at the real rate.
//!
//! * [`krc::Krc`]: the sans-IO controller. It emits 916-byte measurements every period from a
//!   [`contactd_recording::Run`] (or `contactd_sim::simulate`), plays a scripted KRL program
//!   (OFF → `friOpen` → MON → PERFECT → `friStart` → CMD → `friStop` → `friClose`, KRL slot
//!   handshakes), and judges the remote like a KRC (answer rate, latency, jitter, misses over the
//!   last 100 packets → `intf.stat` and quality; fallback to MON; every reply checked).
//! * [`faults::FaultInjector`]: a seeded wrapper around sender and receiver (drop, duplicate,
//!   reorder, delay/jitter, corrupt, truncate, wrong id, foreign source), counting each fault.
//! * [`rt::Emulator`]: the real-time I/O layer: absolute-deadline sender thread, receiver
//!   thread, send-jitter and RTT histograms, a [`report::Report`].
//! * [`remote`]: a minimal answering remote built from `contactd-fri`, for tests and benchmarks.
//! * [`config::EmulatorConfig`]: TOML config (`config/emulator.toml` documents every key).
//!
//! # Contracts
//! * **Conventions with the daemon**: the run's ground-truth phase (1..=N, 0 = none) is in
//!   `$FRI_TO_INT[8]` (`msr.krl.int[7]`) and the run time in s in `$FRI_TO_REA[8]`
//!   (`msr.krl.real[7]`); both slots are configurable (`truth_phase_slot`, `run_time_slot`).
//! * **Wire**: the wrench goes into `estExtTcpFT` through `MsrRepr::set_wrench` (the wire order
//!   Fx Fy Fz Tz Ty Tx is handled by `contactd-fri`). When the run's rate equals 1/T, datagram k
//!   carries recorded sample k (f64 → f32 rounding only); otherwise see [`source`].
//! * **Speed**: `speed = s` sends every T/s of wall time; the datagrams still claim
//!   `desiredMsrSampleTime = T` and KRC time advances T per datagram, so a run ends s× sooner.
//! * **Determinism**: [`krc::Krc`] and [`faults::FaultInjector`] read no clock and no OS state;
//!   same config, same run, same call sequence → same bytes.
//! * **No panics on any input**: bad config, runs and replies give typed errors or counted
//!   violations.
//! * The quality thresholds are ours: KUKA's real ones are internal to the KRC and not public.
//!
//! # Example: the KRC and a `contactd-fri` session in memory, on a virtual clock
//! ```
//! use core::time::Duration;
//! use contactd_emulator::{EmulatorConfig, Krc};
//! use contactd_fri::session::{Session, SessionConfig};
//! use contactd_fri::wire::{CMD_LEN, MSR_LEN, MsrRepr};
//! use contactd_recording::Run;
//!
//! let mut run = Run::default();
//! run.meta.rate_hz = Some(100.0);
//! for i in 0..50 {
//!     run.t.push(i as f64 * 0.01);
//!     run.wrench.push([0.0, 0.0, -5.0, 0.0, 0.0, 0.0]);
//! }
//! let mut krc = Krc::new(EmulatorConfig::default(), run).unwrap();
//! let mut session = Session::new(SessionConfig::default());
//! let (mut msr_buf, mut cmd_buf) = ([0u8; MSR_LEN], [0u8; CMD_LEN]);
//! while let Some(now) = krc.poll_timeout() {
//!     if krc.poll_transmit(now, &mut msr_buf).is_some() {
//!         let msr = MsrRepr::parse(&msr_buf).unwrap();
//!         let _ = session.on_measurement(now, &msr);
//!         if let Some(n) = session.poll_transmit(now, &mut cmd_buf) {
//!             krc.on_reply(now + Duration::from_micros(100), &cmd_buf[..n]);
//!         }
//!     }
//! }
//! let report = krc.report();
//! assert!(report.entered_cmd() && report.script.completed);
//! assert_eq!(report.violations.total(), 0);
//! ```

pub mod config;
pub mod error;
pub mod faults;
pub mod judge;
pub mod krc;
pub mod model;
pub mod remote;
pub mod report;
pub mod rt;
pub mod source;

pub use config::{EmulatorConfig, FaultConfig, KrcState, QualityLevel, ScriptStep};
pub use error::{ConfigError, EmulatorError};
pub use faults::{FaultCounts, FaultInjector};
pub use krc::{Krc, KrcEvent};
pub use remote::{RemoteConfig, RemoteHandle, RemoteStats, spawn_min_remote};
pub use report::{Percentiles, Report, ViolationKind, Violations};
pub use rt::{Emulator, EmulatorHandle};
