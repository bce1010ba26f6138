//! `timtam`: the command line of the timtam studio, and the studio itself when run with
//! no subcommand. Errors are reported once, as one line, with a non-zero exit.

fn main() -> std::process::ExitCode {
    match timtam_studio::cli::run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("timtam: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
