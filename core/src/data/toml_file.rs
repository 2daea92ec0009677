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
    // Otherwise the span is the value at fault: the assignment it belongs to names the key
    // (its own line, or for an element of a multi-line array or an inline table in one, the
    // nearest line above that assigns a key).
    let line_of = |start: usize| {
        let from = text.get(..start)?.rfind('\n').map_or(0, |i| i + 1);
        let upto = text.get(from..)?.lines().next().unwrap_or("");
        let assigns = |l: &str| {
            let l = l.trim_start();
            l.starts_with(|c: char| c.is_ascii_alphanumeric() || c == '_' || c == '"' || c == '\'')
                && l.find('=').is_some_and(|eq| !l[..eq].contains(['[', '{', ',']))
        };
        if assigns(upto)
            || upto.trim_start().starts_with('[')
                && !upto.trim_start().starts_with("[[")
                && upto.trim_end().ends_with(']')
        {
            return Some(upto);
        }
        let above = text.get(..from)?;
        for l in above.lines().rev() {
            let t = l.trim();
            if t.starts_with('[') && t.ends_with(']') && !assigns(t) {
                break;
            }
            if assigns(l) {
                return Some(l);
            }
        }
        Some(upto)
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
    // A span that starts a line with `[...]` is a table (a missing field's); one after a
    // `key =` is an array value, not a header.
    let at_line_start = text
        .get(..span.start)
        .is_some_and(|before| before.rsplit('\n').next().is_some_and(|l| l.trim().is_empty()));
    let inside = text
        .get(span.start..span.end)
        .filter(|_| at_line_start)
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

    #[derive(Debug, serde::Deserialize)]
    #[allow(dead_code)]
    struct Net {
        hidden: Vec<usize>,
        lights: Vec<Light>,
    }

    #[derive(Debug, serde::Deserialize)]
    #[allow(dead_code)]
    struct Light {
        intensity: f64,
    }

    /// An element of a multi-line array, or a field of an inline table inside one, is named
    /// by its array's key, not by its line's text (`-16,`, `{ direction`).
    #[test]
    fn a_bad_element_of_a_multi_line_array_names_the_array() {
        let key = |text: &str| toml_error_key(text, &toml::from_str::<Net>(text).unwrap_err());
        assert_eq!(key("hidden = [\n  16,\n  -16,\n]\nlights = []\n"), "hidden");
        assert_eq!(
            key("hidden = [16]\nlights = [\n  { intensity = \"x\" },\n]\n"),
            "lights"
        );
        assert_eq!(
            key("[net]\nhidden = [\n  -1,\n]\n").split('.').next_back(),
            Some("hidden")
        );
        // An array where a number belongs is named by its key, not read as a [table].
        assert_eq!(key("hidden = [1, [2]]\nlights = []\n"), "hidden");
    }
}
