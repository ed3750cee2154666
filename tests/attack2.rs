//! Issue 23: the second attack list, through the real binary. Each test
//! reproduces one numbered item of the issue and asserts the fixed
//! behaviour: the folder byte for byte as it was (`expect`'s snapshot),
//! exit status 2 for bad usage or input (1 for a machine failure such as a
//! full stdout), and a message that names the file or argument.

use std::path::Path;
use std::process::Stdio;

use crate::common::*;
use crate::safe_writes::expect;

/// A dead run's journal: it was killed after renaming `ff_NN.csv` into
/// place and before renaming `ff_NN.json` (the torn pair of item 6). Pid
/// 999999999 is above Linux's largest (2^22), so the run is surely gone.
fn torn_journal(d: &Path, nn: &str) {
    use std::os::unix::fs::MetadataExt;
    let abs = d.canonicalize().unwrap();
    let m = std::fs::metadata(abs.join(format!("ff_{nn}.csv"))).unwrap();
    let j = serde_json::json!([
        {"target": abs.join(format!("ff_{nn}.csv")), "temp": abs.join(".milc-999999999-a.tmp"),
         "backup": null, "dev": m.dev(), "ino": m.ino()},
        {"target": abs.join(format!("ff_{nn}.json")), "temp": abs.join(".milc-999999999-b.tmp"),
         "backup": null, "dev": 0, "ino": 0}
    ]);
    std::fs::write(d.join(".milc-999999999-x.journal"), j.to_string()).unwrap();
}

/// `frf.csv` measured on the simulated axis of `axis.toml` (4 periods of
/// 0.1 s: enough lines for certify, a fraction of a second).
pub(crate) fn measured_frf(d: &Path) {
    milc_cmd()
        .current_dir(d)
        .args(["simulate", "-c", "axis.toml", "--excite", "multisine"])
        .args(["--period-s", "0.1", "--periods", "4", "--out", "rec.csv"])
        .assert()
        .success();
    milc_cmd()
        .current_dir(d)
        .args(["identify", "rec.csv", "-c", "axis.toml", "--frf", "frf.csv"])
        .assert()
        .success();
}

fn full_stdout() -> Stdio {
    Stdio::from(
        std::fs::OpenOptions::new()
            .write(true)
            .open("/dev/full")
            .unwrap(),
    )
}

/// Item 1: the played pair's sidecar is an input of learn: `--out
/// ff_01.bak` (sidecar ff_01.json), `ff_01.JSON` and `ff_01` are refused
/// with --overwrite, naming the sidecar.
#[test]
fn learn_never_replaces_the_played_sidecar() {
    let dir = run_with_pair();
    let d = dir.path();
    for out in ["ff_01.bak", "ff_01.JSON", "ff_01", "./ff_00.csv"] {
        let args = ["learn", "trial_01.csv", "-c", "axis.toml", "--out", out];
        let e = expect(d, &[&args[..], &["--overwrite"]].concat(), 2, out);
        assert!(e.contains("is an input of this command"), "{out}: {e}");
    }
}

/// Item 2: export never writes over the feedforward it reads: the same
/// name, a `./x/../x` spelling, a hard link; with --overwrite.
#[test]
fn export_never_replaces_its_input() {
    let dir = fixture("");
    let d = dir.path();
    std::fs::create_dir(d.join("T")).unwrap();
    std::fs::copy(d.join("ff_00.csv"), d.join("T/ff_00.csv")).unwrap();
    std::fs::hard_link(d.join("T/ff_00.csv"), d.join("T/link.csv")).unwrap();
    for out in ["T/ff_00.csv", "./T/../T/ff_00.csv", "T/link.csv"] {
        let args = ["export", "T/ff_00.csv", "--to", "halstreamer", "--out", out];
        let e = expect(d, &[&args[..], &["--overwrite"]].concat(), 2, out);
        assert!(e.contains("is an input of this command"), "{out}: {e}");
    }
    // Without --overwrite an existing file is refused too, and named.
    let e = expect(
        d,
        &[
            "export",
            "ff_00.csv",
            "--to",
            "halstreamer",
            "--out",
            "ref.csv",
        ],
        2,
        "existing",
    );
    assert!(e.contains("ref.csv") && e.contains("--overwrite"), "{e}");
}

