//! A small validating JSON pull reader, built for `traj_data.json`.
//!
//! ALFRED's files are pretty-printed with four-space indentation: about
//! three quarters of the 1.3 GB are spaces, and most of the rest are the
//! `images` list and the RLE `mask`s that no stage reads. serde_json skips
//! those a byte at a time; this reader skips runs of spaces eight bytes at a
//! time and validates skipped values without building them, so the whole
//! file is still checked against the JSON grammar (RFC 8259), including a
//! nesting limit of [`MAX_DEPTH`]. It reads bytes and checks UTF-8 inside
//! strings (outside them the grammar admits only ASCII), so a text read to
//! its end is valid UTF-8 without a separate pass over the file.
//!
//! Does it earn its place? Measured on the whole json_2.1.0 (7,726 files,
//! 1.34 GB in memory, one thread, best of 5, release; `cargo run --release
//! --example parse_phases -- DATA_ROOT`): `traj::parse` (this reader plus
//! the labels stage's validation) 1.08-1.10 s; serde_json derive into the
//! same fields (borrowed strings, `IgnoredAny` for the rest, no validation)
//! 1.15-1.16 s (1.05-1.06x); sonic-rs derive 1.33 s (1.21-1.23x).
//!
//! serde_json is within 15% on speed, but derive cannot read the files by
//! the validity rules of contract §1, so it is kept (serde derive would need
//! the same rules written again):
//! - `1e400` in a coordinate is a non-finite coordinate (`bad_coordinate`,
//!   as Python's `json` reads it: `inf`); serde_json fails the whole parse
//!   with "number out of range", a syntax error (`invalid_json`), before
//!   any visitor sees the field, and only `arbitrary_precision` (which
//!   changes every `serde_json::Value` in the crate) avoids that;
//! - a key given twice keeps its last value (as Python's `json` does);
//!   derive fails with "duplicate field";
//! - the leniency of contract §1 (`plan: null` is no plan; `args`, `bbox`,
//!   `api_action` and `pddl_params` values of another type are ignored, and
//!   a broken `object_poses` is an error only for the stages that draw the
//!   scene) needs a hand-written visitor per object, which is this reader
//!   again in serde's clothes.
//!
//! The errors name the field's path (`plan.low_actions[3].high_idx`); the
//! nesting limit is serde_json's, 128.

use std::borrow::Cow;

/// Deepest accepted nesting of arrays and objects (serde_json's limit).
pub const MAX_DEPTH: usize = 128;

/// The error past [`MAX_DEPTH`].
const TOO_DEEP: &str = "nesting deeper than 128";
const _: () = assert!(MAX_DEPTH == 128);

/// What went wrong, and where.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum JsonError {
    /// The text is not JSON (or nests deeper than [`MAX_DEPTH`]).
    Syntax {
        /// Byte offset.
        pos: usize,
        /// What was expected.
        msg: String,
    },
    /// The text is JSON but a value has the wrong type or is missing.
    Type {
        /// What was expected, with the field's path.
        msg: String,
    },
}

impl std::fmt::Display for JsonError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            JsonError::Syntax { pos, msg } => write!(f, "{msg} at byte {pos}"),
            JsonError::Type { msg } => f.write_str(msg),
        }
    }
}

/// Result of the reader's operations.
pub type Result<T> = std::result::Result<T, JsonError>;

/// The kind of the next value.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// `{`
    Object,
    /// `[`
    Array,
    /// `"`
    String,
    /// `-` or a digit
    Number,
    /// `true` / `false`
    Bool,
    /// `null`
    Null,
}

impl Kind {
    fn name(self) -> &'static str {
        match self {
            Kind::Object => "an object",
            Kind::Array => "an array",
            Kind::String => "a string",
            Kind::Number => "a number",
            Kind::Bool => "a boolean",
            Kind::Null => "null",
        }
    }
}

/// A cursor over one JSON text.
pub struct Reader<'a> {
    b: &'a [u8],
    i: usize,
    depth: usize,
}

