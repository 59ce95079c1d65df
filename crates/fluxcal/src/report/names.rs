//! Text and file names made from user strings (column names, units, input
//! names): characters that XML 1.0 and HTML do not allow are replaced, and
//! file names are bounded, sanitised and unique within a report.

use std::collections::HashSet;

/// The longest file name, in bytes, that a report derives from a user
/// string (extension included): far below the 255 bytes most file systems
/// allow, so that the folder's path still fits beside it.
pub const MAX_FILE_NAME_BYTES: usize = 100;

/// Whether `c` may stand in XML 1.0 text and in HTML text: not a control
/// character other than tab, line feed and carriage return (XML 1.0 refuses
/// them even as character references; HTML calls them parse errors, as it
/// does DEL and the C1 controls) and not a noncharacter (U+FFFE and U+FFFF
/// are outside XML's `Char`).
fn allowed(c: char) -> bool {
    let u = c as u32;
    !(c.is_control() && !matches!(c, '\t' | '\n' | '\r')
        || (0xFDD0..=0xFDEF).contains(&u)
        || u & 0xFFFE == 0xFFFE)
}

/// `s` with every character that XML 1.0 or HTML does not allow replaced
/// by U+FFFD (the replacement character), so that the text still shows
/// where something was. Markup (`<`, `&`) is not touched: this is for
/// whole documents whose text is already escaped, and inside
/// [`crate::report::escape`].
pub(crate) fn xml_chars(s: &str) -> String {
    s.chars()
        .map(|c| if allowed(c) { c } else { '\u{FFFD}' })
        .collect()
}

/// A file-name stem of `text`: ASCII letters, digits, `-` and `_` kept,
/// every other character (a non-ASCII one included) written `_`,
/// at most `max` bytes. Deterministic, and never a path: no separator, no
/// leading dot.
pub(crate) fn stem(text: &str, max: usize) -> String {
    text.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '-' | '_') {
                c
            } else {
                '_'
            }
        })
        .take(max)
        .collect()
}

/// `names` (`stem.ext`) made unique in order: a name equal to an earlier
/// one, ignoring ASCII case (as case-insensitive file systems compare
/// them), becomes `stem-2.ext`, `stem-3.ext`, ... (the first number not
/// taken), its stem shortened so that it stays within
/// [`MAX_FILE_NAME_BYTES`]. The first of a clashing group keeps its name.
pub(crate) fn unique(names: Vec<String>) -> Vec<String> {
    let mut taken: HashSet<String> = HashSet::new();
    names
        .into_iter()
        .map(|name| {
            let mut out = name.clone();
            let (base, ext) = match name.rfind('.') {
                Some(i) if i > 0 => name.split_at(i),
                _ => (name.as_str(), ""),
            };
            let mut n = 2usize;
            while taken.contains(&out.to_ascii_lowercase()) {
                let suffix = format!("-{n}{ext}");
                let room = MAX_FILE_NAME_BYTES.saturating_sub(suffix.len());
                // The stems are ASCII (see `stem`); a char boundary anyway.
                let mut cut = room.min(base.len());
                while !base.is_char_boundary(cut) {
                    cut -= 1;
                }
                out = format!("{}{suffix}", &base[..cut]);
                n += 1;
            }
            taken.insert(out.to_ascii_lowercase());
            out
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_keeps_what_xml_allows_and_marks_the_rest() {
        assert_eq!(xml_chars("a\tb\nc\r<&>"), "a\tb\nc\r<&>");
        assert_eq!(
            xml_chars("T\u{0}\u{1b}[1m\u{7f}\u{85}x\u{FFFE}\u{FDD0}é€😀"),
            "T\u{FFFD}\u{FFFD}[1m\u{FFFD}\u{FFFD}x\u{FFFD}\u{FFFD}é€😀"
        );
    }

    #[test]
    fn stems_are_bounded_and_hold_no_path() {
        assert_eq!(stem("a/b", 90), "a_b");
        assert_eq!(stem("../é x", 90), "_____x");
        assert_eq!(stem(&"x".repeat(300), 90).len(), 90);
    }

    #[test]
    fn clashing_names_get_numbers_in_order() {
        let got = unique(
            [
                "e_a_b.svg",
                "e_a_b.svg",
                "E_A_B.svg",
                "e_a_b-2.svg",
                "index.html",
            ]
            .map(String::from)
            .to_vec(),
        );
        assert_eq!(
            got,
            [
                "e_a_b.svg",
                "e_a_b-2.svg",
                "E_A_B-3.svg",
                "e_a_b-2-2.svg",
                "index.html"
            ]
        );
        let long = format!("{}.svg", "y".repeat(MAX_FILE_NAME_BYTES - 4));
        let got = unique(vec![long.clone(), long.clone()]);
        assert_eq!(got[0], long);
        assert!(got[1].ends_with("-2.svg") && got[1].len() == MAX_FILE_NAME_BYTES);
    }
}