/// Item 3: certify --plot is checked before the computation: never over
/// its config or FRF, an existing file only with --overwrite, SVG only.
#[test]
fn certify_plot_is_a_checked_output() {
    let dir = fixture("");
    let d = dir.path();
    measured_frf(d);
    std::fs::copy(d.join("frf.csv"), d.join("frf.svg")).unwrap();
    std::fs::write(d.join("old.svg"), "<svg/>").unwrap();
    let base = ["certify", "-c", "axis.toml", "--frf"];
    for (frf, plot, code, says) in [
        ("frf.svg", "frf.svg", 2, "is an input"),
        ("frf.csv", "axis.toml", 2, "SVG"),
        ("frf.csv", "old.svg", 2, "--overwrite"),
        ("frf.csv", "trial_00.svg", 2, "trial_"),
    ] {
        let args = [&base[..], &[frf, "--plot", plot, "--overwrite"][..]].concat();
        let args = if says == "--overwrite" {
            &args[..args.len() - 1]
        } else {
            &args[..]
        };
        let e = expect(d, args, code, plot);
        assert!(e.contains(plot) && e.contains(says), "{plot}: {e}");
    }
    // With --overwrite an existing figure is replaced by an SVG.
    expect(
        d,
        &[&base[..], &["frf.csv", "--plot", "old.svg", "--overwrite"]].concat(),
        0,
        "ok",
    );
    let svg = std::fs::read_to_string(d.join("old.svg")).unwrap();
    assert!(svg.len() > 100 && svg.contains("<svg"), "{svg}");
}

