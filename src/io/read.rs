//! Reading an input file: a folder, a missing file and a non-UTF-8 byte are
//! the user's input (exit status 2, with the file and, for a bad byte, its
//! line and column), not a failure at run time (issue 15).

use std::path::Path;

use crate::error::{Error, Result};

/// The bytes of an input file.
pub fn read_input(path: &Path) -> Result<Vec<u8>> {
    if path.is_dir() {
        return Err(Error::Usage(format!(
            "{}: is a folder; a file was expected here",
            path.display()
        )));
    }
    std::fs::read(path).map_err(|e| Error::io(path, e))
}

/// The text of an input file (TOML, JSON): UTF-8, or an input error at
/// the line and column (1-based, in characters) of the first bad byte.
pub fn read_text(path: &Path) -> Result<String> {
    let bytes = read_input(path)?;
    String::from_utf8(bytes).map_err(|e| {
        let good = &e.as_bytes()[..e.utf8_error().valid_up_to()];
        let bad = e.as_bytes()[good.len()];
        // `good` is valid UTF-8 by construction.
        let text = std::str::from_utf8(good).unwrap_or("");
        let line = text.matches('\n').count() + 1;
        let col = text.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
        Error::input(
            path,
            line,
            col,
            format!("byte 0x{bad:02x} is not UTF-8 text; save the file as UTF-8"),
        )
    })
}
