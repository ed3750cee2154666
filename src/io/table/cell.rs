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
