//! `morphlink`: plan, simulate and fly a morphing quadrotor.
//!
//! Logs go to stderr, filtered by `RUST_LOG` (default `info` for morphlink,
//! `warn` for everything else).

use clap::{Parser, Subcommand};
use morphlink::cmd;
use std::process::ExitCode;

#[derive(Debug, Parser)]
#[command(
    name = "morphlink",
    version,
    about = "Plan and fly a morphing quadrotor over MAVLink"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Plan a mission file offline: summary, trajectory.csv, summary.json, plots.
    Plan(cmd::plan::PlanArgs),
    /// Plan a mission and fly it in one process against the plant (faster than real time).
    Sim(cmd::sim::SimArgs),
    /// The companion service: ground stations, planner, MPC, flight controller.
    Serve(cmd::serve::ServeArgs),
}

fn main() -> ExitCode {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn,morphlink=info"));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Plan(args) => cmd::plan::run(args).map_err(|e| e.to_string()),
        Command::Sim(args) => cmd::sim::run(args).map_err(|e| e.to_string()),
        Command::Serve(args) => cmd::serve::run(args).map_err(|e| e.to_string()),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("morphlink: {e}");
            ExitCode::FAILURE
        }
    }
}
