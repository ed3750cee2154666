//! Figures and tables a user reads on the first day (issue 14, item 7),
//! checked on the SVG text as written: whole-iteration ticks, every run's
//! reference with a legend, units on the axes, legends beside (not over)
//! the data; the Table-1 form compares runs of one reference only; repeats
//! that are copies of one recording are called so.

use std::path::{Path, PathBuf};

use milc::io::Trial;

use crate::common::*;

/// A text element of an SVG: its anchor point, whether it is rotated (a
/// y-axis title), and its content (entities decoded).
#[derive(Debug, Clone)]
struct SvgText {
    x: f64,
    y: f64,
    rotated: bool,
    text: String,
}

fn attr(tag: &str, name: &str) -> Option<String> {
    let key = format!(" {name}=\"");
    let i = tag.find(&key)? + key.len();
    let j = tag[i..].find('"')? + i;
    Some(tag[i..j].to_string())
}

fn texts(svg: &str) -> Vec<SvgText> {
    let mut out = Vec::new();
    let mut rest = svg;
    while let Some(i) = rest.find("<text") {
        let tag_end = rest[i..].find('>').unwrap() + i;
        let close = rest[tag_end..].find("</text>").unwrap() + tag_end;
        let tag = &rest[i..tag_end];
        let text = rest[tag_end + 1..close]
            .trim()
            .replace("&lt;", "<")
            .replace("&gt;", ">")
            .replace("&quot;", "\"")
            .replace("&amp;", "&");
        out.push(SvgText {
            x: attr(tag, "x").unwrap().parse().unwrap(),
            y: attr(tag, "y").unwrap().parse().unwrap(),
            rotated: attr(tag, "transform").is_some(),
            text,
        });
        rest = &rest[close..];
    }
    out
}

/// Every drawn point of the data: polylines of more than two points (the
/// series; a legend's sample line has two) and circles (markers), but for
/// the dots a legend draws left of its labels `legend`.
fn data_points(svg: &str, legend: &[&SvgText]) -> Vec<(f64, f64)> {
    let mut out = Vec::new();
    for el in svg.split('<') {
        if el.starts_with("polyline") {
            let pts = polyline_points(el);
            if pts.len() > 2 {
                out.extend(pts);
            }
        } else if el.starts_with("circle") {
            let c: (f64, f64) = (
                attr(el, "cx").unwrap().parse().unwrap(),
                attr(el, "cy").unwrap().parse().unwrap(),
            );
            let sample = legend
                .iter()
                .any(|l| (l.y - c.1).abs() < 1.0 && (0.0..=30.0).contains(&(l.x - c.0)));
            if !sample {
                out.push(c);
            }
        }
    }
    out
}

/// The `points` of a `<polyline` element's text.
fn polyline_points(el: &str) -> Vec<(f64, f64)> {
    attr(el, "points")
        .unwrap()
        .split_whitespace()
        .map(|p| {
            let (x, y) = p.split_once(',').unwrap();
            (x.parse().unwrap(), y.parse().unwrap())
        })
        .collect()
}

/// The x-axis tick labels: the numeric, unrotated texts that share one
/// baseline (the y-axis labels each have their own), left to right.
fn x_ticks(svg: &str) -> Vec<String> {
    let mut by_y: Vec<(f64, Vec<(f64, String)>)> = Vec::new();
    for t in texts(svg) {
        if t.rotated || t.text.parse::<f64>().is_err() {
            continue;
        }
        match by_y.iter_mut().find(|(y, _)| *y == t.y) {
            Some((_, v)) => v.push((t.x, t.text)),
            None => by_y.push((t.y, vec![(t.x, t.text)])),
        }
    }
    let (_, mut row) = by_y.into_iter().max_by_key(|(_, v)| v.len()).unwrap();
    row.sort_by(|a, b| a.0.partial_cmp(&b.0).unwrap());
    row.into_iter().map(|(_, s)| s).collect()
}

