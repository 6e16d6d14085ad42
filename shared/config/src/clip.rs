//! Bounded quotes: an error quotes at most [`MAX_CHARS`] characters of a value or key it
//! refuses, and says how long the whole was, so a 1 MB string in a file or on a command line
//! gives a line a person can read, not one of a million characters. Every error of the
//! config, the scenarios and the command lines goes through these.

use std::borrow::Cow;

/// The most characters of a value or key an error quotes.
pub const MAX_CHARS: usize = 80;

/// The first [`MAX_CHARS`] characters of `s` (cut at a character boundary), or `None` when `s`
/// is no longer than that.
fn head(s: &str) -> Option<&str> {
    s.char_indices().nth(MAX_CHARS).map(|(end, _)| &s[..end])
}

/// `s` as it is when it has at most [`MAX_CHARS`] characters; else its first [`MAX_CHARS`],
/// `…` and its length: `aaaa… (1048576 characters)`. A TOML string as a file writes it (in
/// `"` or `'`) keeps its quotes around what is left of it: `"aaaa…" (1048576 characters)`.
pub fn clip(s: &str) -> Cow<'_, str> {
    let Some(h) = head(s) else {
        return Cow::Borrowed(s);
    };
    for q in ['"', '\''] {
        if let Some(inner) = s.strip_prefix(q).and_then(|r| r.strip_suffix(q)) {
            let h = head(inner).unwrap_or(inner);
            let n = inner.chars().count();
            return Cow::Owned(format!("{q}{h}…{q} ({n} characters)"));
        }
    }
    Cow::Owned(format!("{h}… ({} characters)", s.chars().count()))
}

/// `s` in double quotes, escaped so that it stays on one line (as `{:?}` does), with at most
/// [`MAX_CHARS`] characters of it: `"aaaa…" (1048576 characters)`.
pub fn quote(s: &str) -> String {
    match head(s) {
        None => format!("{s:?}"),
        Some(h) => format!(
            "\"{}…\" ({} characters)",
            h.escape_debug(),
            s.chars().count()
        ),
    }
}

/// A message made elsewhere (toml, serde, clap), on one line, with every part it quotes
/// (between `"` or between backticks) cut to [`MAX_CHARS`] characters and its length said.
/// A quote that is never closed is cut the same way.
pub fn bound_message(msg: &str) -> String {
    let msg = msg.trim();
    let mut out = String::with_capacity(msg.len().min(4 * MAX_CHARS));
    let mut rest = msg;
    while let Some(open) = rest.find(['"', '`']) {
        let q = rest[open..].chars().next().unwrap_or('"');
        out.push_str(&one_line(&rest[..open]));
        let inner = &rest[open + 1..];
        let close = closing(inner, q);
        let quoted = &inner[..close.unwrap_or(inner.len())];
        out.push(q);
        let cut = head(quoted);
        out.push_str(&one_line(cut.unwrap_or(quoted)));
        if cut.is_some() {
            out.push('…');
        }
        if close.is_some() {
            out.push(q);
        }
        if cut.is_some() {
            out.push_str(&format!(" ({} characters)", quoted.chars().count()));
        }
        rest = match close {
            Some(c) => &inner[c + 1..],
            None => "",
        };
    }
    out.push_str(&one_line(rest));
    out
}

/// Where quote `q` closes in `s` (a `"` after a backslash is escaped, as in `{:?}`).
fn closing(s: &str, q: char) -> Option<usize> {
    let mut escaped = false;
    for (i, c) in s.char_indices() {
        match c {
            '\\' if q == '"' && !escaped => escaped = true,
            c if c == q && !escaped => return Some(i),
            _ => escaped = false,
        }
    }
    None
}

fn one_line(s: &str) -> Cow<'_, str> {
    if s.contains(['\n', '\r']) {
        Cow::Owned(s.replace("\r\n", " ").replace(['\n', '\r'], " "))
    } else {
        Cow::Borrowed(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn short_text_is_kept_whole() {
        let s = "x".repeat(MAX_CHARS);
        assert_eq!(clip(&s), s);
        assert_eq!(quote("a\"b\nc"), "\"a\\\"b\\nc\"");
        assert_eq!(
            bound_message("unknown field `speed`, expected `hold_s`"),
            "unknown field `speed`, expected `hold_s`"
        );
    }

    #[test]
    fn long_text_is_cut_at_a_character_boundary_and_its_length_said() {
        let s = "é".repeat(1 << 20);
        let c = clip(&s);
        assert_eq!(
            c,
            format!("{}… (1048576 characters)", "é".repeat(MAX_CHARS))
        );
        let literal = format!("'{s}'");
        let c = clip(&literal);
        assert_eq!(
            c,
            format!("'{}…' (1048576 characters)", "é".repeat(MAX_CHARS))
        );
        let q = quote(&format!("{s}\n"));
        assert_eq!(
            q,
            format!("\"{}…\" (1048577 characters)", "é".repeat(MAX_CHARS))
        );
    }

    #[test]
    fn a_message_quoting_a_long_value_or_key_is_bounded() {
        let big = "a".repeat(1 << 20);
        let m = bound_message(&format!(
            "invalid type: string {:?}, expected f64",
            format!("\"{big}")
        ));
        assert_eq!(
            m,
            format!(
                "invalid type: string \"\\\"{}…\" (1048578 characters), expected f64",
                &big[..MAX_CHARS - 2]
            )
        );
        let m = bound_message(&format!("unknown field `{big}`, expected `hold_s`\nmore"));
        assert_eq!(
            m,
            format!(
                "unknown field `{}…` (1048576 characters), expected `hold_s` more",
                &big[..MAX_CHARS]
            )
        );
        let m = bound_message(&format!("unclosed `{big}"));
        assert!(
            m.len() < 200 && m.ends_with("… (1048576 characters)"),
            "{m}"
        );
    }
}
