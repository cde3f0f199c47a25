//! What the CLI prints for a person besides its own output: the log subscriber and the text
//! of an error.

/// The text `contactd` prints for an error: the message, then each cause in the chain that
/// the text so far does not already say (many errors print their cause and also return it as
/// their `source`; printing both would say the same thing twice).
pub fn error_text(err: &anyhow::Error) -> String {
    let mut out = String::new();
    for cause in err.chain() {
        let c = cause.to_string();
        if out.contains(c.as_str()) {
            continue;
        }
        if !out.is_empty() {
            out.push_str(": ");
        }
        out.push_str(&c);
    }
    out
}

/// Installs a `tracing` subscriber for the CLI (RUST_LOG, default `info`); a second call is a
/// no-op.
pub fn init_tracing() {
    init_tracing_with_default("info");
}

/// As [`init_tracing`] with another default filter when RUST_LOG is unset.
pub fn init_tracing_with_default(default: &str) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .try_init();
}
