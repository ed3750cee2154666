//! Docs that run (issue 26): every ```sh block of README.md and docs/*.md
//! is run on the simulator, in a temporary copy of the repository's
//! configs/, trials/ and data/, with the built milc first on PATH; a
//! ```text expect block after it lists lines its output must contain. A
//! ```sh machine block needs a machine: each of its milc commands must name
//! a subcommand and options that exist (checked against `--help`). A ```sh
//! long block (the demo, the test suite) must name scripts that exist. Every
//! number tagged `<!--n:KEY-->` must be the figure KEY of
//! scripts/doc_figures.sh at the rounding it is written with; a ```text
//! generated=FILE block (the demo's Table 1) must be that script's FILE
//! line for line; every other ```text block with a digit is marked
//! `expect`, `measured` (a timing: the prose before it names the command
//! and the machine) or `example`. Every intra-repository link and anchor
//! must resolve.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use crate::common::root;

/// A fenced block: the file, the line of its opening fence, its info
/// string (`sh`, `sh machine`, `text expect`, ...) and its text.
#[derive(Debug, Clone)]
struct Block {
    line: usize,
    info: String,
    body: String,
}

fn blocks(md: &str) -> Vec<Block> {
    let mut out = Vec::new();
    let mut open: Option<Block> = None;
    for (i, line) in md.lines().enumerate() {
        if let Some(rest) = line.strip_prefix("```") {
            match open.take() {
                Some(b) => out.push(b),
                None => {
                    open = Some(Block {
                        line: i + 1,
                        info: rest.trim().to_string(),
                        body: String::new(),
                    })
                }
            }
        } else if let Some(b) = open.as_mut() {
            b.body.push_str(line);
            b.body.push('\n');
        }
    }
    out
}

/// The manual: README.md, docs/*.md (not docs/pending/) and data/README.md.
fn manual() -> Vec<PathBuf> {
    let r = root();
    let mut v = vec![r.join("README.md"), r.join("data/README.md")];
    let mut docs: Vec<PathBuf> = std::fs::read_dir(r.join("docs"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "md"))
        .collect();
    docs.sort();
    v.extend(docs);
    v
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let t = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &t);
        } else {
            std::fs::copy(e.path(), &t).unwrap();
        }
    }
}

/// A scratch copy of what the blocks read.
fn sandbox() -> tempfile::TempDir {
    let d = tempfile::tempdir().unwrap();
    for sub in ["configs", "trials", "data", "scripts"] {
        copy_dir(&root().join(sub), &d.path().join(sub));
    }
    d
}

fn path_with_milc() -> String {
    let bin = Path::new(env!("CARGO_BIN_EXE_milc")).parent().unwrap();
    format!(
        "{}:{}",
        bin.display(),
        std::env::var("PATH").unwrap_or_default()
    )
}

/// Run `script` with bash -e in `dir`: (exit code, stdout + stderr).
fn bash(dir: &Path, script: &str) -> (i32, String) {
    let out = Command::new("bash")
        .args(["-e", "-o", "pipefail", "-c", script])
        .current_dir(dir)
        .env("PATH", path_with_milc())
        .output()
        .unwrap();
    let mut text = String::from_utf8_lossy(&out.stdout).into_owned();
    text.push_str(&String::from_utf8_lossy(&out.stderr));
    (out.status.code().unwrap_or(-1), text)
}

/// The lines of an expected output not found in `output` (lines `...`
/// stand for any output; trailing blanks do not count).
fn missing_lines(expected: &str, output: &str) -> Vec<String> {
    let have: Vec<&str> = output.lines().map(str::trim_end).collect();
    expected
        .lines()
        .map(str::trim_end)
        .filter(|l| !l.is_empty() && *l != "...")
        .filter(|l| !have.contains(l))
        .map(str::to_string)
        .collect()
}

/// The exit status a `sh` block's info string asks for (`sh exit=2`).
fn expected_exit(info: &str) -> i32 {
    info.split_whitespace()
        .find_map(|w| w.strip_prefix("exit="))
        .map_or(0, |c| c.parse().unwrap())
}

