//! The fast path and the two-thread split must read exactly what the
//! csv crate reads (values bit for bit, resolutions, line numbers, the
//! first error), on the text shapes that real files take.
use super::*;
use proptest::prelude::*;

/// Fields 3, 0 and 2 of 4 read as `a`, `b` and the gap column `g`.
fn columns() -> Columns<'static> {
    let names: Vec<String> = ["a", "b", "g"].iter().map(|s| s.to_string()).collect();
    Columns {
        path: Path::new("x.csv"),
        gap: names.iter().map(|n| n == "g").collect(),
        names,
        field_index: vec![3, 0, 2],
        n_fields: 4,
        body_start: 0,
        body_line: 2,
    }
}

fn plain(cols: &Columns, body: &[u8], line: usize) -> Option<Chunk> {
    let mut c = Chunk::new(cols.names.len(), 0, line);
    cols.parse_plain_into(&mut c, body).map(|_| c)
}

fn same(a: &Chunk, b: &Chunk) -> std::result::Result<(), TestCaseError> {
    prop_assert_eq!(a.data.len(), b.data.len());
    for (x, y) in a.data.iter().zip(&b.data) {
        let bits = |v: &Vec<f64>| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
        prop_assert_eq!(bits(x), bits(y));
    }
    prop_assert_eq!(a.rows, b.rows);
    prop_assert_eq!(&a.min_exp, &b.min_exp);
    prop_assert_eq!(a.first_line, b.first_line);
    prop_assert_eq!(&a.lines, &b.lines);
    prop_assert_eq!(a.next_line, b.next_line);
    Ok(())
}

/// A cell as recorders write it: ryu digits, fixed decimals, exponents,
/// integers, signs, zeros, surrounding blanks; and in the gap column an
/// empty cell.
fn cell() -> impl Strategy<Value = String> {
    prop_oneof![
        any::<f64>()
            .prop_filter("sane", |v| v.is_finite() && v.abs() <= 1e9)
            .prop_map(|v| ryu::Buffer::new().format_finite(v).to_string()),
        (-1e4f64..1e4, 0usize..8).prop_map(|(v, d)| format!("{v:.d$}")),
        (-9.99f64..9.99, -12i32..6).prop_map(|(m, e)| format!("{m:.3}e{e}")),
        (-1000i64..1000).prop_map(|v| v.to_string()),
        Just("0".to_string()),
        Just("-0.0".to_string()),
        (-100.0f64..100.0).prop_map(|v| format!("  {v}\t")),
    ]
}

/// A whole body: rows of 4 fields, line ends `\n` or `\r\n`, some blank
/// lines, with or without a final line end.
fn body() -> impl Strategy<Value = String> {
    (
        prop::collection::vec(
            (prop::collection::vec(cell(), 4), 0u8..10, any::<bool>()),
            1..60,
        ),
        any::<bool>(),
    )
        .prop_map(|(rows, last_end)| {
            let mut s = String::new();
            let n = rows.len();
            for (k, (cells, blank, crlf)) in rows.into_iter().enumerate() {
                let mut cells = cells;
                if blank == 1 {
                    cells[2] = String::new(); // the gap column's empty cell
                }
                s.push_str(&cells.join(","));
                let end = if crlf { "\r\n" } else { "\n" };
                if k + 1 < n || last_end {
                    s.push_str(end);
                }
                if blank == 0 && k + 1 < n {
                    s.push_str(end); // a blank line
                }
            }
            s
        })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(400))]

    #[test]
    fn fast_path_and_split_read_what_csv_reads(body in body(), line0 in 2usize..5) {
        let cols = columns();
        let reference = cols.parse_csv_rows(body.as_bytes(), line0).unwrap();
        let fast = plain(&cols, body.as_bytes(), line0);
        prop_assert!(fast.is_some(), "the fast path gave up on good text {body:?}");
        same(&fast.unwrap(), &reference)?;
        // Split at the middle whatever the size.
        let split = cols.parse_body(body.as_bytes(), line0, 0).unwrap();
        same(&split, &reference)?;
    }

    #[test]
    fn a_bad_cell_is_reported_where_csv_reports_it(
        body in body(), at in 0usize..10_000, bad in prop_oneof![
            Just("1.2.3"), Just("nan"), Just("inf"), Just("2e9"), Just("1,5"), Just("\"1\""),
            Just("12 mm"), Just("\r7"), Just("")
        ]
    ) {
        let cols = columns();
        // Replace one cell of the first column read (field 3 or 0).
        let mut rows: Vec<String> = body.split('\n').map(str::to_string).collect();
        let k = at % rows.len();
        if rows[k].trim().is_empty() {
            return Ok(());
        }
        let mut cells: Vec<String> = rows[k].split(',').map(str::to_string).collect();
        cells[0] = bad.to_string();
        rows[k] = cells.join(",");
        let text = rows.join("\n");
        let reference = cols.parse_csv_rows(text.as_bytes(), 2).map(|_| ()).map_err(|e| e.to_string());
        let split = cols.parse_body(text.as_bytes(), 2, 0).map(|_| ()).map_err(|e| e.to_string());
        let whole = cols.parse_rows(text.as_bytes(), 2, text.contains('"')).map(|_| ()).map_err(|e| e.to_string());
        prop_assert_eq!(&whole, &reference);
        prop_assert_eq!(&split, &reference);
    }
}

