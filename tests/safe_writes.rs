//! Issue 15: never a clobbered or mismatched file. Every case of the issue
//! through the real binary: outputs over inputs, trials, non-regular files;
//! both-or-neither; concurrent runs; temporaries of dead runs; panics,
//! hangs and full devices; bounds on what is written; exit codes.
//!
//! Each refusal must exit 2 (bad usage or input: the remedy is a change of
//! the command), say why, never panic, and leave the folder byte for byte
//! as it was (`snapshot`).

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use crate::common::*;

fn stderr(o: &std::process::Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Run `milc args` in `dir`; assert exit status `code`, no panic, and
/// (for a refusal) an unchanged folder; return stderr.
pub(crate) fn expect(dir: &Path, args: &[&str], code: i32, what: &str) -> String {
    let before = snapshot(dir);
    let o = milc_cmd()
        .current_dir(dir)
        .args(args)
        .timeout(Duration::from_secs(60))
        .output()
        .unwrap();
    let e = stderr(&o);
    assert_eq!(
        o.status.code(),
        Some(code),
        "{what}: `milc {}`: {e}",
        args.join(" ")
    );
    assert!(!e.contains("panicked"), "{what}: panic: {e}");
    if code != 0 {
        assert_eq!(snapshot(dir), before, "{what}: the folder changed: {e}");
    }
    e
}

/// A short identification record (the first 500 samples of the shipped
/// bench record: enough for the reader, which wants 64).
pub(crate) fn small_record(dir: &Path) {
    let text = std::fs::read_to_string(data_dir().join("twomass_multisine_a.csv")).unwrap();
    let head: Vec<&str> = text.lines().take(501).collect();
    std::fs::write(dir.join("rec.csv"), head.join("\n") + "\n").unwrap();
}

#[test]
fn identify_never_plots_over_a_trial_an_existing_file_or_its_input() {
    let dir = fixture("");
    let d = dir.path();
    small_record(d);
    std::fs::copy(d.join("ff_00.csv"), d.join("ff_01.csv")).unwrap();
    for plot in ["trial_00.csv", "ff_01.csv", "rec.csv", "./rec.csv"] {
        let e = expect(d, &["identify", "rec.csv", "--plot", plot], 2, plot);
        assert!(e.contains(plot.trim_start_matches("./")), "{plot}: {e}");
    }
    // Its own input stays refused with --force, and so does a trial.
    expect(
        d,
        &["identify", "rec.csv", "--out", "rec.csv", "--force"],
        2,
        "--out input",
    );
    expect(
        d,
        &["identify", "rec.csv", "--plot", "trial_00.csv", "--force"],
        2,
        "trial",
    );
    // Both or neither: a bad --out refuses before the plot is written.
    expect(
        d,
        &[
            "identify",
            "rec.csv",
            "--plot",
            "p.svg",
            "--out",
            "nodir/x.toml",
        ],
        2,
        "nodir",
    );
}

#[test]
fn no_command_writes_over_its_own_input_even_with_force() {
    let dir = fixture("");
    let d = dir.path();
    // The config under another spelling, and the reference without --force.
    let e = expect(
        d,
        &[
            "build-model",
            "--config",
            "./axis.toml",
            "--out",
            "axis.toml",
        ],
        2,
        "bm cfg",
    );
    assert!(e.contains("input"), "{e}");
    let e = expect(
        d,
        &["build-model", "--config", "axis.toml", "--out", "ref.csv"],
        2,
        "bm ref",
    );
    assert!(e.contains("--overwrite"), "{e}");
    for args in [
        &[
            "simulate",
            "--config",
            "axis.toml",
            "--ff",
            "ff_00.csv",
            "--out",
            "ff_00.csv",
            "--force",
        ][..],
        &[
            "trajectory",
            "--config",
            "axis.toml",
            "--out",
            "axis.toml",
            "--force",
        ][..],
        &[
            "init",
            "--config",
            "axis.toml",
            "--reference",
            "ff_00.csv",
            "--out",
            ".",
            "--force",
        ][..],
    ] {
        let e = expect(d, args, 2, args[0]);
        assert!(e.contains("input"), "{}: {e}", args[0]);
    }
    // A hard link of the config is the config (same inode), whatever its name.
    std::fs::hard_link(d.join("axis.toml"), d.join("link.toml")).unwrap();
    let e = expect(
        d,
        &[
            "trajectory",
            "--config",
            "axis.toml",
            "--out",
            "link.toml",
            "--force",
        ],
        2,
        "hard link",
    );
    assert!(e.contains("input"), "{e}");
    std::fs::remove_file(d.join("link.toml")).unwrap();
}

#[cfg(unix)]
#[test]
fn force_replaces_only_regular_files() {
    let dir = fixture("");
    let d = dir.path();
    let fifo = d.join("pipe.csv");
    let ok = Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .map(|s| s.success());
    if !matches!(ok, Ok(true)) {
        return; // no mkfifo on this machine: nothing to test
    }
    // A FIFO is not a regular file: refused with --force, left as it is.
    let o = milc_cmd()
        .current_dir(d)
        .args([
            "trajectory",
            "--config",
            "axis.toml",
            "--out",
            "pipe.csv",
            "--force",
        ])
        .timeout(Duration::from_secs(30))
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("FIFO"), "{}", stderr(&o));
    use std::os::unix::fs::FileTypeExt;
    assert!(std::fs::symlink_metadata(&fifo)
        .unwrap()
        .file_type()
        .is_fifo());
    let o = milc_cmd()
        .current_dir(d)
        .args([
            "trajectory",
            "--config",
            "axis.toml",
            "--out",
            "/dev/null",
            "--force",
        ])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
}