/// A trial of `n` samples at 4 kHz: `r_d` a raised cosine of `amp` mm,
/// errors that shrink with `j` (and differ with `seed`, as encoder noise
/// differs between recordings).
fn write_trial(path: &Path, amp: f64, j: u32, seed: u64) {
    let n = 200;
    let r_d = raised_cosine(n, amp);
    let noise = white_noise(n, 1e-4, seed);
    let gain = 0.5f64.powi(j as i32);
    let y_t: Vec<f64> = r_d
        .iter()
        .zip(&noise)
        .map(|(r, w)| r - gain * 0.01 * r + w)
        .collect();
    let y_m: Vec<f64> = r_d.iter().zip(&noise).map(|(r, w)| r + 0.5 * w).collect();
    let t = Trial {
        ts: 2.5e-4,
        r_d: r_d.clone(),
        r: r_d.clone(),
        u: vec![0.0; n],
        y_m,
        y_t,
        u_c: None,
        tau: None,
    };
    std::fs::write(path, t.to_csv()).unwrap();
}

/// A run folder `name` of iterations `0..iterations` on a move of `amp` mm.
fn run(root: &Path, name: &str, amp: f64, iterations: u32) -> PathBuf {
    let d = root.join(name);
    std::fs::create_dir_all(&d).unwrap();
    for j in 0..iterations {
        write_trial(&d.join(format!("trial_{j:02}.csv")), amp, j, 100 + j as u64);
    }
    d
}

/// `milc report DIRS --plot FOLDER`: the four SVGs, and stdout, stderr.
fn report_figures(dirs: &[&Path], out: &Path) -> (Vec<String>, String, String) {
    let a = milc_cmd()
        .arg("report")
        .args(dirs)
        .arg("--plot")
        .arg(out)
        .assert()
        .code(0);
    let svgs = [
        "fig08_reference.svg",
        "fig09_rms.svg",
        "fig10_e_z.svg",
        "fig11_u_c.svg",
    ]
    .iter()
    .map(|f| std::fs::read_to_string(out.join(f)).unwrap())
    .collect();
    let stdout = String::from_utf8_lossy(&a.get_output().stdout).into_owned();
    (svgs, stdout, stderr_of(&a))
}

#[test]
fn fig9_ticks_are_whole_iterations() {
    let d = tempfile::tempdir().unwrap();
    // 6 iterations: the "0 0 1 2 2 2 3 4 4 4 5" must be 0..5.
    let a = run(d.path(), "six", 2.0, 6);
    let (svgs, _, _) = report_figures(&[&a], &d.path().join("f6"));
    let want: Vec<String> = (0..6).map(|j| j.to_string()).collect();
    assert_eq!(x_ticks(&svgs[1]), want);
    // 31 iterations: whole, increasing, at a step of 1-2-5 and readable
    // (at most 12 labels), first and last iteration inside the ticks' span.
    let b = run(d.path(), "long", 2.0, 31);
    let (svgs, _, _) = report_figures(&[&b], &d.path().join("f31"));
    let ticks: Vec<u32> = x_ticks(&svgs[1])
        .iter()
        .map(|s| s.parse().unwrap_or_else(|_| panic!("not whole: {s}")))
        .collect();
    assert!(ticks.len() >= 4 && ticks.len() <= 12, "{ticks:?}");
    let step = ticks[1] - ticks[0];
    assert!([1, 2, 5, 10].contains(&step), "{ticks:?}");
    assert!(ticks.windows(2).all(|w| w[1] - w[0] == step), "{ticks:?}");
    assert_eq!(ticks[0], 0);
    assert!(*ticks.last().unwrap() + step > 30, "{ticks:?}");
}

