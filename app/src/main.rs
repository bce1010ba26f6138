//! `timtam`: the command line of the timtam studio. Each subcommand is a thin shell over
//! `timtam-core`; errors are reported once, as one line, with a non-zero exit.

mod bench;
mod cli;

fn main() -> std::process::ExitCode {
    match cli::run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("timtam: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