#[test]
fn a_bad_cell_after_blank_lines_names_its_own_line() {
    // Header on line 1, a row on 2, blank lines 3-4 (one CRLF), the bad
    // cell on line 5, field 4. The csv crate's own count says 3.
    let text = b"t,a,b,g\n0,0,0,0\n\n\r\n0,0,0,x\n";
    for quoted in [false, true] {
        let mut t = text.to_vec();
        if quoted {
            t.extend_from_slice(b"\"1\",2,3,4\n"); // forces the csv path
        }
        let e = parse_csv(&t, Path::new("x.csv"), &["t", "a", "b", "g"], &[]).unwrap_err();
        assert!(e.to_string().starts_with("x.csv:5:4:"), "{e}");
    }
}

/// A body of `rows` rows in the shapes of [`body`], deterministic.
fn big_text(rows: usize, bad_at: Option<usize>, header_end: &str) -> String {
    let mut s = format!("b,x,g,a{header_end}");
    let mut z: u64 = 0x2545F4914F6CDD1D;
    for k in 0..rows {
        z ^= z << 13;
        z ^= z >> 7;
        z ^= z << 17;
        let v = (z % 2_000_000) as f64 / 1000.0 - 1000.0;
        let a = if Some(k) == bad_at {
            "12 mm".to_string()
        } else {
            format!("{v:e}")
        };
        let g = if z % 7 == 0 {
            String::new()
        } else {
            format!("{:.4}", v / 3.0)
        };
        s.push_str(&format!("{},{},{g}, {a}", v / 7.0, k));
        s.push_str(if z % 3 == 0 { "\r\n" } else { "\n" });
        if z % 1001 == 0 {
            s.push('\n'); // a blank line now and then
        }
    }
    s
}