#[test]
fn fig8_shows_every_reference_with_a_legend_beside_the_data() {
    let d = tempfile::tempdir().unwrap();
    // Runs a and c follow one reference (2 mm), b another (5 mm).
    let a = run(d.path(), "run_a", 2.0, 2);
    let b = run(d.path(), "run_b", 5.0, 2);
    let c = run(d.path(), "run_c", 2.0, 3);
    let (svgs, _, _) = report_figures(&[&a, &b, &c], &d.path().join("figs"));
    let fig8 = &svgs[0];
    let t = texts(fig8);
    let legend: Vec<&SvgText> = t.iter().filter(|x| x.text.contains("run_")).collect();
    assert_eq!(legend.len(), 2, "{:?}", t);
    assert!(legend[0].text.contains("run_a") && legend[0].text.contains("run_c"));
    assert!(legend[1].text.contains("run_b") && !legend[1].text.contains("run_a"));
    // Two series: the 2 mm and the 5 mm move; their peaks are 2.5x apart in
    // height above the 0 mm line, which a single series cannot show.
    let series: Vec<&str> = fig8
        .split('<')
        .filter(|e| e.starts_with("polyline"))
        .filter(|e| attr(e, "points").unwrap().split_whitespace().count() > 2)
        .collect();
    assert_eq!(series.len(), 2);
    // Every legend (figs 8-11) lies right of every data point.
    for (k, svg) in svgs.iter().enumerate() {
        let t = texts(svg);
        let labels: Vec<&SvgText> = t.iter().filter(|x| x.text.contains("run_")).collect();
        if k == 3 {
            // No u_c column and no config: said so, not drawn as zero.
            assert!(t.iter().any(|x| x.text.contains("no u_c column")), "{t:?}");
            continue;
        }
        assert!(!labels.is_empty(), "figure {k} has no legend");
        let left = labels.iter().map(|l| l.x).fold(f64::INFINITY, f64::min);
        let right = data_points(svg, &labels)
            .iter()
            .map(|p| p.0)
            .fold(0.0, f64::max);
        // The label starts 28 px after its sample line, which starts 4 px
        // into the strip: data must end before the strip.
        assert!(
            right < left - 28.0,
            "figure {k}: data to x = {right}, legend from {left}"
        );
    }
}

#[test]
fn every_axis_has_its_unit() {
    let d = tempfile::tempdir().unwrap();
    let a = run(d.path(), "run_a", 2.0, 2);
    let (svgs, _, _) = report_figures(&[&a], &d.path().join("figs"));
    let fig = |k: usize| {
        texts(&svgs[k])
            .into_iter()
            .map(|t| t.text)
            .collect::<Vec<_>>()
    };
    for (k, y_unit) in [(0, "[mm]"), (1, "[um]"), (2, "[um]"), (3, "[mm/s]")] {
        let t = fig(k);
        assert!(t.iter().any(|s| s.ends_with(y_unit)), "figure {k}: {t:?}");
        if k != 1 {
            assert!(t.iter().any(|s| s == "time t [s]"), "figure {k}: {t:?}");
        }
    }
    // The Bode figure of identify: magnitude, phase, coherence, frequency.
    let bode = d.path().join("bode.svg");
    milc_cmd()
        .arg("identify")
        .arg(data_dir().join("twomass_multisine_a.csv"))
        .arg("--plot")
        .arg(&bode)
        .arg("--frf")
        .arg(d.path().join("frf.csv"))
        .assert()
        .code(0);
    let svg = std::fs::read_to_string(&bode).unwrap();
    let t = texts(&svg);
    let y_titles: Vec<&str> = t
        .iter()
        .filter(|x| x.rotated)
        .map(|x| x.text.as_str())
        .collect();
    assert_eq!(y_titles.len(), 6, "{y_titles:?}");
    for want in [
        // The bench record is in A and rad, and no config maps it to cmd and
        // mm: the axes say the units are the record's own.
        "|P_x| [dB re 1 (y_m/s)/tau, as recorded]",
        "|P_z| [dB re 1 y_t/y_m, as recorded]",
        "phase [deg]",
        "coherence [-]",
    ] {
        assert!(y_titles.contains(&want), "{want}: {y_titles:?}");
    }
    assert!(y_titles.iter().all(|s| s.contains('[') && s.ends_with(']')));
    let freq = t.iter().filter(|x| x.text == "frequency f [Hz]").count();
    assert_eq!(freq, 6);
    // One legend, under all the panels: below every drawn point.
    let legend: Vec<&SvgText> = t
        .iter()
        .filter(|x| {
            x.text.starts_with("measured")
                || x.text == "fitted model"
                || x.text.starts_with("noise")
        })
        .collect();
    assert!(legend.len() >= 3, "no legend");
    let legend_top = legend.iter().map(|x| x.y).fold(f64::INFINITY, f64::min);
    let bottom = data_points(&svg, &legend)
        .iter()
        .map(|p| p.1)
        .fold(0.0, f64::max);
    assert!(
        bottom < legend_top - 5.0,
        "data to y = {bottom}, legend at {legend_top}"
    );
    // certify's figure: the factor is a ratio, the legend beside the lines.
    let cert = d.path().join("cert.svg");
    milc_cmd()
        .args(["certify", "-c"])
        .arg(root().join("configs/axis_x.toml"))
        .arg("--frf")
        .arg(d.path().join("frf.csv"))
        .arg("--plot")
        .arg(&cert)
        .assert()
        .code(0);
    let svg = std::fs::read_to_string(&cert).unwrap();
    let t = texts(&svg);
    assert!(
        t.iter().any(|x| x.rotated && x.text == "factor [-]"),
        "{t:?}"
    );
    assert!(t.iter().any(|x| x.text == "frequency f [Hz]"), "{t:?}");
    let legend: Vec<&SvgText> = t.iter().filter(|x| x.text.contains("filter")).collect();
    assert!(!legend.is_empty(), "{t:?}");
    let left = legend.iter().map(|l| l.x).fold(f64::INFINITY, f64::min);
    let right = data_points(&svg, &legend)
        .iter()
        .map(|p| p.0)
        .fold(0.0, f64::max);
    assert!(
        right < left - 28.0,
        "data to x = {right}, legend from {left}"
    );
}

