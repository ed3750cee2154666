//! One cell's text: its number, the resolution its digits give, and how
//! it is quoted in a message.

/// A cell's text cut to a readable length for a message (a 5 MB cell is
/// not echoed whole).
pub(super) fn shorten(s: &str) -> String {
    const MAX: usize = 40;
    if s.chars().count() <= MAX {
        s.to_string()
    } else {
        let head: String = s.chars().take(MAX).collect();
        format!("{head}... ({} characters)", s.chars().count())
    }
}

/// A number's value and the exponent `q` of its text's resolution `10^q`
/// ([`text_quantum`]) from a trimmed cell, in one look at its bytes; `None`
/// when it is not a number.
pub(super) fn parse_cell(field: &[u8]) -> Option<(f64, i32)> {
    let v = std::str::from_utf8(field).ok()?.parse::<f64>().ok()?;
    Some((v, quantum_exp(field)))
}

/// The powers of ten that are exact in `f64`: `10^k = 2^k 5^k` with
/// `5^k < 2^53` for `k <= 22`.
const POW10: [f64; 23] = [
    1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11, 1e12, 1e13, 1e14, 1e15, 1e16,
    1e17, 1e18, 1e19, 1e20, 1e21, 1e22,
];

/// [`parse_cell`] in one pass over the cell for the plain decimal text
/// recorders and milc write (`[+-]digits[.digits][e[+-]digits]`): the
/// digits, the decimals and the exponent are read once, giving the
/// resolution exponent `q` at no extra cost, and the value itself when the
/// digits form an integer `m <= 2^53` and `|q| <= 22`: then `m` and `10^|q|`
/// are exact and one multiplication or division rounds correctly (Clinger's
/// fast path; W. D. Clinger, "How to read floating point numbers
/// accurately", PLDI 1990), the very bits `str::parse` gives; up to 19
/// digits (the 17 milc writes) by one division checked in integers
/// ([`exact_wide`]).
/// Other values (20 digits or more, tiny exponents) are parsed by
/// `str::parse`; any other text takes [`parse_cell`] whole. Issue 21: the cell scan, the separate
/// resolution scan and the parse's own scan were a third of a 1e6-sample
/// `learn`.
pub(super) fn parse_number(s: &[u8]) -> Option<(f64, i32)> {
    match scan_decimal(s) {
        Some((v, q, len)) if len == s.len() => Some((value_of(v, &s[..len])?, q)),
        _ => parse_cell(s),
    }
}

/// A number that fills a cell at the start of `rest` (a row's remaining
/// text): its value, resolution exponent and the offset of the `,` or
/// `\n` that ends the cell (or of the text's end), when the plain grammar
/// reads it and that separator, `\r\n` or the text's end follows it
/// directly. `None` otherwise (blanks, a bad cell, a lone `\r`): the caller
/// then cuts the cell at its separator and reads it whole.
pub(super) fn read_number(rest: &[u8]) -> Option<(f64, i32, usize)> {
    let (v, q, len) = scan_decimal(rest)?;
    let sep = match rest.get(len) {
        None | Some(b',') | Some(b'\n') => len,
        Some(b'\r') if rest.get(len + 1) == Some(&b'\n') => len + 1,
        _ => return None,
    };
    Some((value_of(v, &rest[..len])?, q, sep))
}

/// The value [`scan_decimal`] gave, or when it left it to `str::parse`,
/// that of `text` (the bytes it scanned).
pub(super) fn value_of(v: Option<f64>, text: &[u8]) -> Option<f64> {
    match v {
        Some(v) => Some(v),
        // SAFETY: `scan_decimal` accepted only ASCII digits, signs, `.`, `e`.
        None => unsafe { std::str::from_utf8_unchecked(text) }.parse().ok(),
    }
}

