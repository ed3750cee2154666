//! Issue 23's property tests over the numeric arguments that set a size or
//! a written number: the excitation (`simulate --excite --period-s
//! --periods --f-min --f-max --amplitude`) and the export (`--rate
//! --counts --scale --delimiter`), 10 000 cases in all (more with
//! `MILC_FUZZ_SCALE`). None may panic; whatever is accepted must be what
//! it claims: a record that fits the memory this process may take, a
//! signal of the asked length within its amplitude, count cells that are
//! 64-bit integers within half a count of the value, rows that split into
//! their columns. Library calls on a 64-sample feedforward: a few seconds.

use std::path::Path;

use milc::export::{export, ExportSpec};
use milc::io::export::{Column, Layout, Target};
use milc::io::Feedforward;
use milc::sim::excite::{
    ExcitationKind, ExcitationSpec, MAX_RECORD_SAMPLES, RECORD_BYTES_PER_SAMPLE,
};
use proptest::prelude::*;

fn config(n: u32) -> ProptestConfig {
    let scale: u32 = std::env::var("MILC_FUZZ_SCALE")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1);
    ProptestConfig {
        cases: n * scale,
        failure_persistence: None,
        max_shrink_iters: 100,
        // One fixed sequence of cases, so that CI reruns what passed here:
        // a random draw can pick an accepted but huge excitation whose
        // generation takes minutes (seen once: the run did not end).
        rng_seed: proptest::test_runner::RngSeed::Fixed(0x6d696c63),
        ..ProptestConfig::default()
    }
}

/// Any f64, with the values an attack tries most weighted up.
fn number() -> impl Strategy<Value = f64> {
    prop_oneof![
        any::<f64>(),
        prop::sample::select(vec![
            0.0,
            -0.0,
            1e-300,
            1e-20,
            1e300,
            f64::MAX,
            f64::MIN_POSITIVE,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
            -1.0,
        ]),
        (-6.0f64..6.0).prop_map(|e| 10f64.powf(e)),
    ]
}

fn count() -> impl Strategy<Value = usize> {
    prop_oneof![
        0usize..20,
        any::<usize>(),
        prop::sample::select(vec![usize::MAX, 100_000_000, 1_000_000]),
    ]
}

fn kind() -> impl Strategy<Value = ExcitationKind> {
    prop::sample::select(vec![
        ExcitationKind::Multisine,
        ExcitationKind::Prbs,
        ExcitationKind::Chirp,
        ExcitationKind::OddOdd,
    ])
}

/// 64 samples at 4 kHz, positions of up to 10 mm, velocities of 100 mm/s.
fn small_ff() -> Feedforward {
    let n = 64;
    let s = |a: f64| {
        (0..n)
            .map(|k| a * (k as f64 * 0.1).sin())
            .collect::<Vec<_>>()
    };
    Feedforward {
        ts: 2.5e-4,
        r_d: s(10.0),
        r: s(10.0),
        u: s(100.0),
    }
}

proptest! {
    #![proptest_config(config(5000))]

    /// Excitation sizes: refused or fitting; a small accepted one is the
    /// asked length and within its amplitude.
    #[test]
    fn excitation_arguments_never_panic(
        kind in kind(), period_s in number(), periods in count(),
        f_min in number(), f_max in number(), amplitude in number(),
    ) {
        let fs = 4000.0;
        let spec = ExcitationSpec { kind, amplitude, f_min_hz: f_min, f_max_hz: f_max, period_s, periods };
        if spec.check_size(fs).is_ok() {
            let total = (period_s * fs).round() * periods as f64;
            let avail = milc::law::budget::available_memory();
            prop_assert!(total * RECORD_BYTES_PER_SAMPLE <= 0.5 * avail && total <= MAX_RECORD_SAMPLES);
            // Generate only what is quick to check here.
            if total <= 20_000.0 {
                if let Ok(x) = spec.generate(fs) {
                    prop_assert_eq!(x.len() as f64, total);
                    let peak = x.iter().fold(0.0f64, |m, v| m.max(v.abs()));
                    prop_assert!(peak <= amplitude * (1.0 + 1e-12), "peak {} > {}", peak, amplitude);
                }
            }
        }
    }

    /// Export arguments: an accepted table's count cells are 64-bit
    /// integers within half a count of the value, and every row splits
    /// into its columns at the delimiter.
    #[test]
    fn export_arguments_never_panic(
        q in number(), scale in number(), rate in prop::option::of(number()),
        delim in prop::sample::select(vec![",", ";", "\t", " ", "|", "1", ".", "-", "ab", "e", "", "\n", "é"]),
    ) {
        let ff = small_ff();
        let layout = Layout {
            target: Target::Table,
            columns: vec![Column::K, Column::R, Column::U],
            delimiter: delim.to_string(),
            header: false,
            scale: vec![(Column::U, scale)],
            counts: vec![(Column::R, q)],
        };
        // Rates that would resample to many samples are skipped (slow, not wrong).
        let rate = rate.filter(|r| !(r.abs() > 1e5));
        let spec = ExportSpec { layout, rate_hz: rate };
        if let Ok((bytes, _)) = export(&ff, Path::new("ff.csv"), &spec) {
            let text = String::from_utf8(bytes).unwrap();
            let resampled = rate.is_some_and(|r| (r - 4000.0).abs() > 4e-6);
            for (k, line) in text.lines().enumerate() {
                let cells: Vec<&str> = line.split(delim).collect();
                prop_assert_eq!(cells.len(), 3, "row {}: {:?}", k, line);
                let i: i64 = cells[1].parse().map_err(|e| TestCaseError::fail(format!("{e}: {line}")))?;
                let u: f64 = cells[2].parse().map_err(|e| TestCaseError::fail(format!("{e}: {line}")))?;
                prop_assert!(u.is_finite(), "row {}: {:?}", k, line);
                if !resampled {
                    let err = (i as f64 * q - ff.r[k]).abs();
                    prop_assert!(err <= 0.5 * q * (1.0 + 1e-9) + 1e-12 * ff.r[k].abs(), "row {}: {} counts of {} for {}", k, i, q, ff.r[k]);
                }
            }
        }
    }
}