/// Brute force: the best of a column among the rows of one reference.
fn best_in_group(rows: &[serde_json::Value], key: &str, group: u64) -> Option<usize> {
    let members: Vec<usize> = (0..rows.len())
        .filter(|&i| rows[i]["reference_group"] == group)
        .collect();
    if members.len() < 2 {
        return None;
    }
    members.into_iter().min_by(|&i, &j| {
        rows[i][key]
            .as_f64()
            .partial_cmp(&rows[j][key].as_f64())
            .unwrap()
    })
}

#[test]
fn table1_marks_best_only_among_runs_of_one_reference() {
    let d = tempfile::tempdir().unwrap();
    // b has the smallest errors of all (its e_z scales with the 0.3 mm move),
    // but it follows another reference: a and c are compared, b with none.
    let a = run(d.path(), "run_a", 2.0, 2);
    let b = run(d.path(), "run_b", 0.3, 2);
    let c = run(d.path(), "run_c", 2.0, 3);
    let dirs = [&a, &b, &c];
    let mut cmd = milc_cmd();
    cmd.arg("report").args(dirs).args(["--format", "json"]);
    let v = json_of(&mut cmd);
    let cmp = &v["comparison"];
    let rows = cmp["rows"].as_array().unwrap();
    let groups: Vec<u64> = rows
        .iter()
        .map(|r| r["reference_group"].as_u64().unwrap())
        .collect();
    assert_eq!(groups, [0, 1, 0]);
    let best: Vec<(String, usize)> = cmp["best"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| {
            (
                p[0].as_str().unwrap().to_string(),
                p[1].as_u64().unwrap() as usize,
            )
        })
        .collect();
    let keys = [
        "rms_e_z_0_um",
        "rms_e_c_0_um",
        "rms_e_z_last_um",
        "rms_e_c_last_um",
        "max_e_z_last_um",
    ];
    for key in keys {
        let want = best_in_group(rows, key, 0).unwrap();
        let got: Vec<usize> = best.iter().filter(|(k, _)| k == key).map(|p| p.1).collect();
        assert_eq!(got, [want], "{key}");
    }
    assert!(
        best.iter().all(|(_, i)| *i != 1),
        "b is compared with nothing: {best:?}"
    );
    // Run b is truly the smallest in RMS e_z(J): a comparison across
    // references would have marked it.
    let ez = |i: usize| rows[i]["rms_e_z_last_um"].as_f64().unwrap();
    assert!(ez(1) < ez(0) && ez(1) < ez(2));
    assert!(cmp["note"].as_str().unwrap().contains("same reference"));
    // The text form says which reference each run follows, and the note.
    let a_text = milc_cmd().arg("report").args(dirs).assert().code(0);
    let text = String::from_utf8_lossy(&a_text.get_output().stdout).into_owned();
    let row_b = text.lines().find(|l| l.contains("run_b (J = 1)")).unwrap();
    assert!(!row_b.contains('*'), "{row_b}");
    assert!(row_b.split_whitespace().any(|c| c == "B"), "{row_b}");
    assert!(
        text.contains("note: the runs follow 2 different references"),
        "{text}"
    );
    // Runs of all different references: nothing marked, and said so.
    let mut cmd = milc_cmd();
    cmd.arg("report").args([&a, &b]).args(["--format", "json"]);
    let v = json_of(&mut cmd);
    assert_eq!(v["comparison"]["best"].as_array().unwrap().len(), 0);
    assert!(v["comparison"]["note"]
        .as_str()
        .unwrap()
        .contains("none is marked best"));
    // One reference: as before, no note and no ref column.
    let mut cmd = milc_cmd();
    cmd.arg("report").args([&a, &c]).args(["--format", "json"]);
    let v = json_of(&mut cmd);
    assert!(v["comparison"].get("note").is_none());
    assert_eq!(v["comparison"]["best"].as_array().unwrap().len(), 5);
}