/// Run every `sh` block of one file in order in one sandbox: the findings.
fn run_file(md_path: &Path) -> Vec<String> {
    let md = std::fs::read_to_string(md_path).unwrap();
    let bs = blocks(&md);
    let name = md_path.strip_prefix(root()).unwrap().display().to_string();
    let mut errors = Vec::new();
    let dir = sandbox();
    for (k, b) in bs.iter().enumerate() {
        let kind: Vec<&str> = b.info.split_whitespace().collect();
        if kind.first() != Some(&"sh") {
            continue;
        }
        match kind.get(1).copied() {
            Some("machine") => errors.extend(check_machine_block(&name, b)),
            Some("long") => errors.extend(check_long_block(&name, b)),
            _ => {
                let (code, out) = bash(dir.path(), &b.body);
                let want = expected_exit(&b.info);
                if code != want {
                    errors.push(format!(
                        "{name}:{}: exit {code}, expected {want}:\n{}\n--- output:\n{out}",
                        b.line, b.body
                    ));
                    continue;
                }
                if let Some(next) = bs.get(k + 1).filter(|n| n.info == "text expect") {
                    for l in missing_lines(&next.body, &out) {
                        errors.push(format!(
                            "{name}:{}: the output of the block at line {} lacks the line\n  {l}\n--- output:\n{out}",
                            next.line, b.line
                        ));
                    }
                }
            }
        }
    }
    errors
}

/// The milc command lines of a block: words, comments and `\` joins removed.
fn milc_commands(body: &str) -> Vec<Vec<String>> {
    body.replace("\\\n", " ")
        .lines()
        .map(|l| l.split(" #").next().unwrap().trim().to_string())
        .filter(|l| l.starts_with("milc "))
        .map(|l| l.split_whitespace().map(str::to_string).collect())
        .collect()
}

/// A block that needs a machine: each milc command's subcommand and
/// options must exist (its `--help` lists them).
fn check_machine_block(name: &str, b: &Block) -> Vec<String> {
    let mut errors = Vec::new();
    for words in milc_commands(&b.body) {
        let sub = &words[1];
        let help = Command::new(env!("CARGO_BIN_EXE_milc"))
            .args([sub.as_str(), "--help"])
            .output()
            .unwrap();
        if !help.status.success() {
            errors.push(format!("{name}:{}: no subcommand `milc {sub}`", b.line));
            continue;
        }
        let help = String::from_utf8_lossy(&help.stdout).into_owned();
        for w in words.iter().filter(|w| w.starts_with("--")) {
            let opt = w.split('=').next().unwrap();
            let listed = help
                .split(|c: char| c.is_whitespace() || c == ',' || c == '[' || c == ']')
                .any(|t| t == opt);
            if !listed {
                errors.push(format!(
                    "{name}:{}: `milc {sub}` has no option {opt}",
                    b.line
                ));
            }
        }
    }
    errors
}

/// A long block (the demo, the test suite): the scripts it names exist
/// and are executable, and nothing else but cargo is called.
fn check_long_block(name: &str, b: &Block) -> Vec<String> {
    use std::os::unix::fs::PermissionsExt;
    let mut errors = Vec::new();
    for l in b.body.lines().filter(|l| !l.trim().is_empty()) {
        let cmd = l.split_whitespace().next().unwrap();
        if cmd == "cargo" {
            continue;
        }
        let p = root().join(cmd);
        let ok = p
            .metadata()
            .is_ok_and(|m| m.is_file() && m.permissions().mode() & 0o111 != 0);
        if !ok {
            errors.push(format!(
                "{name}:{}: {cmd} is not an executable script",
                b.line
            ));
        }
    }
    errors
}

#[test]
fn readme_blocks_run() {
    let e = run_file(&root().join("README.md"));
    assert!(e.is_empty(), "{}", e.join("\n"));
}

#[test]
fn guide_blocks_run() {
    let e = run_file(&root().join("docs/guide.md"));
    assert!(e.is_empty(), "{}", e.join("\n"));
}

#[test]
fn how_it_works_reference_and_internals_blocks_run() {
    let mut e = Vec::new();
    for f in [
        "docs/how-it-works.md",
        "docs/reference.md",
        "docs/internals.md",
    ] {
        e.extend(run_file(&root().join(f)));
    }
    assert!(e.is_empty(), "{}", e.join("\n"));
}

