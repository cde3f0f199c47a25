//! `contactd-fri`: the KUKA **LWR 4 / LWR 4+ FRI on the KRC 2lr** (KUKA.FastResearchInterface,
//! `friComm.h` revision 1.17, FRI version `1.0.4101.8198`), remote side. Not the Sunrise/iiwa FRI
//! (protobuf, port 30200), which is a different protocol.
//!
//! Layout and rules: `docs/fri-protocol.md` (§4 measurement 916 B, §5 command 376 B, §6 counters,
//! §7 session life cycle).
//!
//! * [`wire`]: zero-copy views ([`wire::MsrPacket`], [`wire::CmdPacket`]) and typed values
//!   ([`wire::MsrRepr`], [`wire::CmdRepr`]) that parse and emit.
//! * [`session`]: the sans-IO session ([`session::Session`]): counters, state, quality,
//!   mirroring, frozen flags, KRL slots, watchdog, events.
//! * [`socket`]: a thin socket2 layer ([`socket::FriSocket`]).
//!
//! # Contracts
//!
//! * **No panic on any input.** `MsrRepr::parse`/`CmdRepr::parse` accept any byte slice and
//!   return a typed [`wire::DecodeError`] naming field, byte offset and value. After a view's
//!   `new_checked` succeeds, no accessor panics. Session calls never panic.
//! * **No allocation** in parse, emit, any [`session::Session`] method after `new`, or in
//!   [`socket::FriSocket::recv`]/[`socket::FriSocket::send_to`] (proved by `tests/no_alloc.rs`).
//! * **No I/O and no clock outside [`socket`]**: time enters as `core::time::Duration`.
//! * No `unsafe` code.

#![forbid(unsafe_code)]

pub mod session;
pub mod socket;
pub mod wire;

/// The FRI remote port (`FRI_DEFAULT_SERVER_PORT`).
pub const DEFAULT_PORT: u16 = 49938;
