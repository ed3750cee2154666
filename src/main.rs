//! The `milc` command: parse arguments, dispatch, map errors to exit codes
//! (0 success, 1 runtime failure, 2 bad usage or input). Nothing else.

mod cli;

use std::process::ExitCode;

fn main() -> ExitCode {
    match cli::run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            let code = cli::exit_code(&e);
            if code != 0 {
                eprintln!("milc: error: {e:#}");
            }
            ExitCode::from(code as u8)
        }
    }
}
