//! Command-line parsing and dispatch (clap). Library errors become `anyhow` errors here only.

mod demo;
mod events;
mod inspect;
mod model;
mod simulate;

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
    /// Runs the built-in hand through forward kinematics and Jacobians at a few poses and
    /// renders them (no downloads needed).
    Demo(demo::DemoArgs),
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
}

pub fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Demo(a) => demo::run(&a),
        Command::Model(c) => model::run(c),
        Command::Events(c) => events::run(c),
        Command::Inspect(c) => inspect::run(c),
        Command::Simulate(a) => simulate::run(&a),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
