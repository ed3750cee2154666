//! `milc report`: figures against hand computation on a small file, each
//! `--format` read back, the Table-1 comparison, the figures written.

use std::path::Path;

use assert_cmd::Command;

/// A trial of four samples at 4 kHz whose errors are easy by hand (mm):
/// e_z = r_d - y_t = [0, 1, 1, -1] um * scale, e_c = r - y_m = [2, 0, 0, 0] um * scale.
fn write_trial(dir: &Path, nn: u32, scale: f64, with_u_c: bool) {
    let t = [0.0, 2.5e-4, 5.0e-4, 7.5e-4];
    let r_d = [0.0, 1.0, 2.0, 3.0];
    let y_t: Vec<f64> = r_d
        .iter()
        .zip([0.0, 1e-3, 1e-3, -1e-3])
        .map(|(r, e)| r - e * scale)
        .collect();
    let r = [0.5, 1.5, 2.5, 3.5];
    let y_m: Vec<f64> = r
        .iter()
        .zip([2e-3, 0.0, 0.0, 0.0])
        .map(|(r, e)| r - e * scale)
        .collect();
    let mut s = String::from(if with_u_c {
        "t,r_d,r,u,y_m,y_t,u_c\n"
    } else {
        "t,r_d,r,u,y_m,y_t\n"
    });
    for k in 0..4 {
        s.push_str(&format!(
            "{},{},{},0.0,{},{}",
            t[k], r_d[k], r[k], y_m[k], y_t[k]
        ));
        if with_u_c {
            // u_c = [3, -4, 0, 0] mm/s: RMS = sqrt(25/4) = 2.5
            s.push_str(&format!(",{}", [3.0, -4.0, 0.0, 0.0][k] * scale));
        }
        s.push('\n');
    }
    std::fs::write(dir.join(format!("trial_{nn:02}.csv")), s).unwrap();
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-9 * b.abs().max(1.0)
}

#[test]
fn figures_match_hand_computation() {
    let d = tempfile::tempdir().unwrap();
    write_trial(d.path(), 0, 1.0, true);
    write_trial(d.path(), 1, 0.5, true);
    // Not a trial of this run: another name.
    std::fs::write(d.path().join("ff_01.csv"), "garbage").unwrap();
    // Iteration 2 recorded twice (errors x0.25 and x0.75): averaged as
    // `learn` averages repeats, so its figures are those of scale 0.5.
    write_trial(d.path(), 2, 0.25, true);
    std::fs::rename(
        d.path().join("trial_02.csv"),
        d.path().join("trial_02a.csv"),
    )
    .unwrap();
    write_trial(d.path(), 2, 0.75, true);
    std::fs::rename(
        d.path().join("trial_02.csv"),
        d.path().join("trial_02b.csv"),
    )
    .unwrap();
    let run = milc::report::run_report(d.path(), &milc::report::Reading::default()).unwrap();
    assert_eq!(run.iterations.len(), 3);
    let i2 = &run.iterations[2];
    assert_eq!(i2.repeats.len(), 2, "{:?}", i2.repeats);
    assert!(
        close(i2.rms_e_z_um, 0.5 * (0.75f64).sqrt()),
        "{}",
        i2.rms_e_z_um
    );
    assert!(close(i2.max_e_c_um, 1.0), "{}", i2.max_e_c_um);
    let (i0, i1) = (&run.iterations[0], &run.iterations[1]);
    assert_eq!((i0.iteration, i1.iteration), (0, 1));
    // e_z = [0, 1, 1, -1] um: RMS = sqrt(3/4), MAX = 1; e_c = [2, 0, 0, 0]: RMS = 1, MAX = 2.
    assert!(close(i0.rms_e_z_um, (0.75f64).sqrt()), "{}", i0.rms_e_z_um);
    assert!(close(i0.max_e_z_um, 1.0), "{}", i0.max_e_z_um);
    assert!(close(i0.rms_e_c_um, 1.0), "{}", i0.rms_e_c_um);
    assert!(close(i0.max_e_c_um, 2.0), "{}", i0.max_e_c_um);
    assert!(close(i0.rms_u_c.unwrap(), 2.5));
    assert!(close(i1.rms_e_z_um, 0.5 * (0.75f64).sqrt()));
    assert!(close(i1.max_e_c_um, 1.0));
    assert!(close(i1.rms_u_c.unwrap(), 1.25));
}