/// The plain decimal grammar of [`parse_number`] at the start of `s`:
/// `None` when `s` does not start with it; else the resolution exponent
/// `q`, on the fast path the value, and the length of the number's text
/// (the caller checks what follows it).
pub(super) fn scan_decimal(s: &[u8]) -> Option<(Option<f64>, i32, usize)> {
    let n = s.len();
    let mut i = 0;
    let neg = match s.first() {
        Some(b'-') => {
            i = 1;
            true
        }
        Some(b'+') => {
            i = 1;
            false
        }
        _ => false,
    };
    // The significant digits (after leading zeros), the first 19 in `m`.
    let (mut m, mut nd, mut any) = (0u64, 0u32, false);
    macro_rules! digit {
        ($d:expr) => {{
            let d = $d;
            any = true;
            if m != 0 || d != 0 {
                nd += 1;
                if nd <= 19 {
                    m = m * 10 + u64::from(d);
                }
            }
        }};
    }
    while i < n && s[i].is_ascii_digit() {
        digit!(s[i] - b'0');
        i += 1;
    }
    let mut decimals = 0i32;
    if i < n && s[i] == b'.' {
        i += 1;
        while i < n && s[i].is_ascii_digit() {
            // Eight digits at a time once past the leading zeros, while
            // they fit in the 19 that `m` holds.
            if m != 0 && nd <= 11 && i + 8 <= n {
                let v = u64::from_le_bytes(s[i..i + 8].try_into().expect("8 bytes"));
                if eight_digits(v) {
                    m = m * 100_000_000 + eight_digits_value(v);
                    nd += 8;
                    decimals = decimals.checked_add(8)?;
                    i += 8;
                    continue;
                }
            }
            digit!(s[i] - b'0');
            decimals = decimals.checked_add(1)?;
            i += 1;
        }
    }
    if !any {
        return None;
    }
    let mut exp = 0i32;
    if i < n && (s[i] == b'e' || s[i] == b'E') {
        i += 1;
        let eneg = match s.get(i) {
            Some(b'-') => {
                i += 1;
                true
            }
            Some(b'+') => {
                i += 1;
                false
            }
            _ => false,
        };
        let start = i;
        while i < n && s[i].is_ascii_digit() && i - start < 5 {
            exp = exp * 10 + i32::from(s[i] - b'0');
            i += 1;
        }
        if i == start {
            return None;
        }
        if eneg {
            exp = -exp;
        }
    }
    let q = exp.saturating_sub(decimals);
    if nd <= 19 && m <= 1u64 << 53 && (m == 0 || (-22..=22).contains(&q)) {
        let v = if m == 0 {
            0.0
        } else if q >= 0 {
            m as f64 * POW10[q as usize]
        } else {
            m as f64 / POW10[(-q) as usize]
        };
        return Some((Some(if neg { -v } else { v }), q, i));
    }
    if nd <= 19 {
        if let Some(v) = exact_wide(m, q) {
            return Some((Some(if neg { -v } else { v }), q, i));
        }
    }
    Some((None, q, i))
}

/// `m 10^q` correctly rounded for an integer `m` past Clinger's `2^53`
/// (up to 19 digits, `m < 2^64`) and `-22 <= q <= 19`, or `None` (then
/// `str::parse` reads the text). Issue 21: milc writes every digit of a
/// double, and 37 % of a written trial's cells have 17 significant
/// digits, which `str::parse` read again from their text.
///
/// For `q >= 0`, `m 10^q < 2^64 10^19 < 2^128` is exact and the cast to
/// `f64` rounds to nearest, ties to even (the Rust reference's rule for
/// integer-to-float casts). For `q = -k < 0`, `(m as f64) / 10^k` rounds
/// twice, so it is within two units in the last place; [`nearest_side`]
/// then decides exactly, in integers, whether it or its neighbour is the
/// double nearest `m / 10^k` (the check of the candidate in D. Lemire,
/// "Number parsing at a gigabyte per second", 2021, done by
/// multiplication instead of a table). A tie, a binade's edge or a
/// candidate two units off is left to `str::parse`.
fn exact_wide(m: u64, q: i32) -> Option<f64> {
    if q >= 0 {
        let p = 10u128.checked_pow(u32::try_from(q).ok().filter(|&q| q <= 19)?)?;
        return Some((u128::from(m) * p) as f64);
    }
    let k = q.unsigned_abs() as usize;
    if k > 22 || m == 0 {
        return None;
    }
    let d = 10u128.pow(k as u32);
    let a = m as f64 / POW10[k];
    match nearest_side(a, m, d)? {
        0 => Some(a),
        side => {
            let b = f64::from_bits(a.to_bits().wrapping_add_signed(side.into()));
            (nearest_side(b, m, d)? == 0).then_some(b)
        }
    }
}