#[test]
fn every_block_is_marked() {
    // A command block without a mark would silently not run.
    let mut e = Vec::new();
    for f in manual() {
        let md = std::fs::read_to_string(&f).unwrap();
        for b in blocks(&md) {
            let first = b.info.split_whitespace().next().unwrap_or("");
            let known = ["sh", "text", "toml", "rust", "csv"].contains(&first);
            let looks_like_commands = b.body.lines().any(|l| l.starts_with("milc "));
            if !known || (first.is_empty() && looks_like_commands) {
                e.push(format!("{}:{}: block `{}`", f.display(), b.line, b.info));
            }
            if first == "text" {
                errors_of_text_mark(&f, &md, &b, &mut e);
            }
            if first == "sh" {
                let second = b.info.split_whitespace().nth(1);
                let ok = match second {
                    None | Some("machine") | Some("long") => true,
                    Some(w) => w.starts_with("exit="),
                };
                if !ok {
                    e.push(format!(
                        "{}:{}: unknown sh mark `{}`",
                        f.display(),
                        b.line,
                        b.info
                    ));
                }
            }
        }
    }
    assert!(e.is_empty(), "{}", e.join("\n"));
}

/// A ```text block says where its figures come from: `expect` (the
/// output of the `sh` block before it, checked), `generated=FILE` (the
/// whole block is FILE of scripts/doc_figures.sh, checked), `measured` (a
/// timing, which CI cannot check: the prose before it names the command
/// that measures it, `scripts/...` or `milc ...` in backticks, and the
/// machine) or `example` (figures of no run of this program: formulas, a
/// conversion, a machine's file). A block with a digit and no mark is
/// refused: its numbers would go stale unseen.
fn errors_of_text_mark(f: &Path, md: &str, b: &Block, e: &mut Vec<String>) {
    let mark = b.info.split_whitespace().nth(1).unwrap_or("");
    let at = format!("{}:{}", f.display(), b.line);
    match mark {
        "expect" | "example" => {}
        m if m.starts_with("generated=") => {}
        "measured" => {
            // The prose since the previous block or heading.
            let before: Vec<&str> = md.lines().take(b.line - 1).collect();
            let start = before
                .iter()
                .rposition(|l| l.starts_with("```") || l.starts_with('#'))
                .map_or(0, |i| i + 1);
            let prose = before[start..].join(" ");
            if !(prose.contains("`scripts/") || prose.contains("`milc ")) {
                e.push(format!(
                    "{at}: a measured block without the command that measures it before it"
                ));
            }
            if !(prose.contains("machine") || prose.contains("core")) {
                e.push(format!("{at}: a measured block without its machine"));
            }
        }
        "" if !b.body.chars().any(|c| c.is_ascii_digit()) => {}
        m => e.push(format!(
            "{at}: block `text {m}`: mark it expect, generated=FILE, measured or example"
        )),
    }
}

// ---- Quoted numbers ----

/// The figures the manual may quote: KEY -> (file of doc_figures.sh, JSON
/// pointer). The program's own output, so a number in the text that the
/// program no longer gives fails.
const FIGURES: &[(&str, &str, &str)] = &[
    (
        "loop_samples",
        "loop_report.json",
        "/runs/0/iterations/0/samples",
    ),
    (
        "loop_rms_e_z_0",
        "loop_report.json",
        "/runs/0/iterations/0/rms_e_z_um",
    ),
    (
        "loop_rms_e_z_5",
        "loop_report.json",
        "/runs/0/iterations/5/rms_e_z_um",
    ),
    (
        "loop_rms_e_c_5",
        "loop_report.json",
        "/runs/0/iterations/5/rms_e_c_um",
    ),
    ("bandwidth_hz", "build_model.json", "/position_loop_bw_hz"),
    (
        "riccati_settle",
        "build_model.json",
        "/riccati_settling_samples",
    ),
    (
        "demo_dilc_e_c_10",
        "demo_report.json",
        "/runs/0/iterations/10/rms_e_c_um",
    ),
    (
        "demo_dilc_u_c_10",
        "demo_report.json",
        "/runs/0/iterations/10/rms_u_c",
    ),
    (
        "demo_milc_u_c_10",
        "demo_report.json",
        "/runs/1/iterations/10/rms_u_c",
    ),
    (
        "demo_milc_e_z_0",
        "demo_report.json",
        "/runs/1/iterations/0/rms_e_z_um",
    ),
    (
        "demo_milc_e_z_10",
        "demo_report.json",
        "/runs/1/iterations/10/rms_e_z_um",
    ),
    (
        "tune_shipped_e_z_10",
        "tuning_report.json",
        "/runs/0/iterations/10/rms_e_z_um",
    ),
    (
        "tune_tuned_e_z_10",
        "tuning_report.json",
        "/runs/1/iterations/10/rms_e_z_um",
    ),
    (
        "tune_shipped_max_tau_10",
        "tuning_report.json",
        "/runs/0/iterations/10/max_tau",
    ),
    (
        "tune_tuned_max_tau_10",
        "tuning_report.json",
        "/runs/1/iterations/10/max_tau",
    ),
    (
        "tune_shipped_tau_hf_10",
        "tuning_report.json",
        "/runs/0/iterations/10/tau_rms_above_200hz",
    ),
    (
        "tune_tuned_tau_hf_10",
        "tuning_report.json",
        "/runs/1/iterations/10/tau_rms_above_200hz",
    ),
    (
        "tune_tau_hf_0",
        "tuning_report.json",
        "/runs/1/iterations/0/tau_rms_above_200hz",
    ),
    ("bench_res_hz", "bench_identify.json", "/px/resonances_hz/0"),
    (
        "bench_antires_hz",
        "bench_identify.json",
        "/px/antiresonances_hz/0",
    ),
    (
        "bench_mode_hz",
        "bench_identify.json",
        "/unmodelled_modes_hz/0",
    ),
];