#[test]
fn identical_repeats_are_called_copies() {
    let d = tempfile::tempdir().unwrap();
    let a = run(d.path(), "run_a", 2.0, 1);
    // Iteration 1 "recorded twice": the same file under two names.
    write_trial(&a.join("trial_01a.csv"), 2.0, 1, 7);
    std::fs::copy(a.join("trial_01a.csv"), a.join("trial_01b.csv")).unwrap();
    // Iteration 2 recorded twice for real: other noise.
    write_trial(&a.join("trial_02a.csv"), 2.0, 2, 8);
    write_trial(&a.join("trial_02b.csv"), 2.0, 2, 9);
    let mut cmd = milc_cmd();
    cmd.arg("report").arg(&a).args(["--format", "json"]);
    let v = json_of(&mut cmd);
    let w: Vec<&str> = v["warnings"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_str().unwrap())
        .collect();
    assert_eq!(w.len(), 1, "{w:?}");
    assert!(
        w[0].contains("iteration 1") && w[0].contains("identical"),
        "{w:?}"
    );
    let a_text = milc_cmd().arg("report").arg(&a).assert().code(0);
    assert!(
        stderr_of(&a_text).contains("warning"),
        "{}",
        stderr_of(&a_text)
    );

    // learn: two copies of one trial; the non-repetitive estimate 0.0000 um
    // comes with the warning, and two real repeats come without it.
    let dir = fixture("");
    let f = dir.path();
    std::fs::copy(f.join("trial_00.csv"), f.join("trial_00a.csv")).unwrap();
    std::fs::copy(f.join("trial_00.csv"), f.join("trial_00b.csv")).unwrap();
    let out = learn_in(
        f,
        &[
            "trial_00a.csv",
            "trial_00b.csv",
            "-c",
            "axis.toml",
            "--out",
            "x.csv",
        ],
    )
    .code(0);
    let err = stderr_of(&out);
    let stdout = String::from_utf8_lossy(&out.get_output().stdout).into_owned();
    assert!(
        stdout.contains("non-repetitive RMS e_z 0.0000 um"),
        "{stdout}"
    );
    assert!(
        err.contains("are identical") && err.contains("meaningless"),
        "{err}"
    );
    let mut t = Trial::read(&f.join("trial_00.csv"), None).unwrap();
    // 0.1 um of encoder noise on the second recording: a real repeat.
    let noise = white_noise(t.len(), 1e-4, 3);
    t.y_t.iter_mut().zip(&noise).for_each(|(y, w)| *y += w);
    std::fs::write(f.join("trial_00b.csv"), t.to_csv()).unwrap();
    let out = learn_in(
        f,
        &[
            "trial_00a.csv",
            "trial_00b.csv",
            "-c",
            "axis.toml",
            "--out",
            "y.csv",
        ],
    )
    .code(0);
    assert!(
        !stderr_of(&out).contains("identical"),
        "{}",
        stderr_of(&out)
    );
}