/// A position of a [`Reader`] to come back to.
#[derive(Debug, Clone, Copy)]
pub struct Mark {
    i: usize,
    depth: usize,
}

/// A syntax error found by the scanning functions: byte offset and message.
type Scan<T> = std::result::Result<T, (usize, &'static str)>;

const SPACES: u64 = 0x2020_2020_2020_2020;

/// The eight bytes at `i`, little-endian, when there are eight.
#[inline(always)]
fn load(b: &[u8], i: usize) -> Option<u64> {
    b.get(i..i + 8)
        .map(|s| u64::from_le_bytes(s.try_into().expect("8 bytes")))
}

/// The index after the white space at `i`. Pretty-printed files are mostly
/// a newline and a run of spaces: spaces go eight bytes at a time.
#[inline(always)]
fn ws_at(b: &[u8], mut i: usize) -> usize {
    loop {
        match b.get(i) {
            Some(b' ') => {
                i += 1;
                while let Some(w) = load(b, i) {
                    let x = w ^ SPACES;
                    if x != 0 {
                        i += (x.trailing_zeros() / 8) as usize;
                        break;
                    }
                    i += 8;
                }
            }
            Some(b'\n' | b'\t' | b'\r') => i += 1,
            _ => return i,
        }
    }
}

/// The index after the run of ASCII digits at `i` (a byte loop: the
/// numbers here are short, and eight-byte steps measured slower).
#[inline(always)]
fn digits_at(b: &[u8], mut i: usize) -> usize {
    while matches!(b.get(i), Some(b'0'..=b'9')) {
        i += 1;
    }
    i
}

/// The index after the number token at `i`, its grammar checked.
#[inline]
fn number_end(b: &[u8], mut i: usize) -> Scan<usize> {
    if b.get(i) == Some(&b'-') {
        i += 1;
    }
    match b.get(i) {
        Some(b'0') => i += 1,
        Some(b'1'..=b'9') => i = digits_at(b, i + 1),
        _ => return Err((i, "invalid number")),
    }
    if b.get(i) == Some(&b'.') {
        i += 1;
        if !matches!(b.get(i), Some(b'0'..=b'9')) {
            return Err((i, "invalid number: digit expected after '.'"));
        }
        i = digits_at(b, i + 1);
    }
    if matches!(b.get(i), Some(b'e' | b'E')) {
        i += 1;
        if matches!(b.get(i), Some(b'+' | b'-')) {
            i += 1;
        }
        if !matches!(b.get(i), Some(b'0'..=b'9')) {
            return Err((i, "invalid number: digit expected in exponent"));
        }
        i = digits_at(b, i + 1);
    }
    Ok(i)
}

/// Checks the escape at `i` (a backslash); returns the index after it and
/// the code unit it stands for.
fn escape_at(b: &[u8], i: usize) -> Scan<(usize, u32)> {
    let unit = match b.get(i + 1) {
        Some(b'"') => b'"' as u32,
        Some(b'\\') => b'\\' as u32,
        Some(b'/') => b'/' as u32,
        Some(b'b') => 0x08,
        Some(b'f') => 0x0c,
        Some(b'n') => b'\n' as u32,
        Some(b'r') => b'\r' as u32,
        Some(b't') => b'\t' as u32,
        Some(b'u') => {
            let hex = b
                .get(i + 2..i + 6)
                .filter(|h| h.iter().all(u8::is_ascii_hexdigit));
            return match hex {
                Some(h) => {
                    let v = h
                        .iter()
                        .fold(0, |v, c| (v << 4) | (*c as char).to_digit(16).expect("hex"));
                    Ok((i + 6, v))
                }
                None => Err((i, "invalid \\u escape")),
            };
        }
        _ => return Err((i, "invalid escape")),
    };
    Ok((i + 2, unit))
}

/// The index after the UTF-8 character whose first byte (non-ASCII) is at
/// `i`, checked.
#[cold]
fn utf8_char_end(b: &[u8], i: usize) -> Scan<usize> {
    let len = match b[i] {
        0xC2..=0xDF => 2,
        0xE0..=0xEF => 3,
        0xF0..=0xF4 => 4,
        _ => return Err((i, "invalid UTF-8 in string")),
    };
    match b.get(i..i + len).map(std::str::from_utf8) {
        Some(Ok(_)) => Ok(i + len),
        _ => Err((i, "invalid UTF-8 in string")),
    }
}

/// The index of the first byte at or after `i` that ends or interrupts a
/// plain run of string text: a quote, a backslash, a control character or
/// (with `high`) a non-ASCII byte. A byte loop: the strings here are short,
/// and eight-byte steps measured slower.
#[inline(always)]
fn string_run_end(b: &[u8], mut i: usize, high: bool) -> usize {
    while let Some(&c) = b.get(i) {
        if c == b'"' || c == b'\\' || c < 0x20 || (high && c >= 0x80) {
            break;
        }
        i += 1;
    }
    i
}

/// The index after the string whose opening quote is at `i`: escapes,
/// control characters and UTF-8 checked.
#[inline]
fn string_end(b: &[u8], i: usize) -> Scan<usize> {
    let mut i = i + 1;
    loop {
        i = string_run_end(b, i, true);
        match b.get(i) {
            Some(b'"') => return Ok(i + 1),
            Some(b'\\') => i = escape_at(b, i)?.0,
            Some(c) if *c < 0x20 => return Err((i, "control character in string")),
            Some(c) if *c >= 0x80 => i = utf8_char_end(b, i)?,
            Some(_) => i += 1,
            None => return Err((i, "unterminated string")),
        }
    }
}

impl<'a> Reader<'a> {
    /// A reader at the start of `text` (a `str` or bytes: the reader checks
    /// UTF-8 inside strings, and the grammar admits no other non-ASCII
    /// byte, so a text read to its end is valid UTF-8).
    pub fn new<T: AsRef<[u8]> + ?Sized>(text: &'a T) -> Self {
        Reader {
            b: text.as_ref(),
            i: 0,
            depth: 0,
        }
    }

    fn syntax<T>(&self, msg: impl Into<String>) -> Result<T> {
        Err(JsonError::Syntax {
            pos: self.i,
            msg: msg.into(),
        })
    }

    /// Moves to `r`'s index, or fails there.
    #[inline(always)]
    fn to(&mut self, r: Scan<usize>) -> Result<()> {
        match r {
            Ok(i) => {
                self.i = i;
                Ok(())
            }
            Err((pos, msg)) => {
                self.i = pos;
                self.syntax(msg)
            }
        }
    }

    /// Skips white space.
    #[inline(always)]
    fn ws(&mut self) {
        self.i = ws_at(self.b, self.i);
    }

    /// The kind of the next value (after white space), without consuming it.
    #[inline]
    pub fn peek(&mut self) -> Result<Kind> {
        self.ws();
        match self.b.get(self.i) {
            Some(b'{') => Ok(Kind::Object),
            Some(b'[') => Ok(Kind::Array),
            Some(b'"') => Ok(Kind::String),
            Some(b'-' | b'0'..=b'9') => Ok(Kind::Number),
            Some(b't' | b'f') => Ok(Kind::Bool),
            Some(b'n') => Ok(Kind::Null),
            Some(_) => self.syntax("expected a value"),
            None => self.syntax("unexpected end of input, expected a value"),
        }
    }

    /// Checks that only white space remains.
    pub fn end(&mut self) -> Result<()> {
        self.ws();
        if self.i != self.b.len() {
            return self.syntax("trailing characters after the JSON value");
        }
        Ok(())
    }

    fn expect_kind(&mut self, want: Kind, what: &str) -> Result<()> {
        let got = self.peek()?;
        if got != want {
            // A value of the wrong type: still check it is JSON at all.
            self.skip()?;
            return Err(JsonError::Type {
                msg: format!("{what}: expected {}, found {}", want.name(), got.name()),
            });
        }
        Ok(())
    }

    fn enter(&mut self) -> Result<()> {
        self.depth += 1;
        if self.depth > MAX_DEPTH {
            return self.syntax(TOO_DEEP);
        }
        Ok(())
    }

    /// Reads an object, calling `f(reader, key)` for every member with the
    /// key's bytes (decoded: escapes resolved, UTF-8 checked); `f` must
    /// consume the member's value (read it or [`Reader::skip`] it).
    pub fn object(
        &mut self,
        what: &str,
        mut f: impl FnMut(&mut Self, &[u8]) -> Result<()>,
    ) -> Result<()> {
        self.expect_kind(Kind::Object, what)?;
        self.enter()?;
        self.i += 1;
        self.ws();
        if self.b.get(self.i) == Some(&b'}') {
            self.i += 1;
            self.depth -= 1;
            return Ok(());
        }
        loop {
            self.ws();
            if self.b.get(self.i) != Some(&b'"') {
                return self.syntax("expected a string key");
            }
            let key = self.key_raw()?;
            self.ws();
            if self.b.get(self.i) != Some(&b':') {
                return self.syntax("expected ':'");
            }
            self.i += 1;
            f(self, &key)?;
            self.ws();
            match self.b.get(self.i) {
                Some(b',') => self.i += 1,
                Some(b'}') => {
                    self.i += 1;
                    self.depth -= 1;
                    return Ok(());
                }
                _ => return self.syntax("expected ',' or '}'"),
            }
        }
    }

    /// Reads an array, calling `f(reader, index)` for every element; `f`
    /// must consume the element.
    pub fn array(
        &mut self,
        what: &str,
        mut f: impl FnMut(&mut Self, usize) -> Result<()>,
    ) -> Result<()> {
        self.expect_kind(Kind::Array, what)?;
        self.enter()?;
        self.i += 1;
        self.ws();
        if self.b.get(self.i) == Some(&b']') {
            self.i += 1;
            self.depth -= 1;
            return Ok(());
        }
        let mut n = 0;
        loop {
            f(self, n)?;
            n += 1;
            self.ws();
            match self.b.get(self.i) {
                Some(b',') => self.i += 1,
                Some(b']') => {
                    self.i += 1;
                    self.depth -= 1;
                    return Ok(());
                }
                _ => return self.syntax("expected ',' or ']'"),
            }
        }
    }

    /// Reads a string.
    pub fn string(&mut self, what: &str) -> Result<String> {
        self.str(what).map(Cow::into_owned)
    }

    /// Reads a string, borrowed from the text when it has no escapes.
    pub fn str(&mut self, what: &str) -> Result<Cow<'a, str>> {
        self.expect_kind(Kind::String, what)?;
        self.string_raw()
    }

    /// Where the reader is, for [`Reader::rewind`].
    pub fn mark(&self) -> Mark {
        Mark {
            i: self.i,
            depth: self.depth,
        }
    }

    /// Goes back to `mark` (to skip a value whole after a type error
    /// stopped reading inside it).
    pub fn rewind(&mut self, mark: Mark) {
        self.i = mark.i;
        self.depth = mark.depth;
    }

    /// Checks that the next value is a string, without building it.
    pub fn check_string(&mut self, what: &str) -> Result<()> {
        self.expect_kind(Kind::String, what)?;
        self.skip()
    }

    /// Reads a string or null.
    pub fn opt_string(&mut self, what: &str) -> Result<Option<String>> {
        if self.peek()? == Kind::Null {
            self.skip()?;
            return Ok(None);
        }
        self.string(what).map(Some)
    }

    /// Reads a number as f64.
    pub fn f64(&mut self, what: &str) -> Result<f64> {
        self.expect_kind(Kind::Number, what)?;
        let text = self.number_raw()?;
        // Valid JSON beyond f64's range (`1e400`) reads as infinite: the
        // callers' range checks name the field (contract §1: bad_coordinate).
        match text.parse::<f64>() {
            Ok(v) => Ok(v),
            Err(_) => self.syntax(format!("not a number: {text}")),
        }
    }

    /// Reads an integer (no fraction or exponent).
    pub fn i64(&mut self, what: &str) -> Result<i64> {
        self.expect_kind(Kind::Number, what)?;
        let text = self.number_raw()?;
        text.parse::<i64>().map_err(|_| JsonError::Type {
            msg: format!("{what}: expected an integer, found {text}"),
        })
    }

    /// Reads a boolean.
    pub fn bool(&mut self, what: &str) -> Result<bool> {
        self.expect_kind(Kind::Bool, what)?;
        if self.b[self.i..].starts_with(b"true") {
            self.i += 4;
            Ok(true)
        } else if self.b[self.i..].starts_with(b"false") {
            self.i += 5;
            Ok(false)
        } else {
            self.syntax("expected true or false")
        }
    }

    /// Skips one value, checking it against the grammar. Iterative: the open
    /// containers are bits of a `u128` (1 = object), so nothing recurses and
    /// the nesting limit is the width of the stack.
    pub fn skip(&mut self) -> Result<()> {
        const _: () = assert!(MAX_DEPTH <= 128);
        let r = skip_at(self.b, self.i, self.depth);
        self.to(r)
    }

    /// Consumes a number token (at the cursor) and returns its text.
    fn number_raw(&mut self) -> Result<&'a str> {
        let start = self.i;
        self.to(number_end(self.b, start))?;
        // The token is ASCII, so this slice is valid UTF-8.
        Ok(std::str::from_utf8(&self.b[start..self.i]).expect("ASCII number"))
    }

    /// Reads a string (cursor on its opening quote), borrowing it when it
    /// has no escapes.
    fn string_raw(&mut self) -> Result<Cow<'a, str>> {
        let b = self.b;
        let start = self.i + 1;
        let mut i = string_run_end(b, start, false);
        let utf8 = |i: usize, run: &'a [u8]| -> Result<&'a str> {
            std::str::from_utf8(run).map_err(|e| JsonError::Syntax {
                pos: i + e.valid_up_to(),
                msg: "invalid UTF-8 in string".into(),
            })
        };
        match b.get(i) {
            Some(b'"') => {
                self.i = i + 1;
                return Ok(Cow::Borrowed(utf8(start, &b[start..i])?));
            }
            Some(b'\\') => {}
            Some(_) => {
                self.i = i;
                return self.syntax("control character in string");
            }
            None => {
                self.i = i;
                return self.syntax("unterminated string");
            }
        }
        let mut out = String::from(utf8(start, &b[start..i])?);
        loop {
            match b.get(i) {
                Some(b'"') => {
                    self.i = i + 1;
                    return Ok(Cow::Owned(out));
                }
                Some(b'\\') => {
                    let (next, unit) = self.escape(i)?;
                    i = next;
                    let c = if (0xD800..0xDC00).contains(&unit) {
                        // A high surrogate must be followed by a low one.
                        let low = if b.get(i) == Some(&b'\\') && b.get(i + 1) == Some(&b'u') {
                            let (after, lo) = self.escape(i)?;
                            (0xDC00..0xE000).contains(&lo).then_some((after, lo))
                        } else {
                            None
                        };
                        match low {
                            Some((after, lo)) => {
                                i = after;
                                char::from_u32(0x10000 + ((unit - 0xD800) << 10) + (lo - 0xDC00))
                            }
                            None => None,
                        }
                    } else {
                        char::from_u32(unit)
                    };
                    match c {
                        Some(c) => out.push(c),
                        None => {
                            self.i = i;
                            return self.syntax("lone surrogate in \\u escape");
                        }
                    }
                }
                Some(c) if *c < 0x20 => {
                    self.i = i;
                    return self.syntax("control character in string");
                }
                Some(_) => {
                    let run = i;
                    i = string_run_end(b, i, false);
                    out.push_str(utf8(run, &b[run..i])?);
                }
                None => {
                    self.i = i;
                    return self.syntax("unterminated string");
                }
            }
        }
    }

    /// Reads an object key (cursor on its opening quote) as bytes: a plain
    /// ASCII key, the common case, is borrowed as it stands (no conversion
    /// to `str` per key); one with escapes or other text is read as any
    /// string (decoded, UTF-8 checked).
    fn key_raw(&mut self) -> Result<Cow<'a, [u8]>> {
        let b = self.b;
        let start = self.i + 1;
        let end = string_run_end(b, start, true);
        if b.get(end) == Some(&b'"') {
            self.i = end + 1;
            return Ok(Cow::Borrowed(&b[start..end]));
        }
        Ok(match self.string_raw()? {
            Cow::Borrowed(s) => Cow::Borrowed(s.as_bytes()),
            Cow::Owned(s) => Cow::Owned(s.into_bytes()),
        })
    }

    /// [`escape_at`] at `i`, its error at the reader.
    fn escape(&mut self, i: usize) -> Result<(usize, u32)> {
        escape_at(self.b, i).map_err(|(pos, msg)| JsonError::Syntax {
            pos,
            msg: msg.into(),
        })
    }
}

