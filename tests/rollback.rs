//! Issue 15, both or neither: a commit whose rename fails midway restores
//! every file it already replaced. The failure is injected through the
//! binary's test hook `MILC_FAULT_AFTER_RENAMES=N` (`io::output::FAULT_HOOK`:
//! rename N + 1 fails), and made real by an immutable sidecar and by a
//! folder where the sidecar goes.

use std::path::Path;
use std::process::Command;

use crate::common::*;

/// The binary's test hook (documented at `milc::io::output::FAULT_HOOK`).
const FAULT_HOOK: &str = "MILC_FAULT_AFTER_RENAMES";

/// `milc learn trial_00.csv --config axis.toml ARGS` in `dir` with the
/// fault hook set to `fault` (when given); exit status and stderr.
fn learn_with_fault(dir: &Path, fault: Option<usize>, args: &[&str]) -> (Option<i32>, String) {
    let mut c = milc_cmd();
    c.current_dir(dir)
        .args(["learn", "trial_00.csv", "--config", "axis.toml"])
        .args(args);
    match fault {
        Some(n) => c.env(FAULT_HOOK, n.to_string()),
        None => c.env_remove(FAULT_HOOK),
    };
    let o = c.output().unwrap();
    (
        o.status.code(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

/// A run folder that has learned once: ff_01.csv and ff_01.json exist.
/// Its trial is then changed (y_t by 1 um), so that a new learn with
/// --force would write a different pair: a restored old file is told
/// from a new one by its bytes.
fn learned_once() -> tempfile::TempDir {
    let dir = fixture("");
    let d = dir.path();
    let (code, e) = learn_with_fault(d, None, &[]);
    assert_eq!(code, Some(0), "{e}");
    let cfg = axis_x();
    let mut t = milc::io::Trial::read(&d.join("trial_00.csv"), Some(cfg.ts())).unwrap();
    t.y_t.iter_mut().for_each(|v| *v += 1e-3);
    std::fs::write(d.join("trial_00.csv"), t.to_csv()).unwrap();
    dir
}

/// With --force over an existing pair, the 2nd rename (the sidecar)
/// fails: the new ff_01.csv already in place is taken back, the old one
/// restored byte for byte, the old sidecar kept, no temporary left, exit 1
/// (a failure at run time, not bad input) naming the file and the cause.
/// The first rename failing leaves everything as it was too. Without the
/// fault the same command replaces both (so the bytes differ: the test
/// can tell an old file from a new one).
#[test]
fn a_failed_second_rename_restores_the_old_pair() {
    let dir = learned_once();
    let d = dir.path();
    for fault in [1, 0] {
        let before = snapshot(d);
        let (code, e) = learn_with_fault(d, Some(fault), &["--force"]);
        assert_eq!(code, Some(1), "fault {fault}: {e}");
        assert!(e.contains("rename failed") && e.contains("ff_01."), "{e}");
        assert!(
            e.contains("not written after all"),
            "the printed summary is taken back: {e}"
        );
        assert!(!e.contains("panicked"), "{e}");
        assert_eq!(
            snapshot(d),
            before,
            "fault {fault}: the folder changed: {e}"
        );
        assert_no_temp_files(d);
    }
    // New outputs (no --force, nothing to restore): the one renamed goes.
    let before = snapshot(d);
    let (code, e) = learn_with_fault(d, Some(1), &["--out", "new.csv"]);
    assert_eq!(code, Some(1), "{e}");
    assert_eq!(snapshot(d), before, "{e}");
    // The same command without the fault replaces both.
    let old_csv = std::fs::read(d.join("ff_01.csv")).unwrap();
    let old_json = std::fs::read(d.join("ff_01.json")).unwrap();
    let (code, e) = learn_with_fault(d, None, &["--force"]);
    assert_eq!(code, Some(0), "{e}");
    assert_ne!(std::fs::read(d.join("ff_01.csv")).unwrap(), old_csv);
    assert_ne!(std::fs::read(d.join("ff_01.json")).unwrap(), old_json);
    assert_no_temp_files(d);
}

/// A folder where the sidecar goes: refused before anything is written
/// (exit 2), even with --force: no new ff beside a missing sidecar.
#[test]
fn a_folder_where_the_sidecar_goes_leaves_the_old_ff() {
    let dir = learned_once();
    let d = dir.path();
    std::fs::remove_file(d.join("ff_01.json")).unwrap();
    std::fs::create_dir(d.join("ff_01.json")).unwrap();
    let before = snapshot(d);
    let (code, e) = learn_with_fault(d, None, &["--force"]);
    assert_eq!(code, Some(2), "{e}");
    assert!(e.contains("ff_01.json") && e.contains("folder"), "{e}");
    assert_eq!(snapshot(d), before, "{e}");
    assert!(d.join("ff_01.json").is_dir());
    assert_no_temp_files(d);
}

/// An immutable old sidecar (`chattr +i`): the rename over it fails for
/// real (EPERM, even for root); the new ff_01.csv renamed before it is
/// taken back, so the old pair stays. Skipped where `chattr` cannot set
/// the flag (no such tool, a file system without it, no capability).
#[cfg(unix)]
#[test]
fn an_immutable_old_sidecar_leaves_the_old_pair() {
    let dir = learned_once();
    let d = dir.path();
    let side = d.join("ff_01.json");
    let set = |flag: &str| {
        Command::new("chattr")
            .arg(flag)
            .arg(&side)
            .output()
            .is_ok_and(|o| o.status.success())
    };
    if !set("+i") {
        eprintln!("chattr +i not possible here: test skipped");
        return;
    }
    let before = snapshot(d);
    let (code, e) = learn_with_fault(d, None, &["--force"]);
    let after = snapshot(d);
    let left: Vec<String> = after
        .keys()
        .filter(|k| k.contains(".milc-"))
        .cloned()
        .collect();
    set("-i");
    assert_eq!(code, Some(1), "{e}");
    assert!(e.contains("ff_01.json"), "{e}");
    assert_eq!(after, before, "the folder changed: {e}");
    assert!(left.is_empty(), "{left:?}");
}
