//! The `contactd` daemon and CLI: the only crate where threads, sockets, config and files meet.

pub mod cli;
pub mod clock;
pub mod config;
pub mod daemon;
pub mod plot;
pub mod publish;
pub mod telemetry;