#[test]
fn u_c_from_kpp_when_the_trial_lacks_it() {
    let d = tempfile::tempdir().unwrap();
    write_trial(d.path(), 0, 1.0, false);
    let without = milc::report::run_report(d.path(), &milc::report::Reading::default()).unwrap();
    assert_eq!(without.iterations[0].rms_u_c, None);
    let with =
        milc::report::run_report(d.path(), &milc::report::Reading::with_kpp(Some(180.0))).unwrap();
    // u_c = 180 (r - y_m) = 180 * [2e-3, 0, 0, 0] mm/s: RMS = 0.36 / 2 = 0.18.
    assert!(close(with.iterations[0].rms_u_c.unwrap(), 0.18));
    let json = serde_json::to_value(&without).unwrap();
    assert!(
        json["iterations"][0].get("rms_u_c").is_none(),
        "omitted, not null"
    );
}

fn two_runs() -> (tempfile::TempDir, std::path::PathBuf, std::path::PathBuf) {
    let d = tempfile::tempdir().unwrap();
    let (a, b) = (d.path().join("dilc"), d.path().join("milc"));
    std::fs::create_dir(&a).unwrap();
    std::fs::create_dir(&b).unwrap();
    write_trial(&a, 0, 1.0, true);
    write_trial(&a, 1, 0.5, true);
    write_trial(&b, 0, 2.0, true);
    write_trial(&b, 1, 0.25, true);
    (d, a, b)
}