/// Where `m / d` lies against the normal double `a = M 2^e` (`M` of 53
/// bits): 0 strictly inside `a`'s rounding interval
/// `((2M - 1) 2^(e-1), (2M + 1) 2^(e-1))`, so that `a` is its nearest
/// double; -1 at or below it, 1 at or above it; `None` when `a` is
/// subnormal or `M = 2^52` (the interval below a power of two is half as
/// wide). Multiplied out by `d 2^(1-e)` every side is an integer below
/// `2^128` (`(2M + 1) d < 2^54 10^22`, and `m / d` is within a few units
/// of `a`).
fn nearest_side(a: f64, m: u64, d: u128) -> Option<i8> {
    let bits = a.to_bits();
    let biased = ((bits >> 52) & 0x7ff) as i32;
    let mant = bits & ((1u64 << 52) - 1);
    if biased == 0 || biased == 0x7ff || mant == 0 {
        return None;
    }
    let mant = mant | (1u64 << 52);
    let (lo, hi) = (u128::from(2 * mant - 1) * d, u128::from(2 * mant + 1) * d);
    // e - 1 with a = mant 2^e, e = biased - 1075.
    let sh = biased - 1076;
    let (lo, hi, x) = if sh >= 0 {
        (lo << sh, hi << sh, u128::from(m))
    } else {
        (lo, hi, u128::from(m) << (-sh))
    };
    Some(if x <= lo {
        -1
    } else if x >= hi {
        1
    } else {
        0
    })
}

/// Whether the 8 bytes of `v` (little-endian) are all ASCII digits (the
/// SWAR test of D. Lemire's fast_float: each byte minus `'0'` and plus
/// `0x46` stays below 0x80 only for `'0'..='9'`).
fn eight_digits(v: u64) -> bool {
    let a = v.wrapping_add(0x4646_4646_4646_4646);
    let b = v.wrapping_sub(0x3030_3030_3030_3030);
    (a | b) & 0x8080_8080_8080_8080 == 0
}

/// The value of 8 ASCII digits in `v` (little-endian: the first digit in
/// the lowest byte), by pairing digits, then pairs, then quadruples.
fn eight_digits_value(v: u64) -> u64 {
    const MASK: u64 = 0x0000_00FF_0000_00FF;
    const MUL1: u64 = 0x000F_4240_0000_0064; // 100 + (1_000_000 << 32)
    const MUL2: u64 = 0x0000_2710_0000_0001; // 1 + (10_000 << 32)
    let v = v.wrapping_sub(0x3030_3030_3030_3030);
    let v = v.wrapping_mul(10).wrapping_add(v >> 8);
    (v & MASK)
        .wrapping_mul(MUL1)
        .wrapping_add(((v >> 16) & MASK).wrapping_mul(MUL2))
        >> 32
}

/// A cell without the blanks a csv reader keeps in it (space, tab, form
/// feed): `\r` and `\n` end rows and never stand in a cell.
pub(super) fn trim_blanks(cell: &[u8]) -> &[u8] {
    let blank = |b: &u8| matches!(b, b' ' | b'\t' | b'\x0c');
    let a = cell.iter().position(|b| !blank(b)).unwrap_or(cell.len());
    let z = cell.iter().rposition(|b| !blank(b)).map_or(a, |z| z + 1);
    &cell[a..z]
}

/// The exponent `q` of [`text_quantum`]'s `10^q` for trimmed text.
pub(super) fn quantum_exp(s: &[u8]) -> i32 {
    let (mant, exp) = match s.iter().position(|&b| b == b'e' || b == b'E') {
        Some(i) => (
            &s[..i],
            std::str::from_utf8(&s[i + 1..])
                .ok()
                .and_then(|e| e.parse::<i32>().ok())
                .unwrap_or(0),
        ),
        None => (s, 0),
    };
    let decimals = mant
        .iter()
        .position(|&b| b == b'.')
        .map_or(0, |i| mant.len() - i - 1) as i32;
    exp.saturating_sub(decimals)
}

/// The step a number's text resolves: `10^-d` for `d` decimals (with an
/// exponent, `10^(e-d)`), 1 for an integer. `"0.1235"` -> 1e-4, `"12"` -> 1,
/// `"1.5e-3"` -> 1e-4. Used to allow a recording the precision it was
/// written with (a trace in counts, a trial rounded to 0.1 um).
pub fn text_quantum(s: &str) -> f64 {
    10f64.powi(quantum_exp(s.trim().as_bytes()))
}