#[test]
fn no_panic_on_a_huge_sample_count_and_no_hang_on_a_sixth_order_plant() {
    let dir = fixture("");
    let d = dir.path();
    let e = expect(
        d,
        &[
            "build-model",
            "--config",
            "axis.toml",
            "--samples",
            "18446744073709551615",
        ],
        2,
        "samples",
    );
    assert!(e.contains("--samples"), "{e}");
    // z^6 - 0.5: six poles evenly spaced on a circle, the spectrum on which
    // unshifted-symmetric Francis QR stalls; milc hung here before.
    let text = std::fs::read_to_string(d.join("axis.toml")).unwrap();
    let (head, rest) = text.split_once("[plant]").unwrap();
    let tail = &rest[rest.find("[learning]").unwrap()..];
    let cfg = format!(
        "{head}[plant]\nkind = \"transfer_functions\"\npx = {{ num = [0,0,0,0,0,0,1e-3], den = [1,0,0,0,0,0,-0.5] }}\npz = {{ num = [1.0], den = [1.0] }}\n\n{tail}"
    );
    std::fs::write(d.join("tf6.toml"), cfg).unwrap();
    let o = milc_cmd()
        .current_dir(d)
        .args(["build-model", "--config", "tf6.toml", "--format", "json"])
        .timeout(Duration::from_secs(30))
        .output()
        .unwrap();
    assert!(!stderr(&o).contains("panicked"), "{}", stderr(&o));
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    // The poles of P_x are the sixth roots of 0.5: |p| = 0.5^(1/6) each
    // (rounding of a companion matrix: ~1e-10 is plenty).
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let px = v["poles"]["P_x"].as_array().unwrap();
    assert_eq!(px.len(), 6);
    for p in px {
        let (re, im) = (p[0].as_f64().unwrap(), p[1].as_f64().unwrap());
        assert!(
            ((re * re + im * im).sqrt() - 0.5f64.powf(1.0 / 6.0)).abs() < 1e-10,
            "{p}"
        );
    }
}

#[test]
fn trajectory_refuses_options_that_give_no_or_absurdly_many_samples() {
    let dir = fixture("");
    let d = dir.path();
    for (opt, v) in [
        ("--tail", "1e300"),
        ("--dwell", "1e300"),
        ("--lead-in", "1e300"),
        ("--v-max", "1e-300"),
        ("--a-max", "1e-300"),
        ("--jerk", "1e-300"),
        ("--steps", "18446744073709551615"),
    ] {
        let e = expect(
            d,
            &[
                "trajectory",
                "--config",
                "axis.toml",
                "--out",
                "r.csv",
                opt,
                v,
            ],
            2,
            opt,
        );
        assert!(e.contains("samples") || e.contains("reach"), "{opt}: {e}");
    }
    // A step no encoder resolves is refused by name.
    let e = expect(
        d,
        &[
            "trajectory",
            "--config",
            "axis.toml",
            "--out",
            "r.csv",
            "--step-mm",
            "1e-300",
        ],
        2,
        "--step-mm",
    );
    assert!(
        e.contains("--step-mm 1e-300") && e.contains("nanometre"),
        "{e}"
    );
    // A step whose positions milc's readers would reject is not written.
    expect(
        d,
        &[
            "trajectory",
            "--config",
            "axis.toml",
            "--out",
            "r.csv",
            "--step-mm",
            "9.99e8",
        ],
        2,
        "reach",
    );
}