/// Every `NUMBER<!--n:KEY-->` of a text: (line, the number as written, KEY).
fn tags(md: &str) -> Vec<(usize, String, String)> {
    let mut out = Vec::new();
    for (i, line) in md.lines().enumerate() {
        let mut rest = line;
        let mut offset = 0;
        while let Some(p) = rest.find("<!--n:") {
            let before = &line[..offset + p];
            let num: String = before
                .chars()
                .rev()
                .take_while(|c| c.is_ascii_digit() || ".,e-+".contains(*c))
                .collect::<Vec<_>>()
                .into_iter()
                .rev()
                .collect();
            let after = &rest[p + 6..];
            let end = after.find("-->").unwrap_or(after.len());
            out.push((i + 1, num, after[..end].to_string()));
            offset += p + 6 + end;
            rest = &line[offset..];
        }
    }
    out
}

/// Whether `written` is `value` at the rounding it is written with (its
/// decimals, or its significant digits in e-notation; `,` groups thousands).
fn agrees(written: &str, value: f64) -> bool {
    let w = written.replace(',', "");
    let Ok(x) = w.parse::<f64>() else {
        return false;
    };
    let half_unit = if let Some((mant, exp)) = w.split_once('e') {
        let decimals = mant.split_once('.').map_or(0, |(_, d)| d.len()) as i32;
        0.5 * 10f64.powi(exp.parse::<i32>().unwrap() - decimals)
    } else {
        let decimals = w.split_once('.').map_or(0, |(_, d)| d.len()) as i32;
        0.5 * 10f64.powi(-decimals)
    };
    // A half unit of the last written digit, and the rounding of the
    // comparison itself.
    (x - value).abs() <= half_unit * (1.0 + 1e-9)
}

/// The findings of the number check of one text against `figures`.
fn check_numbers(name: &str, md: &str, figures: &BTreeMap<String, f64>) -> Vec<String> {
    tags(md)
        .into_iter()
        .filter_map(|(line, num, key)| match figures.get(&key) {
            None => Some(format!("{name}:{line}: no figure {key}")),
            Some(&v) if !agrees(&num, v) => Some(format!(
                "{name}:{line}: {num} tagged {key}, but the program gives {v}"
            )),
            _ => None,
        })
        .collect()
}

/// scripts/doc_figures.sh's figures by KEY, and the folder it wrote them to.
fn figures() -> (BTreeMap<String, f64>, tempfile::TempDir) {
    let d = sandbox();
    let (code, out) = bash(d.path(), "scripts/doc_figures.sh figures");
    assert_eq!(code, 0, "scripts/doc_figures.sh: {out}");
    let mut m = BTreeMap::new();
    for (key, file, pointer) in FIGURES {
        let text = std::fs::read_to_string(d.path().join("figures").join(file)).unwrap();
        let json: serde_json::Value = serde_json::from_str(&text).unwrap();
        let v = json
            .pointer(pointer)
            .and_then(serde_json::Value::as_f64)
            .unwrap_or_else(|| panic!("{file}{pointer}: no number"));
        m.insert(key.to_string(), v);
    }
    (m, d)
}

