//! `contactd export`: an MCAP (or CSV) run into CSV (or MCAP), by the output's extension.

use std::path::PathBuf;

use contactd_recording::mcap::read_mcap;
use contactd_recording::{load_run, save_run};

/// Convert a recorded run into CSV (`t,fx,fy,fz,tx,ty,tz[,phase]`, plus pose/joint columns when
/// present); the format of both sides follows the extension.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The run to read (`.mcap` or `.csv`).
    pub input: PathBuf,
    /// The file to write (`.csv` or `.mcap`); written to a temporary file and renamed.
    #[arg(short, long)]
    pub output: PathBuf,
}

/// Converts; a truncated MCAP input is exported with what was recovered and a warning.
pub fn run(args: Args) -> anyhow::Result<()> {
    let is_mcap = args
        .input
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("mcap"));
    let run = if is_mcap {
        let (run, report) = read_mcap(&args.input)?;
        if report.truncated {
            eprintln!(
                "contactd: warning: {} is truncated ({}); exporting the {} samples of {} complete chunk(s)",
                args.input.display(),
                report.stop_reason.as_deref().unwrap_or("no footer"),
                run.len(),
                report.chunks_recovered
            );
        }
        for note in &report.notes {
            eprintln!("contactd: note: {note}");
        }
        run
    } else {
        load_run(&args.input)?
    };
    save_run(&run, &args.output)?;
    println!(
        "{} -> {}: {} samples",
        args.input.display(),
        args.output.display(),
        run.len()
    );
    Ok(())
}