#[test]
fn the_iteration_index_cannot_wrap() {
    let dir = fixture("");
    let d = dir.path();
    std::fs::rename(d.join("trial_00.csv"), d.join("trial_4294967295.csv")).unwrap();
    std::fs::rename(d.join("ff_00.csv"), d.join("ff_4294967295.csv")).unwrap();
    let e = expect(
        d,
        &["learn", "trial_4294967295.csv", "--config", "axis.toml"],
        2,
        "wrap",
    );
    assert!(e.contains("last index"), "{e}");
}

#[test]
fn no_command_writes_a_value_its_readers_reject() {
    let dir = fixture("");
    let d = dir.path();
    // A reference within the readers' bound (9.99e8 mm) with jumps: its
    // inverse r_0 = P_z^-1 r_d overshoots the bound (P_z is a low-pass, so
    // its inverse amplifies the jump's edges), and init refuses instead of
    // writing an ff_00.csv that its readers would call corrupt.
    let mut big = String::from("t,r_d\n");
    for k in 0..400 {
        let r = if (100..300).contains(&k) { 9.99e8 } else { 0.0 };
        big += &format!("{},{r}\n", k as f64 / 4000.0);
    }
    std::fs::write(d.join("big.csv"), big).unwrap();
    let e = expect(
        d,
        &[
            "init",
            "--config",
            "axis.toml",
            "--reference",
            "big.csv",
            "--out",
            "run",
        ],
        2,
        "init big",
    );
    // (main's init now refuses such a reference earlier, by its edges; either refusal writes nothing)
    assert!(
        e.contains("not written") || e.contains("would depart"),
        "{e}"
    );
    assert!(
        !d.join("run").exists(),
        "the folder init made is taken back"
    );
}

#[test]
fn report_refuses_two_spellings_and_repeats_of_different_feedforwards() {
    let dir = fixture("");
    let d = dir.path();
    std::fs::copy(d.join("trial_00.csv"), d.join("trial_000.csv")).unwrap();
    let e = expect(d, &["report", "."], 2, "two spellings");
    assert!(e.contains("two spellings"), "{e}");
    std::fs::remove_file(d.join("trial_000.csv")).unwrap();
    // trial_01a played ff_00, trial_01b a feedforward with another u.
    let text = std::fs::read_to_string(d.join("trial_00.csv")).unwrap();
    std::fs::write(d.join("trial_01a.csv"), &text).unwrap();
    let hdr: Vec<&str> = text.lines().next().unwrap().split(',').collect();
    let ucol = hdr.iter().position(|h| *h == "u").unwrap();
    let other: Vec<String> = text
        .lines()
        .enumerate()
        .map(|(i, l)| {
            let mut c: Vec<String> = l.split(',').map(String::from).collect();
            if i > 0 {
                c[ucol] = format!("{}", c[ucol].parse::<f64>().unwrap() + 0.5);
            }
            c.join(",")
        })
        .collect();
    std::fs::write(d.join("trial_01b.csv"), other.join("\n") + "\n").unwrap();
    let e = expect(d, &["report", "."], 2, "different ff");
    assert!(
        e.contains("trial_01b.csv:") && e.contains("same feedforward"),
        "{e}"
    );
}

