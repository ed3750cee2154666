//! Command-line interface: one file per subcommand, each an `Args` struct
//! and a `run`. clap lives only here. No numerics: the subcommands convert
//! arguments, call the library and write through `io::atomic`.

use clap::{Parser, Subcommand};

mod build_model;
mod certify;
mod common;
mod export;
mod identify;
mod init;
mod learn;
mod report;
mod simulate;
mod trajectory;
mod tune;

/// Norm-optimal iterative learning control (MILC / DILC) for flexible CNC feed drives.
#[derive(Debug, Parser)]
#[command(name = "milc", version, about, long_about = None)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Form the learning model (DILC or MILC) from a config, check it, write it.
    BuildModel(build_model::Args),
    /// Convergence factor of the learning iteration per line of a measured FRF; a robustness cutoff.
    Certify(certify::Args),
    /// Write a feedforward in the form a controller plays (halstreamer, fixed-point tables).
    Export(export::Args),
    /// Estimate P_x and P_z from an identification record, fit a [plant] section.
    Identify(identify::Args),
    /// Write the first feedforward ff_00.csv for a reference.
    Init(init::Args),
    /// One norm-optimal update: trial_NN.csv -> ff_{NN+1}.csv and its sidecar.
    Learn(learn::Args),
    /// Play a feedforward on the simulated axis and record the trial (or an identification run).
    Simulate(simulate::Args),
    /// Write a jerk-limited S-curve reference, forward then backward (Figure 8).
    Trajectory(trajectory::Args),
    /// Choose [learning] (filter cutoff, gain, noise floor) from a measured FRF and trials.
    Tune(tune::Args),
    /// RMS and MAX of e_z, e_c and u_c per iteration, tables like Table 1, SVG figures.
    Report(report::Args),
}

pub fn run() -> anyhow::Result<()> {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            // --help and --version are not errors, unless they cannot be
            // printed (stdout on a full device: issue 23).
            use std::io::Write;
            let printed = e.print().and_then(|_| std::io::stdout().flush());
            let code = match (e.use_stderr(), printed) {
                (true, _) => 2,
                (false, Ok(())) => 0,
                (false, Err(ref p)) if p.kind() == std::io::ErrorKind::BrokenPipe => 0,
                (false, Err(p)) => {
                    let _ = writeln!(
                        std::io::stderr(),
                        "milc: error: <stdout>: cannot print ({p})"
                    );
                    1
                }
            };
            std::process::exit(code);
        }
    };
    match cli.command {
        Command::BuildModel(a) => build_model::run(a),
        Command::Certify(a) => certify::run(a),
        Command::Export(a) => export::run(a),
        Command::Identify(a) => identify::run(a),
        Command::Init(a) => init::run(a),
        Command::Learn(a) => learn::run(a),
        Command::Simulate(a) => simulate::run(a),
        Command::Trajectory(a) => trajectory::run(a),
        Command::Report(a) => report::run(a),
        Command::Tune(a) => tune::run(a),
    }
}

/// 2 for bad usage or input, 1 for a runtime failure; a broken pipe is not a failure.
pub fn exit_code(e: &anyhow::Error) -> i32 {
    for cause in e.chain() {
        if let Some(me) = cause.downcast_ref::<milc::Error>() {
            return me.exit_code();
        }
        if let Some(io) = cause.downcast_ref::<std::io::Error>() {
            if io.kind() == std::io::ErrorKind::BrokenPipe {
                return 0;
            }
        }
    }
    1
}
