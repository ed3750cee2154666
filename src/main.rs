//! The `milc` command: parse arguments, dispatch, map errors to exit codes
//! (0 success, 1 runtime failure, 2 bad usage or input). Nothing else.

mod cli;

use std::process::ExitCode;

fn main() -> ExitCode {
    quiet_on_broken_pipe();
    match cli::run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            let code = cli::exit_code(&e);
            if code != 0 {
                // Never panic here: a refusal with a full stderr still exits 2.
                use std::io::Write;
                let _ = writeln!(std::io::stderr(), "milc: error: {e:#}");
            }
            ExitCode::from(code as u8)
        }
    }
}

/// `milc report ... | head` closes our stdout early; `println!` then panics
/// with "Broken pipe". That is not a failure of milc: exit 0 quietly, as
/// Unix tools do, and keep every other panic's report.
fn quiet_on_broken_pipe() {
    let default = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let msg = info
            .payload()
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| info.payload().downcast_ref::<&str>().copied())
            .unwrap_or("");
        if msg.contains("Broken pipe") {
            std::process::exit(0);
        }
        // A print that escaped `print_out` (stdout full, stderr gone): a
        // runtime failure, said if stderr still takes it, never a crash.
        if msg.contains("failed printing to std") {
            use std::io::Write;
            let _ = writeln!(std::io::stderr(), "milc: error: {msg}");
            std::process::exit(1);
        }
        default(info);
    }));
}