/// Item 4: the folder lock is never opened through a link: a symbolic
/// link (to a trial, or dangling to a trial name that does not exist yet)
/// and a hard link are refused, and the trial keeps its bytes.
#[test]
fn the_lock_file_is_never_a_link() {
    let dir = fixture("");
    let d = dir.path();
    let lock = d.join(".milc.lock");
    let learn = ["learn", "trial_00.csv", "-c", "axis.toml"];
    std::os::unix::fs::symlink("trial_00.csv", &lock).unwrap();
    let e = expect(d, &learn, 2, "symlink");
    assert!(
        e.contains(".milc.lock") && e.contains("symbolic link") && e.contains("remove"),
        "{e}"
    );
    std::fs::remove_file(&lock).unwrap();
    std::fs::hard_link(d.join("trial_00.csv"), &lock).unwrap();
    let e = expect(d, &learn, 2, "hard link");
    assert!(e.contains("hard link"), "{e}");
    std::fs::remove_file(&lock).unwrap();
    // A dangling link: opening it to create would create trial_07.csv.
    std::os::unix::fs::symlink("trial_07.csv", &lock).unwrap();
    let o = milc_cmd().current_dir(d).args(learn).output().unwrap();
    assert_eq!(
        o.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(!d.join("trial_07.csv").exists() && !d.join("ff_01.csv").exists());
}

/// Item 5: learn takes the folder lock before it reads an input. With the
/// lock held by another process and a trial that is not even a table,
/// learn names the lock (it read nothing); init --overwrite into a locked
/// folder refuses too, so the two cannot interleave.
#[test]
fn learn_locks_before_reading() {
    let dir = fixture("");
    let d = dir.path();
    std::fs::write(d.join("trial_01.csv"), "not a table\n").unwrap();
    let holder = std::fs::File::create(d.join(".milc.lock")).unwrap();
    holder.try_lock().unwrap();
    let e = expect(
        d,
        &["learn", "trial_01.csv", "-c", "axis.toml"],
        2,
        "locked",
    );
    assert!(
        e.contains("another milc run") && !e.contains("trial_01.csv:1"),
        "{e}"
    );
    let e = expect(
        d,
        &[&init_args(".")[..], &["--overwrite"]].concat(),
        2,
        "init",
    );
    assert!(e.contains("another milc run"), "{e}");
}

/// Item 6: a torn pair (a run killed between learn's two renames) is
/// repaired before it is read: simulate does not play the torn ff_01.csv
/// (it is gone once the commit is undone) and records no trial_01.csv;
/// export from another folder repairs it too and writes nothing.
#[test]
fn a_torn_pair_is_never_read() {
    let dir = fixture("");
    let d = dir.path();
    learn_in(d, &["trial_00.csv", "--config", "axis.toml"]).success();
    let ff = std::fs::read(d.join("ff_01.csv")).unwrap();
    torn_journal(d, "01");
    let o = milc_cmd()
        .current_dir(d)
        .args(play_args("ff_01.csv", "trial_01.csv"))
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{e}");
    assert!(
        e.contains("partial write was undone") && e.contains("ff_01.csv"),
        "{e}"
    );
    assert!(!d.join("trial_01.csv").exists() && !d.join("ff_01.csv").exists());
    // Export, from the parent folder into another one.
    std::fs::write(d.join("ff_01.csv"), &ff).unwrap();
    torn_journal(d, "01");
    let out = tempfile::tempdir().unwrap();
    let o = milc_cmd()
        .arg("export")
        .arg(d.join("ff_01.csv"))
        .args(["--to", "halstreamer", "--out"])
        .arg(out.path().join("ff.hal"))
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{e}");
    assert!(e.contains("partial write was undone"), "{e}");
    assert!(snapshot(out.path()).is_empty());
}

/// Item 7: with stdout on a full device, export, certify --plot, learn and
/// init write nothing and exit 1; learn's summary (printed before the
/// commit) does not say "wrote".
#[test]
fn a_full_stdout_writes_nothing() {
    let dir = fixture("");
    let d = dir.path();
    measured_frf(d);
    let cases: [&[&str]; 4] = [
        &[
            "export",
            "ff_00.csv",
            "--to",
            "halstreamer",
            "--out",
            "ff.hal",
        ],
        &[
            "certify",
            "-c",
            "axis.toml",
            "--frf",
            "frf.csv",
            "--plot",
            "c.svg",
        ],
        &["learn", "trial_00.csv", "-c", "axis.toml"],
        &init_args("run"),
    ];
    for args in cases {
        let before = snapshot(d);
        let o = std::process::Command::new(assert_cmd::cargo::cargo_bin("milc"))
            .current_dir(d)
            .args(args)
            .stdout(full_stdout())
            .output()
            .unwrap();
        let e = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{args:?}: {e}");
        assert!(
            e.contains("<stdout>") && !e.contains("milc: wrote"),
            "{args:?}: {e}"
        );
        assert_eq!(snapshot(d), before, "{args:?}");
    }
    let o = milc_cmd()
        .current_dir(d)
        .args(["learn", "trial_00.csv", "-c", "axis.toml"])
        .output()
        .unwrap();
    let first = String::from_utf8_lossy(&o.stdout)
        .lines()
        .next()
        .unwrap_or("")
        .to_string();
    assert!(
        first.contains("ff_01.csv") && !first.contains("wrote"),
        "{first}"
    );
}

/// Item 16 (first part): --help and --version that cannot be printed are
/// a failure (1), not a success.
#[test]
fn help_to_a_full_device_fails() {
    for arg in ["--help", "--version"] {
        let o = std::process::Command::new(assert_cmd::cargo::cargo_bin("milc"))
            .arg(arg)
            .stdout(full_stdout())
            .output()
            .unwrap();
        assert_eq!(o.status.code(), Some(1), "{arg}");
        let o = milc_cmd().arg(arg).output().unwrap();
        assert_eq!(o.status.code(), Some(0), "{arg}");
        assert!(!o.stdout.is_empty());
    }
}

/// Item 18: a `trial_*` name in any case is a recorded trial (the same
/// file on a case-insensitive file system): never written, even with
/// --overwrite.
#[test]
fn trial_names_in_any_case_are_recorded_trials() {
    let dir = fixture("");
    let d = dir.path();
    std::fs::copy(d.join("trial_00.csv"), d.join("TRIAL_05.csv")).unwrap();
    for out in ["TRIAL_05.csv", "Trial_06.csv"] {
        let args = [
            "export",
            "ff_00.csv",
            "--to",
            "halstreamer",
            "--out",
            out,
            "--overwrite",
        ];
        let e = expect(d, &args, 2, out);
        assert!(
            e.contains(out) && e.contains("recorded trial"),
            "{out}: {e}"
        );
    }
}

/// Items 8 and 9: an excitation whose record would not fit (a period of
/// 1e300 s, 1e8 periods, 1e6 periods of 100 s) is refused before any
/// allocation, by name; an excitation of a few periods still runs. Each
/// refusal must come at once (the timeout: an attempt to allocate or
/// compute would take far longer or abort with 134/101).
#[test]
fn huge_excitations_are_refused_before_allocation() {
    let dir = fixture("");
    let d = dir.path();
    let base = ["simulate", "-c", "axis.toml", "--out", "id.csv", "--excite"];
    for (kind, period, periods, names) in [
        ("multisine", "1e300", "5", "--period-s"),
        ("prbs", "1e300", "5", "--period-s"),
        ("chirp", "1e300", "5", "--period-s"),
        ("odd-odd", "1e300", "5", "--period-s"),
        ("multisine", "1", "100000000", "--periods"),
        ("prbs", "100", "1000000", "--periods"),
        ("chirp", "100", "1000000", "--periods"),
        ("multisine", "NaN", "5", "--period-s"),
        // Fits in memory (4e6 samples), but 2e5 lines x 4e6 samples of cosines is hours.
        ("multisine", "1000", "1", "--f-min"),
    ] {
        let args = [
            &base[..],
            &[kind, "--period-s", period, "--periods", periods][..],
        ]
        .concat();
        let e = expect(d, &args, 2, &format!("{kind} {period} {periods}"));
        assert!(e.contains(names), "{kind} {period} {periods}: {e}");
    }
    // A record from a trial's feedforward with a huge period: refused too.
    let e = expect(
        d,
        &[
            &play_args("ff_00.csv", "trial_00x.csv")[..],
            &["--excite", "prbs", "--period-s", "1e300"],
        ]
        .concat(),
        2,
        "with --ff",
    );
    assert!(e.contains("--period-s"), "{e}");
}

/// Item 10: a [plant] with an unstable P_z (a fitted pole at -8, as
/// `identify --orders 5/6,5/6` once wrote) is refused by name, at once, by
/// build-model and init (build-model once hung in an SVD of overflowed
/// numbers; init said "RMS = NaN"). The same P_z with its pole at +0.5 is
/// built: the refusal is the pole's, not the form's.
#[test]
fn an_unstable_pz_is_refused_by_name() {
    let dir = fixture("");
    let d = dir.path();
    let text = std::fs::read_to_string(d.join("axis.toml")).unwrap();
    let (head, rest) = text.split_once("[plant]").unwrap();
    let tail = &rest[rest.find("[learning]").unwrap()..];
    for (name, den, code) in [
        ("bad.toml", "[1.0, 8.0]", 2),
        ("good.toml", "[1.0, -0.5]", 0),
    ] {
        let cfg = format!(
            "{head}[plant]\nkind = \"transfer_functions\"\npx = {{ num = [0,0,0,0,0,0,1e-3], den = [1,0,0,0,0,0,-0.5] }}\npz = {{ num = [0.1, 0.1], den = {den} }}\n\n{tail}"
        );
        std::fs::write(d.join(name), cfg).unwrap();
        let e = expect(d, &["build-model", "-c", name], code, name);
        if code == 2 {
            assert!(
                e.contains("P_z") && e.contains("unstable") && e.contains("8.0000"),
                "{e}"
            );
            let e = expect(
                d,
                &["init", "-c", name, "--reference", "ref.csv", "--out", "run"],
                2,
                "init",
            );
            assert!(
                e.contains("P_z") && e.contains("unstable") && !e.contains("NaN"),
                "{e}"
            );
        }
    }
}

/// Item 11: an export whose resampled table would not fit in memory is
/// refused with the estimate before resampling (a 400-sample feedforward
/// at 4 kHz is 0.1 s; --rate 1e6 makes only 25 000 samples and runs; the
/// memory bound is shown with a feedforward of 10 000 s).
#[test]
fn exports_are_sized_before_they_are_made() {
    let dir = fixture("");
    let d = dir.path();
    // 10 000 s at 4 kHz... written as 4e7 rows would be slow: the time base
    // alone matters, so the same 400 samples with ts = 25 s.
    let ff = milc::io::Feedforward::read(&d.join("ff_00.csv"), None).unwrap();
    let slow = milc::io::Feedforward { ts: 25.0, ..ff };
    std::fs::write(d.join("slow.csv"), slow.to_csv()).unwrap();
    let e = expect(
        d,
        &[
            "export",
            "slow.csv",
            "--to",
            "halstreamer",
            "--out",
            "x.hal",
            "--rate",
            "1000000",
        ],
        2,
        "huge",
    );
    assert!(e.contains("--rate") && e.contains("GiB"), "{e}");
    expect(
        d,
        &[
            "export",
            "ff_00.csv",
            "--to",
            "halstreamer",
            "--out",
            "x.hal",
            "--rate",
            "1000000",
        ],
        0,
        "small",
    );
    // NaN is no rate.
    let e = expect(
        d,
        &[
            "export",
            "ff_00.csv",
            "--to",
            "halstreamer",
            "--out",
            "y.hal",
            "--rate",
            "NaN",
        ],
        2,
        "NaN",
    );
    assert!(e.contains("--rate"), "{e}");
}

/// Item 12: the memory a dense computation may take is bounded by the
/// process's own limit (RLIMIT_AS), not the machine's: under `ulimit -v`
/// of 1.5 GiB a lifted learn of N = 6 000 (96 N^2 bytes = 3.5 GB, below
/// half of a 8 GB machine's free memory) is refused with
/// exit 2 and the estimate, not aborted (134) or killed (137).
#[cfg(target_os = "linux")]
#[test]
fn dense_work_respects_the_process_limit() {
    let dir = fixture("");
    let d = dir.path();
    let bin = assert_cmd::cargo::cargo_bin("milc");
    // A 6 000-sample trial: the fixture's 400 samples, padded at rest.
    let t = milc::io::Trial::read(&d.join("trial_00.csv"), None).unwrap();
    let pad = |v: &[f64]| {
        let mut v = v.to_vec();
        v.resize(6_000, *v.last().unwrap());
        v
    };
    let big = milc::io::Trial {
        r_d: pad(&t.r_d),
        r: pad(&t.r),
        u: vec![0.0; 6_000],
        y_m: pad(&t.y_m),
        y_t: pad(&t.y_t),
        u_c: None,
        tau: None,
        ..t
    };
    std::fs::write(d.join("trial_05.csv"), big.to_csv()).unwrap();
    let o = std::process::Command::new("sh")
        .current_dir(d)
        .arg("-c")
        .arg(format!(
            "ulimit -v 1572864; exec '{}' learn trial_05.csv -c axis.toml --solver lifted --out big.csv",
            bin.display()
        ))
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{e}");
    assert!(e.contains("GiB") && e.contains("ulimit"), "{e}");
    assert!(!d.join("big.csv").exists());
}

/// Item 13: a count that does not fit a 64-bit integer is refused, never
/// written saturated (r=1e-20 once wrote i64::MAX with a rounding "error"
/// of 4e-13 um).
#[test]
fn counts_beyond_64_bits_are_refused() {
    let dir = fixture("");
    let d = dir.path();
    for counts in ["r=1e-20", "r=1e-300"] {
        let e = expect(
            d,
            &[
                "export",
                "ff_00.csv",
                "--to",
                "table",
                "--columns",
                "k,r,u",
                "--counts",
                counts,
                "--out",
                "c.tab",
            ],
            2,
            counts,
        );
        assert!(
            e.contains("--counts") && e.contains("64-bit"),
            "{counts}: {e}"
        );
    }
    // A sane count still works and rounds to within half a count.
    expect(
        d,
        &[
            "export",
            "ff_00.csv",
            "--to",
            "table",
            "--counts",
            "r=1e-4",
            "--out",
            "c.tab",
        ],
        0,
        "ok",
    );
}

/// Item 14: a delimiter that can occur in a number or is more than one
/// character is refused; item 16: a column scaled twice is refused.
#[test]
fn delimiters_that_cannot_split_rows_are_refused() {
    let dir = fixture("");
    let d = dir.path();
    for delim in ["1", ".", "-", "ab", "e", "+"] {
        let e = expect(
            d,
            &[
                "export",
                "ff_00.csv",
                "--to",
                "table",
                "--delimiter",
                delim,
                "--out",
                "d.tab",
            ],
            2,
            delim,
        );
        assert!(e.contains("--delimiter"), "{delim}: {e}");
    }
    for delim in [";", "tab", "space", "|"] {
        expect(
            d,
            &[
                "export",
                "ff_00.csv",
                "--to",
                "table",
                "--delimiter",
                delim,
                "--out",
                "d.tab",
                "--overwrite",
            ],
            0,
            delim,
        );
    }
    let e = expect(
        d,
        &[
            "export",
            "ff_00.csv",
            "--to",
            "table",
            "--scale",
            "r=1e-3,r=1",
            "--out",
            "s.tab",
        ],
        2,
        "scale twice",
    );
    assert!(e.contains("--scale") && e.contains("twice"), "{e}");
}

/// Item 15: a sidecar whose predicted RMS is negative or absurd (1e308:
/// its square is infinite, the check off) is refused, naming the field.
#[test]
fn absurd_sidecar_figures_are_refused() {
    let dir = run_with_pair();
    let d = dir.path();
    let side = std::fs::read_to_string(d.join("ff_01.json")).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&side).unwrap();
    for bad in [-5.0, 1e308] {
        v["predicted"]["rms_e_z_um"] = serde_json::json!(bad);
        std::fs::write(d.join("ff_01.json"), v.to_string()).unwrap();
        let e = expect(
            d,
            &["learn", "trial_01.csv", "-c", "axis.toml"],
            2,
            "sidecar",
        );
        assert!(
            e.contains("ff_01.json") && e.contains("predicted.rms_e_z_um"),
            "{bad}: {e}"
        );
    }
}

