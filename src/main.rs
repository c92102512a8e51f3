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
    /// Fly the paper mission end to end (SITL + serve + a ground station) and write report.html.
    Demo(cmd::demo::DemoArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    // The demo runs SITL and service in this process: their info logs
    // would bury its progress bar, so it shows warnings only by default.
    let default = match cli.command {
        Command::Demo(_) => "warn",
        _ => "warn,morphlink=info",
    };
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .init();
    let result = match &cli.command {
        Command::Plan(args) => cmd::plan::run(args).map_err(|e| e.to_string()),
        Command::Sim(args) => cmd::sim::run(args).map_err(|e| e.to_string()),
        Command::Serve(args) => cmd::serve::run(args).map_err(|e| e.to_string()),
        Command::Demo(args) => cmd::demo::run(args).map_err(|e| e.to_string()),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("morphlink: {e}");
            ExitCode::FAILURE
        }
    }
}
