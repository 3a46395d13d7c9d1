//! Command-line parsing and dispatch (clap). Library errors become `anyhow` errors here only.

mod common;
mod demo;
mod events;
mod fit;
#[cfg(feature = "flownet")]
mod flownet;
mod inspect;
#[cfg(feature = "flownet")]
mod keynet;
mod logging;
mod merge;
mod model;
mod refine;
mod simulate;
mod study;
mod track;

use clap::{Parser, Subcommand};

/// EvHandFit: hand tracking in event streams by MANO model fitting.
#[derive(Debug, Parser)]
#[command(name = "evhandfit", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Simulates a short sequence with the built-in hand, fits perturbed starts, prints the
    /// MPJPE before and after and writes demo.rrd (no downloads needed).
    Demo(demo::DemoArgs),
    /// Fits one window of a sequence.
    Fit(fit::FitArgs),
    /// Tracks whole sequences window by window.
    Track(track::TrackArgs),
    /// Refines a network's predictions (JSON/CSV/npz, EvHandPose layout).
    Refine(refine::RefineArgs),
    /// Merges sharded `track` outputs.
    Merge(merge::MergeArgs),
    /// Hand model files: info, convert, forward, render, build-builtin.
    #[command(subcommand)]
    Model(model::ModelCommand),
    /// Simulates a sequence folder (events + EvRealHands-style annot.json) with the built-in hand.
    Simulate(simulate::SimulateArgs),
    /// One window of a sequence: the IWEs, the mesh flow, the per-term losses.
    #[command(subcommand)]
    Inspect(inspect::InspectCommand),
    /// Event files: info, convert.
    #[command(subcommand)]
    Events(events::EventsCommand),
    /// The paper's fitting studies: the σ-noise ablation, the loss ablation, the flow representations
    #[command(subcommand)]
    Study(study::StudyCommand),
    /// The learned FlowNet: train on simulated windows, evaluate on a held-out set.
    #[cfg(feature = "flownet")]
    #[command(subcommand)]
    Flownet(flownet::FlownetCommand),
    /// The keypoint network: train on randomised simulated windows, evaluate on a held-out set.
    #[cfg(feature = "flownet")]
    #[command(subcommand)]
    Keynet(keynet::KeynetCommand),
}

pub fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Demo(a) => demo::run(&a),
        Command::Fit(a) => fit::run(&a),
        Command::Track(a) => track::run(&a),
        Command::Refine(a) => refine::run(&a),
        Command::Merge(a) => merge::run(&a),
        Command::Model(c) => model::run(c),
        Command::Events(c) => events::run(c),
        Command::Inspect(c) => inspect::run(c),
        Command::Simulate(a) => simulate::run(&a),
        Command::Study(c) => study::run(c),
        #[cfg(feature = "flownet")]
        Command::Flownet(c) => flownet::run(c),
        #[cfg(feature = "flownet")]
        Command::Keynet(c) => keynet::run(c),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    /// clap's own consistency checks of every subcommand (unique names, valid defaults), which
    /// otherwise run only when a debug build parses that subcommand. (clap compiles them only
    /// with debug assertions: this checks in `cargo test`'s profile, not with `--release`.)
    #[test]
    fn the_command_line_is_consistent() {
        use clap::CommandFactory;
        super::Cli::command().debug_assert();
    }
}
