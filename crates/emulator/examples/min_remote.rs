//! A minimal FRI remote side built with `contactd-fri` (socket + session): binds a port, answers
//! every measurement at once, mirrors the setpoint, and prints what it counted.
//!
//! ```text
//! cargo run --release -p contactd-emulator --example min_remote -- 127.0.0.1:49938 65
//! ```
//! Arguments: bind address (default 127.0.0.1:49938), seconds to run (default 10).

use std::net::SocketAddr;
use std::time::Duration;

use contactd_emulator::remote::{RemoteConfig, spawn_min_remote};

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let bind: SocketAddr = args
        .next()
        .as_deref()
        .unwrap_or("127.0.0.1:49938")
        .parse()?;
    let seconds: f64 = args.next().as_deref().unwrap_or("10").parse()?;
    let remote = spawn_min_remote(bind, RemoteConfig::default())?;
    eprintln!(
        "min_remote: listening on {} for {seconds} s",
        remote.local_addr()
    );
    std::thread::sleep(Duration::from_secs_f64(seconds));
    let s = remote.stop()?;
    println!("{}", serde_json::to_string_pretty(&s)?);
    Ok(())
}