// ---- Issue 26: the figure defects ----

/// A drawn element's attributes, for every `<polyline>` of the SVG:
/// (stroke colour, stroke width, opacity, points).
fn polylines(svg: &str) -> Vec<(String, f64, f64, Vec<(f64, f64)>)> {
    svg.split('<')
        .filter(|el| el.starts_with("polyline"))
        .map(|el| {
            let pts = polyline_points(el);
            (
                attr(el, "stroke").unwrap(),
                attr(el, "stroke-width").unwrap().parse().unwrap(),
                attr(el, "opacity").map_or(1.0, |o| o.parse().unwrap()),
                pts,
            )
        })
        .collect()
}

#[test]
fn fig10_overlapping_traces_stay_distinguishable() {
    // Two runs whose last trials are the same recording: drawn alike, the
    // second would hide the first sample for sample (issue 26, Fig. 10's
    // two quantised traces).
    let d = tempfile::tempdir().unwrap();
    let runs: Vec<PathBuf> = ["run_a", "run_b"]
        .iter()
        .map(|name| run(d.path(), name, 2.0, 3))
        .collect();
    let (svgs, _, _) = report_figures(&[&runs[0], &runs[1]], &d.path().join("figs"));
    for (k, fig) in [(2, "fig10"), (3, "fig11")] {
        if k == 3 && !svgs[3].contains("polyline fill=\"none\" opacity=\"0.55\"") {
            continue; // no u_c in these trials: Fig. 11 shows a note instead
        }
        let series: Vec<_> = polylines(&svgs[k])
            .into_iter()
            .filter(|p| p.3.len() > 2 && p.0 != "#000000")
            .collect();
        assert_eq!(series.len(), 2, "{fig}: {series:?}");
        let (first, second) = (&series[0], &series[1]);
        assert_ne!(first.0, second.0, "{fig}: one colour");
        // The one drawn first is wider (it shows around the one on top)
        // and translucent (the one under it shows through).
        assert!(
            first.1 >= second.1 + 2.0,
            "{fig}: widths {} {}",
            first.1,
            second.1
        );
        assert!(first.2 < 1.0 && second.2 == 1.0, "{fig}: opacities");
        assert_eq!(
            first.3, second.3,
            "{fig}: the test's traces should coincide"
        );
        // The legend's sample lines carry each series' stroke.
        for s in [first, second] {
            let sample = polylines(&svgs[k])
                .into_iter()
                .find(|p| p.3.len() == 2 && p.0 == s.0)
                .unwrap_or_else(|| panic!("{fig}: no legend sample for {}", s.0));
            assert_eq!((sample.1, sample.2), (s.1, s.2), "{fig}: legend stroke");
        }
    }
}

