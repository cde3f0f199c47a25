//! The `contactd` daemon and CLI: the only crate where threads, sockets, config and files meet.

pub mod cli;
pub mod plot;