#[test]
fn bad_paths_and_bytes_exit_2_naming_the_place() {
    let dir = fixture("");
    let d = dir.path();
    // A non-UTF-8 byte in the config: line 3, column 5.
    std::fs::write(d.join("bad.toml"), b"# a\n# b\n# c\xff\n").unwrap();
    let e = expect(d, &["build-model", "--config", "bad.toml"], 2, "utf8");
    assert!(e.contains("bad.toml:3:4:"), "{e}");
    // ... in a model file and in the sidecar the guard reads.
    expect(
        d,
        &["learn", "trial_00.csv", "--model", "bad.toml"],
        2,
        "utf8 model",
    );
    std::fs::write(d.join("ff_00.json"), b"{\"a\": \"\xfe\"}\n").unwrap();
    let e = expect(
        d,
        &["learn", "trial_00.csv", "--config", "axis.toml"],
        2,
        "utf8 sidecar",
    );
    assert!(e.contains("ff_00.json:1:"), "{e}");
    std::fs::remove_file(d.join("ff_00.json")).unwrap();
    // Folders where files are expected.
    std::fs::create_dir(d.join("trial_05.csv")).unwrap();
    std::fs::create_dir(d.join("c.toml")).unwrap();
    expect(
        d,
        &["learn", "trial_05.csv", "--config", "axis.toml"],
        2,
        "trial dir",
    );
    expect(d, &["build-model", "--config", "c.toml"], 2, "config dir");
    expect(
        d,
        &[
            "init",
            "--config",
            "axis.toml",
            "--reference",
            "c.toml",
            "--out",
            "o",
        ],
        2,
        "ref dir",
    );
    expect(d, &["identify", "c.toml"], 2, "record dir");
    let e = expect(
        d,
        &[
            "learn",
            "trial_00.csv",
            "--config",
            "axis.toml",
            "--out",
            "newdir/",
        ],
        2,
        "out/",
    );
    assert!(e.contains("newdir"), "{e}");
    std::fs::remove_dir(d.join("trial_05.csv")).unwrap();
    let e = expect(d, &["report", "trial_00.csv"], 2, "report file");
    assert!(e.contains("folder"), "{e}");
    let e = expect(
        d,
        &["report", ".", "--plot", "trial_00.csv"],
        2,
        "plot over trial",
    );
    assert!(e.contains("trial_00.csv"), "{e}");
}

#[test]
fn report_figures_are_all_four_or_none() {
    let dir = fixture("");
    let d = dir.path();
    std::fs::create_dir(d.join("figs")).unwrap();
    std::fs::write(d.join("figs/fig10_e_z.svg"), b"mine\n").unwrap();
    // One of the four exists: nothing is written without --force.
    expect(d, &["report", ".", "--plot", "figs"], 2, "one exists");
    expect(d, &["report", ".", "--plot", "figs", "--force"], 0, "force");
    for f in [
        "fig08_reference.svg",
        "fig09_rms.svg",
        "fig10_e_z.svg",
        "fig11_u_c.svg",
    ] {
        let s = std::fs::read_to_string(d.join("figs").join(f)).unwrap();
        assert!(s.contains("</svg>"), "{f}");
    }
    // A new folder that cannot get its figures is not left behind.
    expect(d, &["report", "nosuch", "--plot", "newfigs"], 2, "no run");
    assert!(!d.join("newfigs").exists());
}

/// `milc args >/dev/full`: exit 1, said, and nothing written (so that the
/// retry is not refused for files that exist).
#[cfg(target_os = "linux")]
#[test]
fn a_full_stdout_fails_cleanly_and_writes_nothing() {
    let dir = fixture("");
    let d = dir.path();
    for args in [
        &["learn", "trial_00.csv", "--config", "axis.toml"][..],
        &["build-model", "--config", "axis.toml", "--out", "m.json"][..],
    ] {
        let before = snapshot(d);
        let full = std::fs::OpenOptions::new()
            .write(true)
            .open("/dev/full")
            .unwrap();
        let o = Command::new(assert_cmd::cargo::cargo_bin("milc"))
            .current_dir(d)
            .args(args)
            .stdout(full)
            .output()
            .unwrap();
        let e = stderr(&o);
        assert_eq!(o.status.code(), Some(1), "{}: {e}", args[0]);
        assert!(
            !e.contains("panicked") && e.contains("nothing was written"),
            "{e}"
        );
        assert_eq!(snapshot(d), before, "{}", args[0]);
        // The retry with a working stdout succeeds.
        expect(d, args, 0, "retry");
    }
    // A refusal with a full stderr is still a refusal (2), not a crash.
    let full = std::fs::OpenOptions::new()
        .write(true)
        .open("/dev/full")
        .unwrap();
    let o = Command::new(assert_cmd::cargo::cargo_bin("milc"))
        .current_dir(d)
        .args(["build-model", "--config", "nosuch.toml"])
        .stderr(full)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
}

