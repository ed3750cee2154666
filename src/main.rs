//! The `milc` command: parse arguments, dispatch, map errors to exit codes
//! (0 success, 1 runtime failure, 2 bad usage or input). Nothing else.

mod cli;

use std::process::ExitCode;

fn main() -> ExitCode {
    large_blocks_returned();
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

/// glibc's allocator raises its mmap threshold each time a large block is
/// freed (up to 32 MB), so that later column-sized blocks (8 MB at
/// N = 1e6) come from the heap, whose freed holes are seldom returned to
/// the system: `learn` at N = 1e6 peaked at 282 MB resident for ~200 MB
/// live (issue 21). A fixed threshold of 1 MB keeps every large block in
/// its own mapping, returned when freed. Elsewhere nothing is done.
fn large_blocks_returned() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        extern "C" {
            fn mallopt(param: std::ffi::c_int, value: std::ffi::c_int) -> std::ffi::c_int;
        }
        const M_MMAP_THRESHOLD: std::ffi::c_int = -3;
        // SAFETY: mallopt only sets an allocator parameter; called first
        // thing in main, before any thread exists.
        unsafe {
            mallopt(M_MMAP_THRESHOLD, 1 << 20);
        }
    }
}