/// A text element's box, estimated from its font size (a glyph of a wide
/// sans-serif is at most about 0.62 em wide on average over a label: DejaVu
/// Sans, what browsers and rsvg fall back to, averages 0.55-0.6 em on
/// lower-case text and digits), anchor, baseline shift and rotation:
/// (left, top, right, bottom).
fn text_box(tag: &str, content: &str) -> (f64, f64, f64, f64) {
    let num = |n: &str| attr(tag, n).unwrap().parse::<f64>().unwrap();
    let (x, y, size) = (num("x"), num("y"), num("font-size"));
    let w = content.chars().count() as f64 * 0.62 * size;
    let (a, b) = match attr(tag, "text-anchor").as_deref() {
        Some("middle") => (-w / 2.0, w / 2.0),
        Some("end") => (-w, 0.0),
        _ => (0.0, w),
    };
    // dy: 0.76em puts the top at y, 0.5ex the middle, -0.5ex the bottom.
    let (top, bottom) = match attr(tag, "dy").as_deref() {
        Some("0.76em") => (0.0, size),
        Some("-0.5ex") => (-size, 0.0),
        _ => (-size / 2.0, size / 2.0),
    };
    if attr(tag, "transform").is_some_and(|t| t.starts_with("rotate(270")) {
        // Read bottom to top: the run along -y, the height along +x.
        (x + top, y - b, x + bottom, y - a)
    } else {
        (x + a, y + top, x + b, y + bottom)
    }
}

#[test]
fn four_panel_text_lies_inside_the_canvas_and_is_legible() {
    let d = tempfile::tempdir().unwrap();
    // Long run names, and trials without u_c (Fig. 11 shows its note).
    let a = run(d.path(), "a_long_folder_name_for_the_dilc_run", 2.0, 4);
    let b = run(d.path(), "a_long_folder_name_for_the_milc_run", 2.0, 4);
    let svg_path = d.path().join("four.svg");
    milc_cmd()
        .arg("report")
        .args([&a, &b])
        .arg("--plot")
        .arg(&svg_path)
        .assert()
        .code(0);
    let svg = std::fs::read_to_string(&svg_path).unwrap();
    let head = &svg[..svg.find('>').unwrap()];
    let vb: Vec<f64> = attr(head, "viewBox")
        .unwrap()
        .split_whitespace()
        .map(|v| v.parse().unwrap())
        .collect();
    let mut n = 0;
    let mut rest = svg.as_str();
    while let Some(i) = rest.find("<text") {
        let end = rest[i..].find('>').unwrap() + i;
        let close = rest[end..].find("</text>").unwrap() + end;
        let tag = &rest[i..end];
        let content = rest[end + 1..close].trim();
        let size: f64 = attr(tag, "font-size").unwrap().parse().unwrap();
        // 12 px: legible when the 1600 px figure is shown at half its size.
        assert!(size >= 12.0, "{content:?}: font {size} px");
        let (l, t, r, bt) = text_box(tag, content);
        assert!(
            l >= vb[0] && t >= vb[1] && r <= vb[0] + vb[2] && bt <= vb[1] + vb[3],
            "{content:?} at ({l:.0}, {t:.0})-({r:.0}, {bt:.0}) leaves the canvas {vb:?}"
        );
        n += 1;
        rest = &rest[close..];
    }
    assert!(n > 40, "only {n} texts");
    // The legends are there, named by the runs (cut at their start if need be).
    assert!(svg.contains("milc_run RMS e_z"), "no Fig. 9 legend");
    assert!(svg.contains("pass --config"), "no Fig. 11 note");
}

#[test]
fn certify_plot_labels_every_decade() {
    // The bench record's lines run from 11 to 250 Hz: plotters' log axis
    // labelled only 100 Hz (issue 26: "no tick labels below 100 Hz").
    let d = tempfile::tempdir().unwrap();
    let frf = d.path().join("frf.csv");
    milc_cmd()
        .arg("identify")
        .arg(data_dir().join("twomass_multisine_a.csv"))
        .arg("--frf")
        .arg(&frf)
        .assert()
        .code(0);
    let cert = d.path().join("cert.svg");
    milc_cmd()
        .args(["certify", "-c"])
        .arg(root().join("configs/axis_x.toml"))
        .arg("--frf")
        .arg(&frf)
        .arg("--plot")
        .arg(&cert)
        .assert()
        .code(0);
    let svg = std::fs::read_to_string(&cert).unwrap();
    let ticks: Vec<f64> = x_ticks(&svg).iter().map(|s| s.parse().unwrap()).collect();
    for (lo, hi) in [(10.0, 100.0), (100.0, 1000.0)] {
        assert!(
            ticks.iter().any(|&f| f >= lo && f < hi),
            "no label in {lo}..{hi} Hz: {ticks:?}"
        );
    }
    // In the band, increasing.
    assert!(
        ticks.iter().all(|&f| (11.0..=250.0).contains(&f)),
        "{ticks:?}"
    );
    assert!(ticks.windows(2).all(|w| w[1] > w[0]), "{ticks:?}");
}

