//! A small validating JSON pull reader, built for `traj_data.json`.
//!
//! ALFRED's files are pretty-printed with four-space indentation: about
//! three quarters of the 1.3 GB are spaces, and most of the rest are the
//! `images` list and the RLE `mask`s that no stage reads. serde_json skips
//! those a byte at a time; this reader skips runs of spaces eight bytes at a
//! time and validates skipped values without building them, so the whole
//! file is still checked against the JSON grammar (RFC 8259), including a
//! nesting limit of [`MAX_DEPTH`]. The input must already be valid UTF-8.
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

const SPACES: u64 = 0x2020_2020_2020_2020;

impl<'a> Reader<'a> {
    /// A reader at the start of `text`.
    pub fn new(text: &'a str) -> Self {
        Reader {
            b: text.as_bytes(),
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

    /// Skips white space; runs of spaces go eight bytes at a time.
    #[inline]
    fn ws(&mut self) {
        let b = self.b;
        loop {
            match b.get(self.i) {
                Some(b' ') => {
                    self.i += 1;
                    while self.i + 8 <= b.len() {
                        let w =
                            u64::from_le_bytes(b[self.i..self.i + 8].try_into().expect("8 bytes"));
                        let x = w ^ SPACES;
                        if x != 0 {
                            self.i += (x.trailing_zeros() / 8) as usize;
                            break;
                        }
                        self.i += 8;
                    }
                }
                Some(b'\n' | b'\t' | b'\r') => self.i += 1,
                _ => return,
            }
        }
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
            return self.syntax(format!("nesting deeper than {MAX_DEPTH}"));
        }
        Ok(())
    }

    /// Reads an object, calling `f(reader, key)` for every member; `f` must
    /// consume the member's value (read it or [`Reader::skip`] it).
    pub fn object(
        &mut self,
        what: &str,
        mut f: impl FnMut(&mut Self, &str) -> Result<()>,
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
            let key = self.string_raw()?;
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
        self.expect_kind(Kind::String, what)?;
        Ok(self.string_raw()?.into_owned())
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
        let base = self.depth;
        let mut stack: u128 = 0;
        let mut open = 0usize;
        loop {
            // A value.
            self.ws();
            match self.b.get(self.i) {
                Some(b'"') => self.skip_string()?,
                Some(b'-' | b'0'..=b'9') => self.skip_number()?,
                Some(b'[' | b'{') => {
                    let is_obj = self.b[self.i] == b'{';
                    if base + open + 1 > MAX_DEPTH {
                        return self.syntax(format!("nesting deeper than {MAX_DEPTH}"));
                    }
                    stack = (stack << 1) | is_obj as u128;
                    open += 1;
                    self.i += 1;
                    self.ws();
                    let close = if is_obj { b'}' } else { b']' };
                    if self.b.get(self.i) == Some(&close) {
                        self.i += 1;
                        stack >>= 1;
                        open -= 1;
                    } else if is_obj {
                        self.key()?;
                        continue;
                    } else {
                        continue;
                    }
                }
                Some(b't') if self.b[self.i..].starts_with(b"true") => self.i += 4,
                Some(b'f') if self.b[self.i..].starts_with(b"false") => self.i += 5,
                Some(b'n') if self.b[self.i..].starts_with(b"null") => self.i += 4,
                Some(_) => return self.syntax("expected a value"),
                None => return self.syntax("unexpected end of input, expected a value"),
            }
            // After a value: close containers or move to the next element.
            loop {
                if open == 0 {
                    return Ok(());
                }
                self.ws();
                let is_obj = stack & 1 == 1;
                match self.b.get(self.i) {
                    Some(b',') => {
                        self.i += 1;
                        if is_obj {
                            self.ws();
                            self.key()?;
                        }
                        break;
                    }
                    Some(b'}') if is_obj => {}
                    Some(b']') if !is_obj => {}
                    _ if is_obj => return self.syntax("expected ',' or '}'"),
                    _ => return self.syntax("expected ',' or ']'"),
                }
                self.i += 1;
                stack >>= 1;
                open -= 1;
            }
        }
    }

    /// Skips an object key and its colon (cursor at the key).
    #[inline]
    fn key(&mut self) -> Result<()> {
        if self.b.get(self.i) != Some(&b'"') {
            return self.syntax("expected a string key");
        }
        self.skip_string()?;
        self.ws();
        if self.b.get(self.i) != Some(&b':') {
            return self.syntax("expected ':'");
        }
        self.i += 1;
        Ok(())
    }

    /// Consumes a number token (at the cursor) and returns its text.
    fn number_raw(&mut self) -> Result<&'a str> {
        let start = self.i;
        self.skip_number()?;
        // The token is ASCII, so this slice is valid UTF-8.
        Ok(std::str::from_utf8(&self.b[start..self.i]).expect("ASCII number"))
    }