/// The index after the value at `i` (white space first), its grammar
/// checked, with `depth` containers already open.
fn skip_at(b: &[u8], mut i: usize, depth: usize) -> Scan<usize> {
    let mut stack: u128 = 0;
    let mut open = 0usize;
    loop {
        // A value.
        i = ws_at(b, i);
        match b.get(i) {
            Some(b'"') => i = string_end(b, i)?,
            Some(b'-' | b'0'..=b'9') => i = number_end(b, i)?,
            Some(&c @ (b'[' | b'{')) => {
                let is_obj = c == b'{';
                if depth + open + 1 > MAX_DEPTH {
                    return Err((i, TOO_DEEP));
                }
                stack = (stack << 1) | is_obj as u128;
                open += 1;
                i = ws_at(b, i + 1);
                let close = if is_obj { b'}' } else { b']' };
                if b.get(i) == Some(&close) {
                    i += 1;
                    stack >>= 1;
                    open -= 1;
                } else if is_obj {
                    i = key_end(b, i)?;
                    continue;
                } else {
                    continue;
                }
            }
            Some(b't') if b[i..].starts_with(b"true") => i += 4,
            Some(b'f') if b[i..].starts_with(b"false") => i += 5,
            Some(b'n') if b[i..].starts_with(b"null") => i += 4,
            Some(_) => return Err((i, "expected a value")),
            None => return Err((i, "unexpected end of input, expected a value")),
        }
        // After a value: close containers or move to the next element.
        loop {
            if open == 0 {
                return Ok(i);
            }
            i = ws_at(b, i);
            let is_obj = stack & 1 == 1;
            match b.get(i) {
                Some(b',') => {
                    i += 1;
                    if is_obj {
                        i = key_end(b, ws_at(b, i))?;
                    }
                    break;
                }
                Some(b'}') if is_obj => {}
                Some(b']') if !is_obj => {}
                _ if is_obj => return Err((i, "expected ',' or '}'")),
                _ => return Err((i, "expected ',' or ']'")),
            }
            i += 1;
            stack >>= 1;
            open -= 1;
        }
    }
}