/// Two `learn` runs at once on one folder, one MILC and one DILC: in every
/// pair exactly one writes (the other refuses naming the run, or finds the
/// files there), and the ff and its sidecar come from the same run: the ff
/// is byte for byte the one that the sidecar's method gives when learned
/// alone. `scripts/fuzz.sh` runs 20 pairs; here 5.
pub fn concurrent_pairs(pairs: usize) {
    // The two possible results, each computed alone.
    let solo = |method: &str| {
        let dir = fixture("");
        learn_in(
            dir.path(),
            &["trial_00.csv", "--config", "axis.toml", "--method", method],
        )
        .success();
        std::fs::read(dir.path().join("ff_01.csv")).unwrap()
    };
    let (milc_ff, dilc_ff) = (solo("milc"), solo("dilc"));
    assert_ne!(milc_ff, dilc_ff);
    let bin = assert_cmd::cargo::cargo_bin("milc");
    for pair in 0..pairs {
        let dir = fixture("");
        let d = dir.path();
        let spawn = |method: &str| {
            Command::new(&bin)
                .current_dir(d)
                .args([
                    "learn",
                    "trial_00.csv",
                    "--config",
                    "axis.toml",
                    "--method",
                    method,
                ])
                .stdout(Stdio::null())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap()
        };
        let (a, b) = (spawn("milc"), spawn("dilc"));
        let (oa, ob) = (a.wait_with_output().unwrap(), b.wait_with_output().unwrap());
        let codes = [oa.status.code(), ob.status.code()];
        let wins = codes.iter().filter(|c| **c == Some(0)).count();
        assert!(wins <= 1, "pair {pair}: both wrote: {codes:?}");
        for o in [&oa, &ob] {
            assert!(
                matches!(o.status.code(), Some(0) | Some(2)),
                "pair {pair}: {}",
                stderr(o)
            );
        }
        if wins == 1 {
            let ff = std::fs::read(d.join("ff_01.csv")).unwrap();
            let side: serde_json::Value =
                serde_json::from_slice(&std::fs::read(d.join("ff_01.json")).unwrap()).unwrap();
            let expected = match side["method"].as_str().unwrap() {
                "milc" => &milc_ff,
                _ => &dilc_ff,
            };
            assert!(
                &ff == expected,
                "pair {pair}: the ff is not the sidecar's method's"
            );
        } else {
            assert!(!d.join("ff_01.csv").exists() && !d.join("ff_01.json").exists());
        }
        assert_no_temp_files(d);
        assert!(
            !d.join(".milc.lock").exists(),
            "pair {pair}: lock file left"
        );
    }
}

#[test]
fn concurrent_learn_pairs_never_both_win_nor_mix() {
    concurrent_pairs(5);
}

/// A pid that is certainly not running: a child that has exited.
fn dead_pid() -> u32 {
    let mut c = Command::new("true").spawn().unwrap();
    let pid = c.id();
    c.wait().unwrap();
    pid
}

#[test]
fn temporaries_of_a_dead_run_are_removed_by_the_next_and_a_torn_pair_undone() {
    let dir = fixture("");
    let d = dir.path();
    let pid = dead_pid();
    // A temporary of a killed run, and a journal of one killed between its
    // two renames: ff_01.csv is in place (its inode is the journal's), the
    // sidecar is not.
    std::fs::write(d.join(format!(".milc-{pid}-abc.tmp")), b"partial").unwrap();
    std::fs::write(d.join("ff_01.csv"), b"torn\n").unwrap();
    use std::os::unix::fs::MetadataExt;
    let m = std::fs::metadata(d.join("ff_01.csv")).unwrap();
    let abs = |n: &str| d.canonicalize().unwrap().join(n);
    let journal = serde_json::json!([
        {"target": abs("ff_01.csv"), "temp": abs(&format!(".milc-{pid}-x.tmp")), "backup": null, "dev": m.dev(), "ino": m.ino()},
        {"target": abs("ff_01.json"), "temp": abs(&format!(".milc-{pid}-y.tmp")), "backup": null, "dev": 0, "ino": 0},
    ]);
    std::fs::write(
        d.join(format!(".milc-{pid}-j.journal")),
        journal.to_string(),
    )
    .unwrap();
    // A live process's temporary (ours) is not touched.
    let live = d.join(format!(".milc-{}-live.tmp", std::process::id()));
    std::fs::write(&live, b"busy").unwrap();
    let o = milc_cmd()
        .current_dir(d)
        .args(["learn", "trial_00.csv", "--config", "axis.toml"])
        .output()
        .unwrap();
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(0), "{e}");
    assert!(
        e.contains("removed 1 temporary") && e.contains("undone"),
        "{e}"
    );
    // The torn ff_01.csv was taken back, then learned afresh: a pair.
    let ff = std::fs::read_to_string(d.join("ff_01.csv")).unwrap();
    assert!(ff.starts_with("t,r_d,r,u"), "{ff}");
    assert!(d.join("ff_01.json").is_file());
    assert!(live.exists());
    std::fs::remove_file(&live).unwrap();
    assert_no_temp_files(d);
}

