//! Text from users (item names, place names, reasons): the one rule for what may be stored,
//! and the one way anything from a user is printed.
//!
//! A name reaches a terminal, a log line and a JSON answer. A newline in it forges a log line,
//! an ANSI escape recolours the terminal, a NUL cuts a C string, a bidi override makes
//! `#1 done` read backwards. So new text is refused if it holds any of those ([`check_text`]),
//! and all text is printed through [`Escaped`], which shows them as Rust escapes: text stored by
//! an older version that did not refuse them still prints as one harmless line.

use std::fmt;

/// The longest item or place name: a label on a tray, not a note.
pub const MAX_NAME_CHARS: usize = 80;

/// The longest free text (a pause reason).
pub const MAX_TEXT_CHARS: usize = 200;

/// Why a piece of text was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum TextError {
    #[error("is empty")]
    Empty,
    #[error("is {chars} characters long, more than {max}")]
    TooLong { chars: usize, max: usize },
    #[error("holds the control or bidi character {} at character {at}", .found.escape_unicode())]
    Unprintable { found: char, at: usize },
}

/// Whether `c` must never be stored in text from a user: control characters (C0 with newline,
/// tab and NUL, DEL, C1 with the CSI that starts ANSI sequences) and the Unicode bidirectional
/// formatting characters (embeddings, overrides, isolates and the implicit marks), which change
/// the order the rest of a line is displayed in.
pub fn is_unprintable(c: char) -> bool {
    c.is_control()
        || matches!(
            c,
            '\u{061C}' | '\u{200E}' | '\u{200F}' | '\u{202A}'..='\u{202E}' | '\u{2066}'..='\u{2069}'
        )
}

/// Requires `text` to be non-empty (after trimming), at most `max` characters, and free of
/// [unprintable](is_unprintable) characters.
pub fn check_text(text: &str, max: usize) -> Result<(), TextError> {
    if text.trim().is_empty() {
        return Err(TextError::Empty);
    }
    let chars = text.chars().count();
    if chars > max {
        return Err(TextError::TooLong { chars, max });
    }
    match text.chars().enumerate().find(|(_, c)| is_unprintable(*c)) {
        Some((at, found)) => Err(TextError::Unprintable { found, at }),
        None => Ok(()),
    }
}

/// Prints text with every [unprintable](is_unprintable) character as its Rust escape (`\n`,
/// `\u{1b}`, `\u{202e}`) and everything else as it is (so that names in any script still read).
#[derive(Debug, Clone, Copy)]
pub struct Escaped<'a>(pub &'a str);

impl fmt::Display for Escaped<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        use fmt::Write as _;
        for c in self.0.chars() {
            if is_unprintable(c) {
                write!(f, "{}", c.escape_default())?;
            } else {
                f.write_char(c)?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn control_bidi_and_nul_characters_are_refused_with_where_they_are() {
        assert_eq!(check_text("Wasser für Zimmer 3 🥛", MAX_NAME_CHARS), Ok(()));
        assert_eq!(check_text("  ", MAX_NAME_CHARS), Err(TextError::Empty));
        for (text, found, at) in [
            ("water\nmission #99 done", '\n', 5),
            ("\u{1b}[31mred", '\u{1b}', 0),
            ("a\0b", '\0', 1),
            ("abc\u{202E}fed", '\u{202E}', 3),
            ("x\u{2067}y", '\u{2067}', 1),
            ("tab\there", '\t', 3),
            ("c1\u{9b}31m", '\u{9b}', 2),
        ] {
            assert_eq!(
                check_text(text, MAX_NAME_CHARS),
                Err(TextError::Unprintable { found, at }),
                "{text:?}"
            );
        }
    }

    #[test]
    fn a_name_longer_than_the_limit_is_refused_counting_characters_not_bytes() {
        let long = "x".repeat(16_000);
        assert_eq!(
            check_text(&long, MAX_NAME_CHARS),
            Err(TextError::TooLong {
                chars: 16_000,
                max: 80
            })
        );
        assert_eq!(check_text(&"ü".repeat(80), MAX_NAME_CHARS), Ok(()));
    }

    /// The forged line: printed escaped, it stays on the line it belongs to.
    #[test]
    fn escaped_text_prints_on_one_line_without_escape_sequences() {
        let forged = "water\n\u{1b}[31mmission #99 done\u{1b}[0m\u{202E}\0";
        let shown = Escaped(forged).to_string();
        assert_eq!(
            shown,
            "water\\n\\u{1b}[31mmission #99 done\\u{1b}[0m\\u{202e}\\u{0}"
        );
        assert!(!shown.chars().any(is_unprintable));
        assert_eq!(Escaped("Tee für Oma").to_string(), "Tee für Oma");
    }
}