/// The findings for the ```text generated=FILE blocks of a text: each must
/// be FILE of `dir` line for line (trailing blanks do not count).
fn check_generated(name: &str, md: &str, dir: &Path) -> Vec<String> {
    let trimmed = |t: &str| -> Vec<String> {
        let mut v: Vec<String> = t.lines().map(|l| l.trim_end().to_string()).collect();
        while v.last().is_some_and(|l| l.is_empty()) {
            v.pop();
        }
        v
    };
    let mut e = Vec::new();
    for b in blocks(md) {
        let Some(file) = b
            .info
            .split_whitespace()
            .find_map(|w| w.strip_prefix("generated="))
        else {
            continue;
        };
        let Ok(text) = std::fs::read_to_string(dir.join(file)) else {
            e.push(format!(
                "{name}:{}: scripts/doc_figures.sh writes no {file}",
                b.line
            ));
            continue;
        };
        let (want, have) = (trimmed(&text), trimmed(&b.body));
        if want != have {
            e.push(format!(
                "{name}:{}: the block is not {file} as scripts/doc_figures.sh writes it:\n{}",
                b.line,
                want.join("\n")
            ));
        }
    }
    e
}

#[test]
fn quoted_numbers_are_the_programs() {
    let (figs, dir) = figures();
    let mut e = Vec::new();
    let (mut seen, mut generated) = (0, 0);
    for f in manual() {
        let md = std::fs::read_to_string(&f).unwrap();
        seen += tags(&md).len();
        e.extend(check_numbers(&f.display().to_string(), &md, &figs));
        generated += blocks(&md)
            .iter()
            .filter(|b| b.info.contains("generated="))
            .count();
        e.extend(check_generated(
            &f.display().to_string(),
            &md,
            &dir.path().join("figures"),
        ));
    }
    assert!(seen >= FIGURES.len(), "only {seen} tagged numbers");
    assert!(generated >= 1, "no generated block (the demo's Table 1)");
    assert!(e.is_empty(), "{}", e.join("\n"));
}

#[test]
fn a_wrong_number_fails_the_check() {
    let figs: BTreeMap<String, f64> = [("settle".to_string(), 691.0), ("bw".to_string(), 42.1304)]
        .into_iter()
        .collect();
    let right = "stationary beyond 691<!--n:settle--> samples, 42.13<!--n:bw--> Hz";
    assert!(check_numbers("t", right, &figs).is_empty());
    // The issue's stale figures: 890 (or 7152) samples, a rounding off by one.
    for wrong in [
        "stationary beyond 890<!--n:settle--> samples",
        "stationary beyond 7,152<!--n:settle--> samples",
        "a bandwidth of 42.14<!--n:bw--> Hz",
        "a bandwidth of 42.2<!--n:bw--> Hz",
        "a figure 3.1<!--n:unknown--> nobody computes",
    ] {
        assert_eq!(check_numbers("t", wrong, &figs).len(), 1, "{wrong}");
    }
    // Rounding as written: 42.1 and 42 are 42.13 at one and no decimal.
    assert!(agrees("42.1", 42.1304) && agrees("42", 42.1304) && !agrees("42.0", 42.1304));
    assert!(agrees("4.2e1", 42.1304) && !agrees("4.3e1", 42.1304));
    // An expected output line that the program does not print is found.
    assert_eq!(
        missing_lines("a\n...\nb c\n", "x\na\nb c  \n"),
        Vec::<String>::new()
    );
    assert_eq!(missing_lines("a 1\n", "a 2\n"), vec!["a 1".to_string()]);
}

