//! The command line: one subcommand per file, each a clap `Args` struct and a `run` function.

use clap::{Parser, Subcommand};

pub mod anomaly;
pub mod demo;
pub mod doctor;
pub mod eval;
pub mod export;
pub mod fit;
pub mod fleet_demo;
pub mod import;
pub mod plot;
pub mod prior;
pub mod run;
pub mod sim;
pub mod terminal;
pub mod train;
pub mod watch;

pub use terminal::{error_text, init_tracing, init_tracing_with_default};

/// Live contact-state classification for KUKA LWR peg-in-hole assembly over FRI.
#[derive(Debug, Parser)]
#[command(name = "contactd", version, about, long_about = None)]
pub struct Cli {
    /// The subcommand to run.
    #[command(subcommand)]
    pub command: Command,
}

/// Every subcommand of `contactd`.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Replay a bundled run through the FRI emulator into the daemon and print the live phase.
    Demo(demo::Args),
    /// Run the daemon next to a KRC: answer FRI, classify, publish, record.
    Run(run::Args),
    /// Subscribe to a running daemon and print its decisions.
    Watch(watch::Args),
    /// N emulated robots and N daemons on Zenoh, one fleet consumer: live phases and figures.
    FleetDemo(fleet_demo::Args),
    /// Fit one mixture per phase for a sweep of M (the benchmark against scikit-learn).
    Fit(fit::Args),
    /// Train a contact-state model (DSM selection by cross-validation).
    Train(train::Args),
    /// Evaluate a model on test runs: CSR, confusion matrix, baselines.
    Eval(eval::Args),
    /// Convert a CSV run into MCAP.
    Import(import::Args),
    /// Convert an MCAP run into CSV.
    Export(export::Args),
    /// Simulate a labelled peg-in-hole run.
    Sim(sim::Args),
    /// Copy a run with one anomaly in it (jam, collision, lost peg, sensor offset).
    Anomaly(anomaly::Args),
    /// Plot a run, a training report, an evaluation or model outputs.
    Plot(plot::Args),
    /// Behaviour priors (GMM/GMR): train and evaluate.
    Prior(prior::Args),
    /// Check this host for FRI at a rate: kernel, limits, NIC, measured wake-up latency.
    Doctor(doctor::Args),
}

/// Runs the chosen subcommand.
pub fn dispatch(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Demo(a) => demo::run(a),
        Command::Run(a) => run::run(a),
        Command::Watch(a) => watch::run(a),
        Command::FleetDemo(a) => fleet_demo::run(a),
        Command::Fit(a) => fit::run(a),
        Command::Train(a) => train::run(a),
        Command::Eval(a) => eval::run(a),
        Command::Import(a) => import::run(a),
        Command::Export(a) => export::run(a),
        Command::Sim(a) => sim::run(a),
        Command::Anomaly(a) => anomaly::run(a),
        Command::Plot(a) => plot::run(a),
        Command::Prior(a) => prior::run(a),
        Command::Doctor(a) => doctor::run(a),
    }
}
