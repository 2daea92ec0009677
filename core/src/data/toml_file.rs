//! TOML files read into typed configs: a parse error names the file and the key at fault
//! (`demos.count`, `train.sacgmm.sac.actor_lr`), not a byte range.
use std::path::Path;

use serde::de::DeserializeOwned;

use crate::error::{Error, Result};

/// Reads `path` and parses it as `T`; errors name the file and the key.
pub fn load_toml<T: DeserializeOwned>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    toml::from_str(&text).map_err(|e| Error::invalid(path, toml_error_key(&text, &e), e.message()))
}

/// The dotted key a TOML error points at, from its span.
pub fn toml_error_key(text: &str, e: &toml::de::Error) -> String {
    let msg = e.message();
    // serde's messages name the offending field: "missing field `x`", "unknown field `x`".
    for marker in ["missing field `", "unknown field `", "duplicate field `"] {
        if let Some(rest) = msg.split(marker).nth(1) {
            if let Some(name) = rest.split('`').next() {
                return with_table(text, e, name);
            }
        }
    }
    // Otherwise the span is the value at fault: its line names the key.
    let line_of = |start: usize| {
        let from = text.get(..start)?.rfind('\n').map_or(0, |i| i + 1);
        text.get(from..)?.lines().next()
    };
    match e.span().and_then(|s| line_of(s.start)) {
        Some(line) => {
            let key = line
                .split('=')
                .next()
                .unwrap_or(line)
                .trim()
                .trim_matches(|c| c == '[' || c == ']');
            with_table(text, e, key)
        }
        None => "(file)".into(),
    }
}

/// Prefixes `key` with the [table] the error's span lies in (or starts with: a missing
/// field's span is its whole table).
fn with_table(text: &str, e: &toml::de::Error, key: &str) -> String {
    let Some(span) = e.span() else { return key.to_string() };
    let header = |l: &str| {
        let l = l.trim();
        (l.starts_with('[') && l.ends_with(']')).then(|| l.trim_matches(|c| c == '[' || c == ']').to_string())
    };
    let inside = text
        .get(span.start..span.end)
        .and_then(|t| t.lines().next())
        .and_then(header);
    let table = inside.or_else(|| text.get(..span.start).unwrap_or("").lines().rev().find_map(header));
    match table {
        Some(t) if t != key && !key.starts_with(&format!("{t}.")) => format!("{t}.{key}"),
        _ => key.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, serde::Deserialize)]
    #[allow(dead_code)]
    struct Cfg {
        skill: String,
        demos: Demos,
    }

    #[derive(Debug, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct Demos {
        count: usize,
        speed: f64,
    }

    fn key_of(text: &str) -> String {
        let e = toml::from_str::<Cfg>(text).unwrap_err();
        toml_error_key(text, &e)
    }

    #[test]
    fn a_parse_error_names_the_dotted_key_not_a_byte_range() {
        assert_eq!(
            key_of("skill = \"a\"\n[demos]\ncount = 3\nspeed = \"fast\"\n"),
            "demos.speed"
        );
        assert_eq!(key_of("skill = 4\n[demos]\ncount = 3\nspeed = 1.0\n"), "skill");
        assert_eq!(key_of("skill = \"a\"\n[demos]\ncount = 3\n"), "demos.speed");
        assert_eq!(
            key_of("skill = \"a\"\n[demos]\ncount = 3\nspeed = 1.0\npace = 2\n"),
            "demos.pace"
        );
    }
}
