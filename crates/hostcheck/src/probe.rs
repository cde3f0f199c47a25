//! What the process may actually do, tried rather than inferred: SCHED_FIFO on a scratch
//! thread (which then ends, so no thread of the caller changes policy) and `mlock` of a small
//! buffer (unlocked again at once).

use serde::Serialize;

use crate::sys;

/// The outcome of one attempt.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct Probe {
    /// The call succeeded.
    pub permitted: bool,
    /// What was tried and what the kernel said.
    pub detail: String,
}

/// Both attempts.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct Probes {
    /// `pthread_setschedparam(SCHED_FIFO, priority)` on a scratch thread.
    pub sched_fifo: Probe,
    /// `mlock` + `munlock` of 64 KiB.
    pub mlock: Probe,
}

/// Tries both at `priority` (1..=99, the `[rt] sched_fifo_priority` the daemon would ask for).
pub fn run(priority: u8) -> Probes {
    Probes {
        sched_fifo: fifo(priority),
        mlock: mlock(),
    }
}

fn fifo(priority: u8) -> Probe {
    let attempt = std::thread::Builder::new()
        .name("doctor-fifo-probe".into())
        .spawn(move || contactd_realtime::try_fifo_current(priority))
        .map_err(|e| e.to_string())
        .and_then(|h| {
            h.join()
                .map_err(|_| "the probe thread panicked".to_string())
        });
    match attempt {
        Ok(0) => Probe {
            permitted: true,
            detail: format!("SCHED_FIFO priority {priority} set on a scratch thread"),
        },
        Ok(rc) => Probe {
            permitted: false,
            detail: format!(
                "SCHED_FIFO priority {priority} refused: {}",
                std::io::Error::from_raw_os_error(rc)
            ),
        },
        Err(e) => Probe {
            permitted: false,
            detail: format!("could not start the probe thread: {e}"),
        },
    }
}

fn mlock() -> Probe {
    let buf = vec![1u8; 64 * 1024];
    match sys::mlock_roundtrip(&buf) {
        0 => Probe {
            permitted: true,
            detail: "mlock of 64 KiB succeeded".to_string(),
        },
        rc => Probe {
            permitted: false,
            detail: format!(
                "mlock of 64 KiB refused: {}",
                std::io::Error::from_raw_os_error(rc)
            ),
        },
    }
}