/// Item 16 (identify): a record whose y_t never moves is bad input (2)
/// naming y_t, not a "numerical failure" (1); item 17: --period-s 1e300 is
/// named as given.
#[test]
fn identify_names_a_dead_column_and_its_period() {
    let dir = fixture("");
    let d = dir.path();
    measured_frf(d);
    let text = std::fs::read_to_string(d.join("rec.csv")).unwrap();
    let mut lines = text.lines();
    let header = lines.next().unwrap();
    let col = header.split(',').position(|c| c == "y_t").unwrap();
    let mut out = vec![header.to_string()];
    for l in lines {
        let mut cells: Vec<&str> = l.split(',').collect();
        cells[col] = "0";
        out.push(cells.join(","));
    }
    std::fs::write(d.join("dead.csv"), out.join("\n") + "\n").unwrap();
    let e = expect(
        d,
        &["identify", "dead.csv", "-c", "axis.toml", "--out", "p.toml"],
        2,
        "dead y_t",
    );
    assert!(e.contains("dead.csv") && e.contains("(y_t)"), "{e}");
    let e = expect(
        d,
        &[
            "identify",
            "rec.csv",
            "-c",
            "axis.toml",
            "--period-s",
            "1e300",
        ],
        2,
        "period",
    );
    assert!(
        e.contains("--period-s 1e300") && !e.contains("18446744073709551615"),
        "{e}"
    );
}

/// Item 10 (identify's side): a fitted [plant] whose P_z is unstable is
/// refused before it is written, naming --orders; a stable one passes.
#[test]
fn identify_refuses_to_write_an_unstable_pz() {
    use milc::plant::{PlantConfig, TfConfig};
    let plant = |den: Vec<f64>| PlantConfig::TransferFunctions {
        px: TfConfig {
            num: vec![0.0, 1e-3],
            den: vec![1.0, -0.5],
        },
        pz: TfConfig {
            num: vec![0.1, 0.1],
            den,
        },
    };
    // Pole at -7.996, as the 5/6 fit: |p| well above 1.
    let e = milc::ident::check_fitted_pz(&plant(vec![1.0, 7.996]), 2.5e-4).unwrap_err();
    let msg = e.to_string();
    assert!(msg.contains("--orders") && msg.contains("7.996"), "{msg}");
    assert_eq!(e.exit_code(), 2);
    milc::ident::check_fitted_pz(&plant(vec![1.0, -0.5]), 2.5e-4).unwrap();
}
