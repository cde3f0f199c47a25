//! Is this Linux host fit to answer FRI at a given rate? The library behind `contactd doctor`.
//!
//! Four layers, each usable alone:
//! - [`parse`]: pure parsers over the text of `/proc`, `/sys` and `ethtool -c` (tested on
//!   recorded fixtures in `tests/fixtures/`);
//! - [`facts`]: reads those files under a root directory (`/` here, a fixture tree in tests)
//!   into [`HostFacts`]; [`nic`] adds NIC coalescing from the running kernel;
//! - [`probe`] and [`measure`]: what the process may do (SCHED_FIFO, `mlock`), tried on scratch
//!   threads, and the wake-up latency at the rate (timer and UDP loopback, hdrhistogram);
//! - [`verdict`]: checks with reason and fix, and one [`Overall`] verdict.
//!
//! The measurement threads are the one reason this crate spawns threads; they live in the
//! doctor's own process, never in the daemon's (`scripts/tidy.py` lists the exception).

mod error;
mod examine;
pub mod facts;
pub mod measure;
pub mod nic;
pub mod parse;
pub mod probe;
mod sys;
pub mod verdict;

pub use error::Error;
pub use examine::{Options, examine};
pub use facts::HostFacts;
pub use measure::{Latency, Plan, Policy};
pub use probe::Probes;
pub use verdict::{Check, Overall, Report, Status};