#[test]
fn a_large_file_read_in_blocks_reads_as_the_whole_text() {
    // 10 MB: two threads, several blocks each, above the streaming size.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("big.csv");
    let (req, opt, gaps) = (&["a", "b"][..], &["g", "none"][..], &["g"][..]);
    for header_end in ["\n", "\r\n"] {
        let text = big_text(300_000, None, header_end);
        assert!(text.len() as u64 > stream::STREAM_FROM);
        std::fs::write(&path, &text).unwrap();
        let streamed = stream::read(&path, req, opt, gaps).expect("read in blocks");
        let whole = parse_csv_with_gaps(text.as_bytes(), &path, req, opt, gaps).unwrap();
        assert_eq!(streamed.len(), 300_000);
        assert_eq!(streamed.len(), whole.len());
        for name in ["a", "b", "g"] {
            let bits = |t: &Table| t.col(name).iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert!(bits(&streamed) == bits(&whole), "column {name} differs");
            assert_eq!(streamed.quantum(name), whole.quantum(name));
        }
        for k in (0..300_000).step_by(997).chain([299_999]) {
            assert_eq!(streamed.line_of_row(k), whole.line_of_row(k), "row {k}");
        }
        // The blank lines are in the count: the last row is below line 300001.
        assert!(whole.line_of_row(299_999) > 300_001);
    }

    // A bad cell far down: the block reader gives up, the whole-file
    // reader names the cell, as it does for the text in memory.
    let text = big_text(300_000, Some(250_000), "\n");
    std::fs::write(&path, &text).unwrap();
    assert!(stream::read(&path, req, opt, gaps).is_none());
    let e = read_csv_with_gaps(&path, req, opt, gaps)
        .unwrap_err()
        .to_string();
    let want = parse_csv_with_gaps(text.as_bytes(), &path, req, opt, gaps)
        .unwrap_err()
        .to_string();
    assert_eq!(e, want);
    assert!(e.contains(":4: (a): expected a number"), "{e}");
}

/// Number-like text of every shape the one-pass reader meets or must
/// hand on: signs, leading zeros, up to 25 digits (past the 19 it keeps
/// and the 2^53 of the fast path), a lone or trailing `.`, exponents of
/// 0..6 digits with or without sign, and stray characters.
fn number_text() -> impl Strategy<Value = String> {
    let digits = |n: std::ops::Range<usize>| {
        prop::collection::vec(0u8..10, n).prop_map(|d| {
            d.into_iter()
                .map(|x| char::from(b'0' + x))
                .collect::<String>()
        })
    };
    (
        prop_oneof![Just(""), Just("-"), Just("+")],
        digits(0..26),
        prop_oneof![Just(""), Just(".")],
        digits(0..20),
        prop_oneof![Just(""), Just("e"), Just("E"), Just("e-"), Just("E+")],
        digits(0..7),
        prop_oneof![
            Just(""),
            Just(""),
            Just(""),
            Just("x"),
            Just("."),
            Just("e")
        ],
    )
        .prop_map(|(s, a, dot, b, e, x, junk)| format!("{s}{a}{dot}{b}{e}{x}{junk}"))
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(4000))]

    /// The one-pass number reader gives what `str::parse` and the
    /// separate resolution scan give, bit for bit, or refuses alike.
    #[test]
    fn parse_number_is_parse_and_quantum(text in number_text(), v in any::<f64>()) {
        let got = cell::parse_number(text.as_bytes());
        let want = parse_cell(text.as_bytes());
        prop_assert_eq!(got.map(|(v, q)| (v.to_bits(), q)), want.map(|(v, q)| (v.to_bits(), q)), "{:?}", text);
        // And the shortest round-trip digits milc writes.
        if v.is_finite() {
            let t = ryu::Buffer::new().format_finite(v).to_string();
            let got = cell::parse_number(t.as_bytes()).map(|(v, q)| (v.to_bits(), q));
            prop_assert_eq!(got, parse_cell(t.as_bytes()).map(|(v, q)| (v.to_bits(), q)), "{:?}", t);
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(20000))]

    /// The wide fast path (`m` past 2^53, up to 19 digits) gives
    /// `str::parse`'s bits: every double's 17-digit text, fixed and with an
    /// exponent, and 18-19-digit texts of signal-sized values (the
    /// decimals a recorder or a spreadsheet writes), over all bit patterns
    /// and over mm-sized magnitudes.
    #[test]
    fn wide_digits_read_as_parse_reads(bits in any::<u64>(), m in -1.0f64..1.0, e in -12i32..10, d in 15usize..19) {
        for v in [f64::from_bits(bits), m * 10f64.powi(e)] {
            if !v.is_finite() {
                continue;
            }
            for t in [format!("{v:.16e}"), format!("{v:.d$e}"), format!("{v:.d$}"), format!("{v:.17}")] {
                let got = cell::parse_number(t.as_bytes()).map(|(v, q)| (v.to_bits(), q));
                prop_assert_eq!(got, parse_cell(t.as_bytes()).map(|(v, q)| (v.to_bits(), q)), "{:?}", t);
            }
        }
    }
}

