//! The contactd subscriber protocol: what a program receives from a running contactd daemon and
//! how it asks for it. `docs/subscriber-protocol.md` is the specification; this crate is its
//! reference implementation, and the only thing a third-party subscriber needs to depend on.
//!
//! - [`protocol`]: the message layouts (SUBSCRIBE, RENEW, UNSUBSCRIBE, STATUS, ACK, NAK,
//!   SAMPLE, SAMPLE_PRIOR, STATUS_REPLY and the JSON sample), parse and emit, the flag bits.
//!   Sans-IO: no socket, no clock.
//! - [`health`]: the link-health record (kind `0x12` and its JSON form), sent to leases that
//!   ask for it.
//! - [`client`]: a blocking client over `std::net::UdpSocket` ([`client::Subscriber`],
//!   [`client::status`]), used by `contactd watch`, `contactd demo` and the tests.
//!
//! What it never does: depend on anything but the standard library and serde (for the JSON
//! encoding), run anything async, or know about FRI, models or the daemon's threads. The
//! daemon's publisher (`contactd-daemon`) is built on [`protocol`], so both sides share one
//! definition of every byte.

pub mod client;
mod clock;
pub mod health;
pub mod protocol;

pub use protocol::{Encoding, SampleRepr};
