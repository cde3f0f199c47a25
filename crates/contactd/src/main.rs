//! `contactd`: the daemon and the command line around it.

use clap::Parser;

fn main() -> std::process::ExitCode {
    let cli = contactd::cli::Cli::parse();
    match contactd::cli::dispatch(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("contactd: error: {}", contactd::cli::error_text(&err));
            std::process::ExitCode::FAILURE
        }
    }
}