/// SIGKILL at random points of `learn`: never a partial or mismatched
/// pair, and no temporary left after the next run. `scripts/fuzz.sh` runs
/// 20 kills on a 1e6-sample trial; here 5 on a 20 000-sample one.
pub fn kills(kills: usize, samples: usize) {
    let base = fixture("");
    let d = base.path();
    let cfg = milc::config::AxisConfig::load(&d.join("axis.toml")).unwrap();
    let reference = short_reference(&cfg, samples);
    let b = cfg.blocks().unwrap();
    let ff = milc::law::inverse::initial_feedforward(cfg.learning.method, &b, &reference).unwrap();
    std::fs::write(d.join("ff_00.csv"), ff.to_csv()).unwrap();
    std::fs::write(d.join("trial_00.csv"), play_linear(&cfg, &ff).to_csv()).unwrap();
    // How long one undisturbed run takes: the kills fall within it.
    let t0 = std::time::Instant::now();
    learn_in(d, &["trial_00.csv", "--config", "axis.toml"]).success();
    let full = t0.elapsed();
    let good = std::fs::read(d.join("ff_01.csv")).unwrap();
    let good_side = std::fs::read(d.join("ff_01.json")).unwrap();
    let bin = assert_cmd::cargo::cargo_bin("milc");
    let mut rng = rng(15);
    for k in 0..kills {
        std::fs::remove_file(d.join("ff_01.csv")).unwrap();
        std::fs::remove_file(d.join("ff_01.json")).unwrap();
        let mut c = Command::new(&bin)
            .current_dir(d)
            .args(["learn", "trial_00.csv", "--config", "axis.toml"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let at = full.mul_f64(rand::Rng::random_range(&mut rng, 0.05..1.1));
        std::thread::sleep(at);
        let _ = c.kill();
        let _ = c.wait();
        // Right after the kill: the ff alone only in the microseconds
        // between the two renames (then the journal is there to undo it).
        let (f, s) = (d.join("ff_01.csv").exists(), d.join("ff_01.json").exists());
        if f && s {
            assert_eq!(
                std::fs::read(d.join("ff_01.csv")).unwrap(),
                good,
                "kill {k}"
            );
            assert_eq!(
                std::fs::read(d.join("ff_01.json")).unwrap(),
                good_side,
                "kill {k}"
            );
        }
        // The next run recovers, completes the pair, leaves no temporary.
        let o = Command::new(&bin)
            .current_dir(d)
            .args(["learn", "trial_00.csv", "--config", "axis.toml", "--force"])
            .output()
            .unwrap();
        assert_eq!(o.status.code(), Some(0), "kill {k}: {}", stderr(&o));
        assert_eq!(
            std::fs::read(d.join("ff_01.csv")).unwrap(),
            good,
            "kill {k}"
        );
        assert_eq!(
            std::fs::read(d.join("ff_01.json")).unwrap(),
            good_side,
            "kill {k}"
        );
        assert_no_temp_files(d);
        assert!(!d.join(".milc.lock").exists());
    }
}

#[test]
fn sigkill_during_learn_never_leaves_a_torn_pair_or_temporaries() {
    kills(5, 20_000);
}

/// The long versions, for `scripts/fuzz.sh` (MILC_LONG=1).
#[test]
fn long_concurrency_and_kills() {
    if std::env::var("MILC_LONG").is_err() {
        return;
    }
    concurrent_pairs(20);
    kills(20, 1_000_000);
}