#[test]
fn wide_digits_round_ties_to_even() {
    // Exact halfway points between doubles past 2^53 (an integer, and
    // the same value with decimals and exponents, so that both the
    // multiply and the divide branch meet a tie), the bounds of the path
    // (19 digits, 10^-21, 10^19) and either side of them.
    let texts = [
        "9007199254740993",
        "9007199254740995",
        "-9007199254740993",
        "9007199254740993.0",
        "900719925474099.3e1",
        "90071992547409.93e2",
        "0.9007199254740993e16",
        "18014398509481987",
        "1801439850948198.7e1",
        "9999999999999999999",
        "9999999999999999999e-21",
        "9999999999999999999e-22",
        "12345678901234567e19",
        "12345678901234567e20",
        "0.000000000000000000001234567890123456789",
        "123456789.12345679",
        "0.30000000000000004",
        "2.2250738585072014e-308",
    ];
    for t in texts {
        let got = cell::parse_number(t.as_bytes()).map(|(v, q)| (v.to_bits(), q));
        assert_eq!(
            got,
            parse_cell(t.as_bytes()).map(|(v, q)| (v.to_bits(), q)),
            "{t}"
        );
    }
    // The 17 digits milc writes are read by the scan itself, not handed
    // on to `str::parse` (the cases above would pass either way).
    for t in [
        "0.30000000000000004",
        "123456789.12345679",
        "-0.0012345678901234567",
        "9007199254740993",
    ] {
        let (v, _, len) = cell::scan_decimal(t.as_bytes()).expect("a plain number");
        assert_eq!(len, t.len());
        assert_eq!(
            v.map(f64::to_bits),
            Some(t.parse::<f64>().unwrap().to_bits()),
            "{t}"
        );
    }
}

#[test]
fn text_quantum_from_its_text() {
    // The step a cell's text resolves, by its decimals and exponent.
    assert_eq!(text_quantum("0.1235"), 1e-4);
    assert_eq!(text_quantum("12"), 1.0);
    assert_eq!(text_quantum("1.5e-3"), 1e-4);
    assert_eq!(text_quantum(" -2.50E+2 "), 1.0);
}

/// The text milc writes for `v` through [`format::shortest`] (zmij within
/// the readers' bound, ryu beyond).
fn written(v: f64) -> String {
    format::shortest(&mut zmij::Buffer::new(), &mut ryu::Buffer::new(), v).to_string()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(20000))]

    /// The fast formatter writes ryu's text byte for byte (issue 21: the
    /// files stay byte-identical), over every finite double (all bit
    /// patterns, subnormals and both sides of the 1e9 bound included) and
    /// over the decimal sizes feed-drive signals take.
    #[test]
    fn written_text_is_ryus(bits in any::<u64>(), m in -1.0f64..1.0, e in -30i32..10) {
        for v in [f64::from_bits(bits), m * 10f64.powi(e)] {
            if v.is_finite() && v != 0.0 {
                prop_assert_eq!(written(v), ryu::Buffer::new().format_finite(v).to_string(), "{:e}", v);
            }
        }
    }
}

#[test]
fn written_text_is_ryus_at_the_edges() {
    // Where ryu changes form (fixed below 1e16 and from 1e-5, exponent
    // beyond), the readers' bound and the extremes of the doubles.
    let mut edges = vec![
        1e9,
        -1e9,
        1e9 + 1e-7,
        1e-5,
        9.999999999999999e-6,
        1e-4,
        0.1,
        1.0,
        123456789.12345679,
        5e-324,
        2.2250738585072014e-308,
        f64::MIN_POSITIVE,
        f64::MAX,
        1e15,
        1e16,
    ];
    edges.extend(edges.clone().iter().map(|v| -v));
    for v in edges {
        assert_eq!(written(v), ryu::Buffer::new().format_finite(v), "{v:e}");
    }
}