/// A generated block that is not its file fails (the demo's Table 1 once
/// said 0.082 where the program gives 0.083); so does a text block with
/// figures and no mark, and a measured block that does not say how.
#[test]
fn a_stale_table_or_an_unmarked_figure_fails() {
    let d = tempfile::tempdir().unwrap();
    std::fs::write(d.path().join("t.txt"), "a  0.083\nb  1.0\n").unwrap();
    let block = |body: &str| format!("x\n\n```text generated=t.txt\n{body}```\n");
    assert!(check_generated("m", &block("a  0.083\nb  1.0   \n"), d.path()).is_empty());
    assert_eq!(
        check_generated("m", &block("a  0.082\nb  1.0\n"), d.path()).len(),
        1
    );
    assert_eq!(
        check_generated("m", &block("a  0.083\n"), d.path()).len(),
        1
    );
    let marks = |md: &str| {
        let mut e = Vec::new();
        for b in blocks(md) {
            errors_of_text_mark(Path::new("m"), md, &b, &mut e);
        }
        e
    };
    let measured =
        "On a 2-core machine, `scripts/bench.sh`:\n\n```text measured\nN 4000 0.01 s\n```\n";
    assert!(marks(measured).is_empty(), "{:?}", marks(measured));
    assert!(marks("a tree:\n\n```text\nrun/\n  ff.csv\n```\n").is_empty());
    for wrong in [
        "On a 2-core machine:\n\n```text measured\nN 4000 0.01 s\n```\n",
        "With `scripts/bench.sh`:\n\n```text measured\nN 4000 0.01 s\n```\n",
        "Ours:\n\n```text\nRMS 0.083 um\n```\n",
    ] {
        assert_eq!(marks(wrong).len(), 1, "{wrong}: {:?}", marks(wrong));
    }
}

// ---- Links ----

/// GitHub's anchor of a heading: lower case, punctuation but `-` and `_`
/// dropped, spaces to `-`.
fn slug(heading: &str) -> String {
    heading
        .trim()
        .to_lowercase()
        .chars()
        .filter(|c| c.is_alphanumeric() || *c == ' ' || *c == '-' || *c == '_')
        .map(|c| if c == ' ' { '-' } else { c })
        .collect()
}

fn anchors(md: &str) -> Vec<String> {
    let mut in_code = false;
    let mut out = Vec::new();
    for l in md.lines() {
        if l.starts_with("```") {
            in_code = !in_code;
        } else if !in_code && l.starts_with('#') {
            out.push(slug(l.trim_start_matches('#')));
        }
    }
    out
}

/// Every `[text](target)` outside code blocks: (line, target).
fn links(md: &str) -> Vec<(usize, String)> {
    let mut in_code = false;
    let mut out = Vec::new();
    for (i, l) in md.lines().enumerate() {
        if l.starts_with("```") {
            in_code = !in_code;
            continue;
        }
        if in_code {
            continue;
        }
        let mut rest = l;
        while let Some(p) = rest.find("](") {
            let after = &rest[p + 2..];
            let Some(end) = after.find(')') else { break };
            out.push((i + 1, after[..end].to_string()));
            rest = &after[end..];
        }
    }
    out
}

fn check_links(file: &Path) -> Vec<String> {
    let md = std::fs::read_to_string(file).unwrap();
    let mut e = Vec::new();
    for (line, target) in links(&md) {
        if target.contains("://") || target.starts_with("mailto:") {
            continue;
        }
        let (path, anchor) = target.split_once('#').unwrap_or((&target, ""));
        let dest = if path.is_empty() {
            file.to_path_buf()
        } else {
            file.parent().unwrap().join(path)
        };
        if !dest.exists() {
            e.push(format!("{}:{line}: {target}: no such file", file.display()));
            continue;
        }
        if !anchor.is_empty() {
            let text = std::fs::read_to_string(&dest).unwrap();
            if !anchors(&text).iter().any(|a| a == anchor) {
                e.push(format!(
                    "{}:{line}: {target}: no such section",
                    file.display()
                ));
            }
        }
    }
    e
}

#[test]
fn links_and_anchors_resolve() {
    let mut e = Vec::new();
    for f in manual() {
        e.extend(check_links(&f));
    }
    assert!(e.is_empty(), "{}", e.join("\n"));
    // The checker itself: a missing section is found.
    let d = tempfile::tempdir().unwrap();
    let f = d.path().join("a.md");
    std::fs::write(
        &f,
        "# Top\n## A `b`: c's\n[x](#a-b-cs) [y](#nothing) [z](b.md)\n",
    )
    .unwrap();
    assert_eq!(check_links(&f).len(), 2, "{:?}", check_links(&f));
}

#[test]
fn readme_is_short_with_contents() {
    let md = std::fs::read_to_string(root().join("README.md")).unwrap();
    assert!(md.lines().count() <= 400, "{} lines", md.lines().count());
    assert!(md.contains("## Contents"));
    // No internals on the user's path.
    for word in ["MILC_FAULT_AFTER_RENAMES", "journal", "milc::"] {
        assert!(!md.contains(word), "README mentions {word}");
    }
}
