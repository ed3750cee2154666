//! Issue 21: from `milc::parallel::FROM_SAMPLES` samples `learn` computes
//! the update on a second thread beside the guard (discarded on a
//! refusal), the inverse `P_z^{-1} r_d` beside the Riccati pass and the
//! pass-band errors beside Q. Each is the same call on the same inputs, so
//! a run learned that way must write the very bytes a run on one thread
//! (`MILC_THREADS=1`) writes: no tolerance, any difference is a race or a
//! changed order of operations. The two-thread run sets `MILC_THREADS=2`,
//! so that it takes the second thread on a busy machine too.

use super::common::{milc_cmd, root, snapshot};

/// The README's loop (trajectory, init, then simulate and learn three
/// times) with the production law (Q in the standard form at 150 Hz, the
/// noise-aware adaptive gain), in a fresh folder; every file of the run.
fn run(one_thread: bool) -> std::collections::BTreeMap<String, Vec<u8>> {
    let dir = tempfile::tempdir().unwrap();
    let shipped = std::fs::read_to_string(root().join("configs/axis_x.toml")).unwrap();
    // The shipped file ends in [learning]: the law's keys join it.
    let law = shipped + "q_cutoff_hz = 150.0\nnoise_um = [0.003, 0.014]\naveraging_trials = 20.0\n";
    std::fs::write(dir.path().join("axis.toml"), law).unwrap();
    // One command line, its words split at spaces.
    let milc = |line: &str| {
        let mut c = milc_cmd();
        c.current_dir(dir.path()).args(line.split(' '));
        // "2": two threads even when the machine's cores are busy (unset,
        // learn takes the second thread only when a core is free).
        c.env(
            milc::parallel::THREADS_VAR,
            if one_thread { "1" } else { "2" },
        );
        c.assert().success();
    };
    milc("trajectory --config axis.toml --out ref.csv");
    milc("init --config axis.toml --reference ref.csv --out run");
    for j in 0..3 {
        milc(&format!(
            "simulate --ff run/ff_{j:02}.csv --out run/trial_{j:02}.csv"
        ));
        milc(&format!("learn run/trial_{j:02}.csv"));
    }
    snapshot(&dir.path().join("run"))
}

#[test]
fn learn_on_two_threads_writes_the_bytes_one_thread_writes() {
    let two = run(false);
    let one = run(true);
    // Long enough for the threads (the trajectory: 5921 samples plus the header).
    let rows = two["trial_00.csv"].iter().filter(|&&b| b == b'\n').count();
    assert!(rows > milc::parallel::FROM_SAMPLES, "{rows} rows");
    // The last step's guard compared with the previous trial and the
    // prediction, and the adaptive gain read the previous trial.
    let side = String::from_utf8_lossy(&two["ff_03.json"]).into_owned();
    assert!(side.contains("\"previous_trial\""), "{side}");
    assert!(side.contains("\"error_correlation\""), "{side}");
    assert_eq!(
        two.keys().collect::<Vec<_>>(),
        one.keys().collect::<Vec<_>>()
    );
    for (name, bytes) in &two {
        assert!(
            bytes == &one[name],
            "{name} differs between two threads and one"
        );
    }
}