    /// Consumes a number token (at the cursor), checking its grammar.
    #[inline]
    fn skip_number(&mut self) -> Result<()> {
        let b = self.b;
        let mut i = self.i;
        if b.get(i) == Some(&b'-') {
            i += 1;
        }
        match b.get(i) {
            Some(b'0') => i += 1,
            Some(b'1'..=b'9') => {
                i += 1;
                while matches!(b.get(i), Some(b'0'..=b'9')) {
                    i += 1;
                }
            }
            _ => {
                self.i = i;
                return self.syntax("invalid number");
            }
        }
        if b.get(i) == Some(&b'.') {
            i += 1;
            if !matches!(b.get(i), Some(b'0'..=b'9')) {
                self.i = i;
                return self.syntax("invalid number: digit expected after '.'");
            }
            while matches!(b.get(i), Some(b'0'..=b'9')) {
                i += 1;
            }
        }
        if matches!(b.get(i), Some(b'e' | b'E')) {
            i += 1;
            if matches!(b.get(i), Some(b'+' | b'-')) {
                i += 1;
            }
            if !matches!(b.get(i), Some(b'0'..=b'9')) {
                self.i = i;
                return self.syntax("invalid number: digit expected in exponent");
            }
            while matches!(b.get(i), Some(b'0'..=b'9')) {
                i += 1;
            }
        }
        self.i = i;
        Ok(())
    }

    /// Skips a string (cursor on its opening quote), checking escapes and
    /// that no raw control character appears.
    fn skip_string(&mut self) -> Result<()> {
        let b = self.b;
        let mut i = self.i + 1;
        loop {
            match b.get(i) {
                Some(b'"') => {
                    self.i = i + 1;
                    return Ok(());
                }
                Some(b'\\') => {
                    i = self.escape(i)?.0;
                }
                Some(c) if *c < 0x20 => {
                    self.i = i;
                    return self.syntax("control character in string");
                }
                Some(_) => i += 1,
                None => {
                    self.i = i;
                    return self.syntax("unterminated string");
                }
            }
        }
    }

    /// Checks the escape at `i` (a backslash); returns the index after it
    /// and the code unit it stands for.
    fn escape(&mut self, i: usize) -> Result<(usize, u32)> {
        let b = self.b;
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
                    .and_then(|h| std::str::from_utf8(h).ok());
                match hex.and_then(|h| {
                    u32::from_str_radix(h, 16)
                        .ok()
                        .filter(|_| h.bytes().all(|c| c.is_ascii_hexdigit()))
                }) {
                    Some(v) => return Ok((i + 6, v)),
                    None => {
                        self.i = i;
                        return self.syntax("invalid \\u escape");
                    }
                }
            }
            _ => {
                self.i = i;
                return self.syntax("invalid escape");
            }
        };
        Ok((i + 2, unit))
    }

    /// Reads a string (cursor on its opening quote), borrowing it when it
    /// has no escapes.
    fn string_raw(&mut self) -> Result<Cow<'a, str>> {
        let b = self.b;
        let start = self.i + 1;
        let mut i = start;
        loop {
            match b.get(i) {
                Some(b'"') => {
                    self.i = i + 1;
                    // Quotes are ASCII, so the slice is on char boundaries.
                    return Ok(Cow::Borrowed(
                        std::str::from_utf8(&b[start..i]).expect("UTF-8 input"),
                    ));
                }
                Some(b'\\') => break,
                Some(c) if *c < 0x20 => {
                    self.i = i;
                    return self.syntax("control character in string");
                }
                Some(_) => i += 1,
                None => {
                    self.i = i;
                    return self.syntax("unterminated string");
                }
            }
        }
        let mut out = String::from(std::str::from_utf8(&b[start..i]).expect("UTF-8 input"));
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
                    while matches!(b.get(i), Some(c) if *c != b'"' && *c != b'\\' && *c >= 0x20) {
                        i += 1;
                    }
                    out.push_str(std::str::from_utf8(&b[run..i]).expect("UTF-8 input"));
                }
                None => {
                    self.i = i;
                    return self.syntax("unterminated string");
                }
            }
        }
    }
}

/// Checks that `text` is one JSON value (for telling a type error from a
/// syntax error further on).
pub fn validate(text: &str) -> Result<()> {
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
            seen.push(k.to_string());
            match k {
                "s" => assert_eq!(r.string("s")?, "a\nb"),
                "n" => assert_eq!(r.i64("n")?, -2),
                "f" => assert_eq!(r.f64("f")?, 0.475),
                "b" => assert!(r.bool("b")?),
                "z" => assert_eq!(r.opt_string("z")?, None),
                "l" => {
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
