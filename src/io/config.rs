//! TOML text in: parse into any serde type with errors at `file:line:column`,
//! and place a configuration error at the line of its key.
//!
//! This module knows no domain: the sections of the axis configuration are
//! owned by their domains (`plant`, `ilc`, `sim`) and composed in
//! `crate::config`.

use std::path::Path;

use serde::de::DeserializeOwned;

use crate::error::{Error, Result};

/// Read a TOML file into `T` (a BOM is skipped); returns the value and the
/// text, so that later checks can point at the line of a key
/// ([`with_line`]).
pub fn read_toml<T: DeserializeOwned>(path: &Path) -> Result<(T, String)> {
    let text = super::read::read_text(path)?;
    let v = parse_toml(&text, path)?;
    Ok((v, text))
}

/// Parse TOML text into `T`; `path` is only used in messages.
pub fn parse_toml<T: DeserializeOwned>(text: &str, path: &Path) -> Result<T> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    toml::from_str(text).map_err(|e| toml_error(path, text, &e))
}

/// A configuration error at a key, given the line and column of that key in
/// `text` when it can be found (the key is still named in the message).
/// Other errors pass unchanged.
pub fn with_line(e: Error, text: &str) -> Error {
    match e {
        Error::Config { path, key, msg } => match locate_key(text, &key) {
            Some((line, column)) => Error::input(&path, line, column, format!("[{key}]: {msg}")),
            None => Error::Config { path, key, msg },
        },
        other => other,
    }
}

/// 1-based line and column of `section.key` (or of the `[section]` header)
/// in TOML text written in the usual one-key-a-line form.
pub fn locate_key(text: &str, key: &str) -> Option<(usize, usize)> {
    let (section, leaf) = match key.split_once('.') {
        Some((s, k)) => (s, Some(k)),
        None => (key, None),
    };
    let mut in_section = false;
    let mut header = None;
    for (i, raw) in text.lines().enumerate() {
        let line = raw.trim_start_matches('\u{feff}').trim();
        if let Some(rest) = line.strip_prefix('[') {
            let name = rest.split(']').next().unwrap_or("").trim();
            in_section = name == section;
            if in_section && header.is_none() {
                header = Some((i + 1, 1));
                if leaf.is_none() {
                    return header;
                }
            }
            continue;
        }
        if let (true, Some(leaf)) = (in_section, leaf) {
            let name = line.split('=').next().unwrap_or("").trim();
            if line.contains('=') && name == leaf {
                let col = raw.find(leaf).map_or(1, |c| c + 1);
                return Some((i + 1, col));
            }
        }
    }
    header
}

/// Turn a TOML error into an input error at its line and column.
pub fn toml_error(path: &Path, text: &str, e: &toml::de::Error) -> Error {
    let (line, column) = match e.span() {
        Some(span) => line_col(text, span.start),
        None => (0, 0),
    };
    let msg = e.message().trim().to_string();
    let hint = if msg.contains("unknown field") {
        "; check the spelling (configs/axis_x.toml lists every key)"
    } else if msg.contains("missing field") {
        "; add it (configs/axis_x.toml shows every section and key)"
    } else if msg.contains("untagged enum Weight") {
        "; a weight is a number or a list of two numbers, e.g. ws = 20.0 or ws = [20.0, 1.0]"
    } else if msg.contains("duplicate key") {
        "; give each key (and each [section]) once"
    } else if msg.contains("invalid type") || msg.contains("expected") {
        "; see configs/axis_x.toml for the expected form"
    } else {
        ""
    };
    Error::input(path, line, column, format!("{msg}{hint}"))
}

/// 1-based line and column of a byte offset.
pub fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let offset = offset.min(text.len());
    let before = &text[..offset];
    let line = before.matches('\n').count() + 1;
    let col = before.rsplit('\n').next().map_or(0, |s| s.chars().count()) + 1;
    (line, col)
}
