//! YAML reading shared by the Kalibr and EuRoC readers: OpenCV's `%YAML:1.0` directive, errors with
//! file, line and the nearest key.

use crate::{CalibError, Ctx};
use serde::de::DeserializeOwned;
use serde_saphyr::Spanned;
use std::path::Path;

/// An optional field with its source location.
pub(crate) type Field<T> = Option<Spanned<T>>;

/// Blanks out OpenCV's `%YAML:1.0` directive (strict YAML parsers reject it), keeping every line
/// and column where it was so that error positions still match the file.
pub(crate) fn strip_opencv_directive(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut seen_content = false;
    for line in text.split_inclusive('\n') {
        let t = line.trim_start();
        if !seen_content && t.starts_with("%YAML") {
            let body = line.trim_end_matches(['\n', '\r']);
            let directive_len = body.find('#').unwrap_or(body.len());
            out.extend(std::iter::repeat_n(' ', directive_len));
            out.push_str(&line[directive_len..]);
            continue;
        }
        if !t.is_empty() && !t.starts_with('#') {
            seen_content = true;
        }
        out.push_str(line);
    }
    out
}

/// The key of the nearest `key:` line at or above `line` (1-based), for error messages.
fn key_near(text: &str, line: usize) -> Option<String> {
    let lines: Vec<&str> = text.lines().collect();
    let start = line.min(lines.len());
    (0..start).rev().find_map(|i| {
        let t = lines[i].trim_start().trim_start_matches("- ");
        let (k, _) = t.split_once(':')?;
        let k = k.trim();
        (!k.is_empty() && !k.starts_with('#') && !k.contains(['[', ']', ',', ' ']))
            .then(|| k.to_string())
    })
}

/// Parses a YAML file into `T`; syntax and type errors carry file, line, column and nearest key.
pub(crate) fn parse<T: DeserializeOwned>(path: &Path, text: &str) -> Result<T, CalibError> {
    let clean = strip_opencv_directive(text);
    serde_saphyr::from_str(&clean).map_err(|e| {
        let loc = e.location();
        let line = loc.map(|l| l.line() as usize).filter(|l| *l > 0);
        let column = loc.map(|l| l.column() as usize).filter(|c| *c > 0);
        let full = e.to_string();
        let first = full.lines().next().unwrap_or("").trim();
        let first = first.strip_prefix("error:").unwrap_or(first).trim();
        // Drop saphyr's own "line L column C:" prefix, we print the position ourselves.
        let msg = match first.split_once(": ") {
            Some((pre, rest)) if pre.starts_with("line ") => rest.to_string(),
            _ => first.to_string(),
        };
        CalibError::Malformed {
            file: path.to_path_buf(),
            format: "YAML",
            line,
            column,
            field: line.and_then(|l| key_near(&clean, l)).map(crate::one_line),
            msg: crate::one_line(msg),
        }
    })
}

/// Line of a spanned value (None if unknown).
pub(crate) fn line_of<T>(s: &Spanned<T>) -> Option<usize> {
    let l = s.referenced.line() as usize;
    (l > 0).then_some(l)
}

/// `prefix.name`, or `name` at the top level.
pub(crate) fn join(prefix: &str, name: &str) -> String {
    if prefix.is_empty() {
        name.to_string()
    } else {
        format!("{prefix}.{name}")
    }
}

/// A required field: its value and context, or a `MissingField` error naming `prefix.name`.
pub(crate) fn req<'a, T: Clone>(
    file: &'a Path,
    prefix: &str,
    name: &str,
    parent_line: Option<usize>,
    f: &Field<T>,
) -> Result<(T, Ctx<'a>), CalibError> {
    let field = join(prefix, name);
    match f {
        Some(s) => Ok((
            s.value.clone(),
            Ctx {
                file,
                field,
                line: line_of(s),
            },
        )),
        None => Err(CalibError::MissingField {
            file: file.to_path_buf(),
            field,
            line: parent_line,
        }),
    }
}

/// An optional field with its context.
pub(crate) fn opt<'a, T: Clone>(
    file: &'a Path,
    prefix: &str,
    name: &str,
    f: &Field<T>,
) -> Option<(T, Ctx<'a>)> {
    f.as_ref().map(|s| {
        (
            s.value.clone(),
            Ctx {
                file,
                field: join(prefix, name),
                line: line_of(s),
            },
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn directive_is_blanked_in_place() {
        let t = "%YAML:1.0 # comment\n\ncam0:\n  a: 1\n";
        let s = strip_opencv_directive(t);
        assert_eq!(s, "          # comment\n\ncam0:\n  a: 1\n");
        // Only a leading directive is touched.
        let t = "a: 1\n%YAML:1.0\n";
        assert_eq!(strip_opencv_directive(t), t);
    }

    #[test]
    fn key_near_finds_the_enclosing_key() {
        let t = "T_BS:\n  cols: 4\n  data: [1, 2,\n         3, x]\n";
        assert_eq!(key_near(t, 4).as_deref(), Some("data"));
        assert_eq!(key_near(t, 2).as_deref(), Some("cols"));
    }
}
