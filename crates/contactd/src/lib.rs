//! The `contactd` command line: one subcommand per file in [`cli`], and the figures of
//! `contactd plot` in [`plot`].
//!
//! What it never does: run the daemon's threads itself (that is `contactd-daemon`), define a
//! wire format (that is `contactd-subscriber` and `contactd-fri`), or hand a CLI argument struct
//! to a library: plots and libraries take plain parameters.

pub mod cli;
pub mod plot;