#[test]
fn fig9_segments_are_straight_on_the_log_axis() {
    // On a log axis the segment between two iterations is straight between
    // the points' positions, which are linear in log10 of the value: the
    // markers on the log map, every stroke of a series on its chords.
    let d = tempfile::tempdir().unwrap();
    let a = run(d.path(), "six", 2.0, 6);
    let (svgs, stdout, _) = report_figures(&[&a], &d.path().join("f"));
    let svg = &svgs[1];
    let json = json_of(milc_cmd().arg("report").arg(&a).args(["--format", "json"]));
    let its = json["runs"][0]["iterations"].as_array().unwrap();
    let rms_z: Vec<f64> = its
        .iter()
        .map(|i| i["rms_e_z_um"].as_f64().unwrap())
        .collect();
    assert_eq!(rms_z.len(), 6, "{stdout}");
    // The e_z series: one solid polyline through its six points (falling
    // by 2x per iteration in these trials, so the log map spans a decade).
    let colour = polylines(svg)
        .into_iter()
        .find(|p| p.3.len() > 2 && p.0 != "#000000")
        .unwrap()
        .0;
    let line = polylines(svg)
        .into_iter()
        .find(|p| p.0 == colour && p.3.len() == 6)
        .expect("the e_z series");
    // y = a + b log10(rms) through the first and last: the others within
    // 1 px (the backend rounds to whole pixels).
    let pts = &line.3;
    let (l0, l5) = (rms_z[0].log10(), rms_z[5].log10());
    assert!(l0 - l5 > 1.0, "{rms_z:?}");
    let b = (pts[5].1 - pts[0].1) / (l5 - l0);
    for (c, v) in pts.iter().zip(&rms_z) {
        let y = pts[0].1 + b * (v.log10() - l0);
        assert!((c.1 - y).abs() <= 1.0, "point at {c:?}, log map {y:.1}");
    }
    // The e_c markers (circles; the legend draws none for lines).
    let circles: Vec<(f64, f64)> = svg
        .split('<')
        .filter(|el| el.starts_with("circle"))
        .map(|el| {
            (
                attr(el, "cx").unwrap().parse().unwrap(),
                attr(el, "cy").unwrap().parse().unwrap(),
            )
        })
        .collect();
    assert_eq!(circles.len(), 6, "{circles:?}");
    // Every dash of the e_c series lies on the chord of its segment.
    let dashes: Vec<_> = polylines(svg)
        .into_iter()
        .filter(|p| p.0 == colour && p.3.len() == 2 && p.3[0].0 >= circles[0].0 - 0.5)
        .filter(|p| p.3[0].0 <= circles[5].0 + 0.5)
        .collect();
    assert!(dashes.len() > 10, "{}", dashes.len());
    for (_, _, _, pts) in &dashes {
        for &(x, y) in pts {
            let seg = circles
                .windows(2)
                .find(|w| x >= w[0].0 - 0.5 && x <= w[1].0 + 0.5)
                .unwrap();
            let (p, q) = (seg[0], seg[1]);
            let dist = ((q.1 - p.1) * x - (q.0 - p.0) * y + q.0 * p.1 - q.1 * p.0).abs()
                / (q.1 - p.1).hypot(q.0 - p.0);
            assert!(
                dist <= 1.5,
                "dash point ({x}, {y}) {dist:.1} px off its chord {p:?}-{q:?}"
            );
        }
    }
}