fn milc_report(args: &[&str]) -> String {
    let out = Command::cargo_bin("milc")
        .unwrap()
        .arg("report")
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "milc report {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

#[test]
fn json_parses_back_as_the_spec_says() {
    let (_d, a, b) = two_runs();
    let s = milc_report(&[a.to_str().unwrap(), b.to_str().unwrap(), "--format", "json"]);
    let v: serde_json::Value = serde_json::from_str(&s).unwrap();
    let runs = v["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 2);
    assert_eq!(runs[0]["dir"], a.to_str().unwrap());
    let it = &runs[1]["iterations"][1];
    assert_eq!(it["iteration"], 1);
    assert!(close(
        it["rms_e_z_um"].as_f64().unwrap(),
        0.25 * 0.75f64.sqrt()
    ));
    assert!(close(it["max_e_z_um"].as_f64().unwrap(), 0.25));
    assert!(close(it["rms_e_c_um"].as_f64().unwrap(), 0.25));
    assert!(close(it["max_e_c_um"].as_f64().unwrap(), 0.5));
    assert!(close(it["rms_u_c"].as_f64().unwrap(), 0.625));
    // Table 1: milc has the larger e(0) but the smaller e(J).
    let c = &v["comparison"];
    let best: Vec<(String, u64)> = c["best"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| (p[0].as_str().unwrap().to_string(), p[1].as_u64().unwrap()))
        .collect();
    assert!(best.contains(&("rms_e_z_0_um".into(), 0)));
    assert!(best.contains(&("rms_e_z_last_um".into(), 1)));
    assert!(best.contains(&("max_e_z_last_um".into(), 1)));
}

#[test]
fn csv_parses_back() {
    let (_d, a, b) = two_runs();
    let s = milc_report(&[a.to_str().unwrap(), b.to_str().unwrap(), "--format", "csv"]);
    let mut r = csv::Reader::from_reader(s.as_bytes());
    let h = r.headers().unwrap().clone();
    let col = |name: &str| h.iter().position(|x| x == name).unwrap();
    let rows: Vec<csv::StringRecord> = r.records().map(|x| x.unwrap()).collect();
    assert_eq!(rows.len(), 4);
    assert_eq!(&rows[2][col("dir")], b.to_str().unwrap());
    assert_eq!(&rows[2][col("iteration")], "0");
    let v: f64 = rows[2][col("rms_e_c_um")].parse().unwrap();
    assert!(close(v, 2.0));
    let v: f64 = rows[0][col("max_e_z_um")].parse().unwrap();
    assert!(close(v, 1.0));
}

/// Text and markdown: the numbers in the tables, at their three decimals.
#[test]
fn text_and_markdown_tables_parse_back() {
    let (_d, a, b) = two_runs();
    for fmt in ["text", "markdown"] {
        let s = milc_report(&[a.to_str().unwrap(), b.to_str().unwrap(), "--format", fmt]);
        // The iteration-1 row of the second run: 1, 0.217, 0.250, 0.250, 0.500, 0.625.
        let cells = |line: &str| -> Vec<String> {
            line.split(|c: char| c == '|' || c.is_whitespace())
                .filter(|c| !c.is_empty())
                .map(|c| c.to_string())
                .collect()
        };
        let want = ["1", "0.217", "0.250", "0.250", "0.500", "0.625"];
        let hits = s.lines().filter(|l| cells(l) == want).count();
        assert_eq!(hits, 1, "{fmt}:\n{s}");
        // Table 1 row of milc, best marked.
        let row = s
            .lines()
            .find(|l| l.contains("milc (J = 1)"))
            .unwrap_or_else(|| panic!("{fmt}:\n{s}"));
        let stars = row.matches('*').count();
        assert_eq!(
            stars, 4,
            "{fmt}: milc best in e_z(J), e_c(J), MAX e_z(J), u_c(J): {row}"
        );
    }
}

#[test]
fn figures_are_written_as_one_file_or_a_folder() {
    let (d, a, b) = two_runs();
    let file = d.path().join("fig.svg");
    let folder = d.path().join("figs");
    milc_report(&[
        a.to_str().unwrap(),
        b.to_str().unwrap(),
        "--plot",
        file.to_str().unwrap(),
    ]);
    milc_report(&[
        a.to_str().unwrap(),
        b.to_str().unwrap(),
        "--plot",
        folder.to_str().unwrap(),
    ]);
    let svg = std::fs::read_to_string(&file).unwrap();
    assert!(svg.starts_with("<svg") && svg.contains("e_z [um]") && svg.contains("u_c [mm/s]"));
    for f in [
        "fig08_reference.svg",
        "fig09_rms.svg",
        "fig10_e_z.svg",
        "fig11_u_c.svg",
    ] {
        let s = std::fs::read_to_string(folder.join(f)).unwrap();
        assert!(s.contains("</svg>"), "{f}");
    }
}

#[test]
fn empty_folder_is_a_usage_error() {
    let d = tempfile::tempdir().unwrap();
    Command::cargo_bin("milc")
        .unwrap()
        .args(["report", d.path().to_str().unwrap()])
        .assert()
        .code(2)
        .stderr(predicates::str::contains("no trial_NN.csv"));
}

/// The envelope keeps every peak of a long signal.
#[test]
fn plot_envelope_keeps_extremes() {
    let y: Vec<f64> = (0..40_000)
        .map(|k| ((k as f64) * 0.01).sin() * (1.0 + (k % 977) as f64 * 1e-3))
        .collect();
    let env = milc::report::plot::envelope(&y, 2.5e-4, 1500);
    assert!(env.len() <= 3000);
    let max_env = env.iter().fold(f64::MIN, |m, p| m.max(p.1));
    let min_env = env.iter().fold(f64::MAX, |m, p| m.min(p.1));
    assert_eq!(max_env, y.iter().cloned().fold(f64::MIN, f64::max));
    assert_eq!(min_env, y.iter().cloned().fold(f64::MAX, f64::min));
}