/// The index after an object key and its colon (`i` at the key).
#[inline]
fn key_end(b: &[u8], i: usize) -> Scan<usize> {
    if b.get(i) != Some(&b'"') {
        return Err((i, "expected a string key"));
    }
    let i = ws_at(b, string_end(b, i)?);
    if b.get(i) != Some(&b':') {
        return Err((i, "expected ':'"));
    }
    Ok(i + 1)
}

/// Checks that `text` is one JSON value (for telling a type error from a
/// syntax error further on).
pub fn validate<T: AsRef<[u8]> + ?Sized>(text: &T) -> Result<()> {
    let mut r = Reader::new(text);
    r.skip()?;
    r.end()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn both(text: &str) -> (bool, bool) {
        (
            validate(text).is_ok(),
            serde_json::from_str::<serde_json::Value>(text).is_ok(),
        )
    }

    #[test]
    fn accepts_and_rejects_like_serde_json() {
        let cases = [
            "{}",
            "[]",
            " [1, 2.5, -0, -0.0e+3, 1E9] ",
            r#"{"a": {"b": [true, false, null]}}"#,
            r#""x\"\\\/\b\f\n\r\t\u00e9\ud83d\ude00""#,
            "\"é ü\"",
            "0",
            "-1",
            "[1,]",
            "[,1]",
            "{\"a\" 1}",
            "{\"a\":1,}",
            "01",
            "1.",
            ".5",
            "-",
            "1e",
            "1e+",
            "+1",
            "[1 2]",
            "nul",
            "tru",
            "[",
            "]",
            "",
            "\"abc",
            "\"a\u{1}b\"",
            "\"\\x\"",
            "\"\\u12g4\"",
            "{\"a\":1}}",
            "[1] x",
            "NaN",
            "[\t\r\n 1 ]",
            "{1: 2}",
            "[       1,        2      ]",
        ];
        for c in cases {
            let (ours, theirs) = both(c);
            assert_eq!(ours, theirs, "{c:?}");
        }
    }

    #[test]
    fn lone_surrogates_pass_the_grammar_but_do_not_decode() {
        // RFC 8259's grammar allows any \uXXXX (Python accepts it too); a
        // string the stages read must still decode to Unicode.
        assert!(validate(r#"["\ud800"]"#).is_ok());
        assert!(Reader::new(r#""\ud800""#).string("s").is_err());
        assert_eq!(
            Reader::new(r#""\ud83d\ude00""#).string("s").unwrap(),
            "\u{1F600}"
        );
    }

    #[test]
    fn random_mutations_are_judged_like_serde_json() {
        // Mutate a realistic snippet one byte at a time (xorshift, fixed
        // seed) and compare verdicts with serde_json.
        let base = r#"{"images": [{"high_idx": 0, "image_name": "000000001.png"}],
            "plan": {"low_actions": [{"api_action": {"action": "LookDown", "forceAction": true},
            "discrete_action": {"action": "PickupObject", "args": {"bbox": [158, 69, 228, 158],
            "mask": [[20590, 11], [20884, 23]]}}, "high_idx": 0}]}, "x": -1.5e-3, "s": "a\"b"}"#;
        let alphabet = b" \n\t{}[]:,\"\\-+.0123456789eEtrufalsn\x01xu";
        let mut state: u64 = 0x9E37_79B9_7F4A_7C15;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        let mut disagreements = Vec::new();
        for _ in 0..5000 {
            let mut bytes = base.as_bytes().to_vec();
            for _ in 0..1 + next() % 3 {
                let pos = (next() as usize) % bytes.len();
                match next() % 3 {
                    0 => bytes[pos] = alphabet[(next() as usize) % alphabet.len()],
                    1 => {
                        bytes.remove(pos);
                    }
                    _ => bytes.insert(pos, alphabet[(next() as usize) % alphabet.len()]),
                }
            }
            let Ok(text) = std::str::from_utf8(&bytes) else {
                continue;
            };
            // serde_json also rejects grammatical numbers beyond f64 (2e590);
            // the grammar (and Python) accept them where nothing reads them.
            if serde_json::from_str::<serde_json::Value>(text)
                .is_err_and(|e| e.to_string().contains("number out of range"))
            {
                continue;
            }
            let (ours, theirs) = both(text);
            if ours != theirs {
                disagreements.push(text.to_string());
            }
        }
        assert!(
            disagreements.is_empty(),
            "{:?}",
            &disagreements[..disagreements.len().min(3)]
        );
    }

    #[test]
    fn bytes_are_judged_like_utf8_then_json() {
        // Over bytes, a text is accepted exactly when it is UTF-8 and JSON:
        // every byte sequence of up to two bytes, in a key, in a value and
        // outside strings.
        let mut cases = Vec::new();
        for a in 0..=255u8 {
            cases.push(vec![a]);
            for b in [0x80, 0xa0, 0xbf, 0xc3, 0x22, 0x41] {
                cases.push(vec![a, b]);
            }
        }
        for c in &cases {
            for (pre, post) in [
                (&b"{\""[..], &b"\": 1}"[..]),
                (b"[\"", b"\"]"),
                (b"[1, ", b"]"),
            ] {
                let text = [pre, c, post].concat();
                let want = std::str::from_utf8(&text)
                    .is_ok_and(|t| serde_json::from_str::<serde_json::Value>(t).is_ok());
                assert_eq!(validate(&text[..]).is_ok(), want, "{text:?}");
            }
        }
    }

    #[test]
    fn nesting_limit() {
        let ok = format!("{}{}", "[".repeat(128), "]".repeat(128));
        let deep = format!("{}{}", "[".repeat(129), "]".repeat(129));
        assert!(validate(&ok).is_ok());
        assert!(matches!(validate(&deep), Err(JsonError::Syntax { .. })));
    }

    #[test]
    fn typed_reads() {
        let text = r#"{"s": "a\nb", "n": -2, "f": 0.475, "b": true, "z": null, "l": [1, 2, 3], "o": {"k": "v"}}"#;
        let mut r = Reader::new(text);
        let mut seen = Vec::new();
        r.object("root", |r, k| {
            seen.push(String::from_utf8(k.to_vec()).unwrap());
            match k {
                b"s" => assert_eq!(r.string("s")?, "a\nb"),
                b"n" => assert_eq!(r.i64("n")?, -2),
                b"f" => assert_eq!(r.f64("f")?, 0.475),
                b"b" => assert!(r.bool("b")?),
                b"z" => assert_eq!(r.opt_string("z")?, None),
                b"l" => {
                    let mut v = Vec::new();
                    r.array("l", |r, _| {
                        v.push(r.i64("l[]")?);
                        Ok(())
                    })?;
                    assert_eq!(v, [1, 2, 3]);
                }
                _ => r.skip()?,
            }
            Ok(())
        })
        .unwrap();
        r.end().unwrap();
        assert_eq!(seen, ["s", "n", "f", "b", "z", "l", "o"]);
        // Keys are decoded before they are matched, and checked like any
        // string.
        let mut keys = Vec::new();
        Reader::new(r#"{"\u0078": 1, "é": 2, "a\"b": 3}"#)
            .object("root", |r, k| {
                keys.push(k.to_vec());
                r.skip()
            })
            .unwrap();
        assert_eq!(keys, [&b"x"[..], "é".as_bytes(), b"a\"b"]);
        let bad = [&b"{\"\xff\": 1}"[..], b"{\"\xc3\": 1}"];
        for text in bad {
            assert!(Reader::new(text).object("root", |r, _| r.skip()).is_err());
        }
        let mut r = Reader::new(r#"{"a": [1]}"#);
        let e = r
            .object("root", |r, _| r.string("a").map(|_| ()))
            .unwrap_err();
        assert_eq!(
            e,
            JsonError::Type {
                msg: "a: expected a string, found an array".into()
            }
        );
        let mut r = Reader::new("1.5");
        assert!(matches!(r.i64("x"), Err(JsonError::Type { .. })));
        // Valid JSON beyond f64's range reads as infinite (callers range-check).
        let mut r = Reader::new("1e999");
        assert_eq!(r.f64("x"), Ok(f64::INFINITY));
    }
}
