//! A tokenizer and recursive-descent parser for the Python-literal subset mrcal writes
//! `.cameramodel` files in (and, since it is a superset of it, JSON): dicts, lists, tuples,
//! strings in either quote style, bytes literals, ints, floats, `True`/`False`/`None` (and JSON's
//! `true`/`false`/`null`), `#` comments and trailing commas. Nothing is ever evaluated.

/// A parsed literal with the 1-based line it starts on, for error messages.
#[derive(Clone, Debug, PartialEq)]
pub struct Node {
    pub line: usize,
    pub value: Value,
}

#[derive(Clone, Debug, PartialEq)]
pub enum Value {
    /// Keys in file order (duplicates are rejected by the parser).
    Dict(Vec<(String, Node)>),
    List(Vec<Node>),
    Tuple(Vec<Node>),
    Str(String),
    Bytes(Vec<u8>),
    Int(i64),
    Float(f64),
    Bool(bool),
    None,
}

impl Value {
    /// What this is, for "expected X, got Y" messages.
    pub fn kind(&self) -> &'static str {
        match self {
            Value::Dict(_) => "a dict",
            Value::List(_) => "a list",
            Value::Tuple(_) => "a tuple",
            Value::Str(_) => "a string",
            Value::Bytes(_) => "a bytes literal",
            Value::Int(_) => "an integer",
            Value::Float(_) => "a float",
            Value::Bool(_) => "a boolean",
            Value::None => "None",
        }
    }

    pub fn as_f64(&self) -> Option<f64> {
        match *self {
            Value::Int(i) => Some(i as f64),
            Value::Float(f) => Some(f),
            _ => None,
        }
    }

    /// List or tuple items.
    pub fn as_seq(&self) -> Option<&[Node]> {
        match self {
            Value::List(v) | Value::Tuple(v) => Some(v),
            _ => None,
        }
    }
}

impl Node {
    pub fn get(&self, key: &str) -> Option<&Node> {
        match &self.value {
            Value::Dict(items) => items.iter().find(|(k, _)| k == key).map(|(_, v)| v),
            _ => None,
        }
    }
}

/// A syntax error: line and message (the caller adds the file name).
#[derive(Clone, Debug, PartialEq)]
pub struct SyntaxError {
    pub line: usize,
    pub message: String,
}

fn err<T>(line: usize, message: impl Into<String>) -> Result<T, SyntaxError> {
    Err(SyntaxError {
        line,
        message: message.into(),
    })
}

/// Nesting deeper than this is rejected rather than risking the stack.
const MAX_DEPTH: usize = 64;

#[derive(Clone, Debug, PartialEq)]
enum Tok {
    Open(char),
    Close(char),
    Colon,
    Comma,
    Str(String),
    Bytes(Vec<u8>),
    /// A number's text, sign included; converted by the parser.
    Num(String),
    Ident(String),
    Eof,
}

fn describe(t: &Tok) -> String {
    match t {
        Tok::Open(c) | Tok::Close(c) => format!("'{c}'"),
        Tok::Colon => "':'".into(),
        Tok::Comma => "','".into(),
        Tok::Str(_) => "a string".into(),
        Tok::Bytes(_) => "a bytes literal".into(),
        Tok::Num(n) => format!("the number {n}"),
        Tok::Ident(i) => format!("'{i}'"),
        Tok::Eof => "the end of the file".into(),
    }
}

struct Lexer<'a> {
    src: &'a [u8],
    pos: usize,
    line: usize,
}

impl<'a> Lexer<'a> {
    fn peek_byte(&self) -> Option<u8> {
        self.src.get(self.pos).copied()
    }

    fn skip_space(&mut self) {
        while let Some(c) = self.peek_byte() {
            match c {
                b'\n' => {
                    self.line += 1;
                    self.pos += 1;
                }
                b' ' | b'\t' | b'\r' | b'\x0c' => self.pos += 1,
                b'#' => {
                    while let Some(c) = self.peek_byte() {
                        if c == b'\n' {
                            break;
                        }
                        self.pos += 1;
                    }
                }
                _ => break,
            }
        }
    }

    /// Next token and the line it starts on.
    fn next(&mut self) -> Result<(Tok, usize), SyntaxError> {
        self.skip_space();
        let line = self.line;
        let Some(c) = self.peek_byte() else {
            return Ok((Tok::Eof, line));
        };
        let tok = match c {
            b'{' | b'[' | b'(' => {
                self.pos += 1;
                Tok::Open(c as char)
            }
            b'}' | b']' | b')' => {
                self.pos += 1;
                Tok::Close(c as char)
            }
            b':' => {
                self.pos += 1;
                Tok::Colon
            }
            b',' => {
                self.pos += 1;
                Tok::Comma
            }
            b'\'' | b'"' => Tok::Str(self.string(false)?),
            b'0'..=b'9' | b'-' | b'+' | b'.' => self.number()?,
            c if c.is_ascii_alphabetic() || c == b'_' => {
                let start = self.pos;
                while self
                    .peek_byte()
                    .is_some_and(|c| c.is_ascii_alphanumeric() || c == b'_')
                {
                    self.pos += 1;
                }
                let word = std::str::from_utf8(&self.src[start..self.pos]).unwrap_or("");
                let quote = self.peek_byte();
                let is_prefix = matches!(quote, Some(b'\'') | Some(b'"'));
                match word {
                    "b" | "B" if is_prefix => Tok::Bytes(self.bytes_literal(false)?),
                    "br" | "Br" | "bR" | "BR" | "rb" | "rB" | "Rb" | "RB" if is_prefix => {
                        Tok::Bytes(self.bytes_literal(true)?)
                    }
                    "r" | "R" if is_prefix => Tok::Str(self.string(true)?),
                    "u" | "U" if is_prefix => Tok::Str(self.string(false)?),
                    _ => Tok::Ident(word.to_string()),
                }
            }
            other => {
                let shown = if other.is_ascii_graphic() {
                    format!("'{}'", other as char)
                } else {
                    format!("byte 0x{other:02x}")
                };
                return err(line, format!("unexpected character {shown}"));
            }
        };
        Ok((tok, line))
    }

    fn number(&mut self) -> Result<Tok, SyntaxError> {
        let start = self.pos;
        if matches!(self.peek_byte(), Some(b'-') | Some(b'+')) {
            self.pos += 1;
        }
        while let Some(c) = self.peek_byte() {
            let after_e = self.pos > start && matches!(self.src[self.pos - 1], b'e' | b'E');
            if c.is_ascii_digit()
                || c == b'.'
                || c == b'e'
                || c == b'E'
                || c == b'_'
                || ((c == b'-' || c == b'+') && after_e)
            {
                self.pos += 1;
            } else {
                break;
            }
        }
        // A sign before a word: `-inf`, `+nan` (what Python prints for non-finite floats).
        if self.pos == start + 1 && self.peek_byte().is_some_and(|c| c.is_ascii_alphabetic()) {
            while self.peek_byte().is_some_and(|c| c.is_ascii_alphanumeric()) {
                self.pos += 1;
            }
            let word = String::from_utf8_lossy(&self.src[start..self.pos]).into_owned();
            return err(self.line, format!("'{word}' is not a finite number"));
        }
        let text = String::from_utf8_lossy(&self.src[start..self.pos]).replace('_', "");
        Ok(Tok::Num(text))
    }

    /// The quoted body starting at the quote under `pos`, as raw bytes with escapes resolved.
    fn quoted(&mut self, raw: bool, bytes: bool) -> Result<Vec<u8>, SyntaxError> {
        let start_line = self.line;
        let q = self.src[self.pos];
        // Triple quotes.
        let triple = self.src.get(self.pos..self.pos + 3) == Some(&[q, q, q][..]);
        self.pos += if triple { 3 } else { 1 };
        let mut out = Vec::new();
        loop {
            let Some(c) = self.peek_byte() else {
                return err(
                    start_line,
                    format!(
                        "unterminated string: expected a closing {} before the end of the file",
                        q as char
                    ),
                );
            };
            if c == q {
                if !triple {
                    self.pos += 1;
                    return Ok(out);
                }
                if self.src.get(self.pos..self.pos + 3) == Some(&[q, q, q][..]) {
                    self.pos += 3;
                    return Ok(out);
                }
            }
            if c == b'\n' {
                if !triple {
                    return err(
                        start_line,
                        format!(
                            "unterminated string: expected a closing {} on the same line",
                            q as char
                        ),
                    );
                }
                self.line += 1;
            }
            if bytes && c >= 0x80 {
                return err(self.line, "bytes literal holds a non-ASCII character");
            }
            if c == b'\\' && !raw {
                self.pos += 1;
                let Some(e) = self.peek_byte() else { continue };
                self.pos += 1;
                match e {
                    b'\\' => out.push(b'\\'),
                    b'\'' => out.push(b'\''),
                    b'"' => out.push(b'"'),
                    b'n' => out.push(b'\n'),
                    b't' => out.push(b'\t'),
                    b'r' => out.push(b'\r'),
                    b'a' => out.push(0x07),
                    b'b' => out.push(0x08),
                    b'f' => out.push(0x0c),
                    b'v' => out.push(0x0b),
                    b'0'..=b'7' => {
                        let mut v = (e - b'0') as u32;
                        for _ in 0..2 {
                            match self.peek_byte() {
                                Some(d @ b'0'..=b'7') => {
                                    v = v * 8 + (d - b'0') as u32;
                                    self.pos += 1;
                                }
                                _ => break,
                            }
                        }
                        self.push_code(&mut out, v, bytes)?;
                    }
                    b'\n' => self.line += 1,
                    b'x' => {
                        let v = self.hex(2)?;
                        self.push_code(&mut out, v, bytes)?;
                    }
                    b'u' if !bytes => {
                        let v = self.hex(4)?;
                        self.push_code(&mut out, v, false)?;
                    }
                    b'U' if !bytes => {
                        let v = self.hex(8)?;
                        self.push_code(&mut out, v, false)?;
                    }
                    other => {
                        // Python keeps unknown escapes verbatim.
                        out.push(b'\\');
                        out.push(other);
                    }
                }
                continue;
            }
            out.push(c);
            self.pos += 1;
        }
    }

    fn hex(&mut self, n: usize) -> Result<u32, SyntaxError> {
        let digits = self.src.get(self.pos..self.pos + n).unwrap_or(&[]);
        let text = std::str::from_utf8(digits).unwrap_or("");
        match (text.len() == n)
            .then(|| u32::from_str_radix(text, 16).ok())
            .flatten()
        {
            Some(v) => {
                self.pos += n;
                Ok(v)
            }
            None => err(
                self.line,
                format!("expected {n} hex digits after the escape"),
            ),
        }
    }

    fn push_code(&self, out: &mut Vec<u8>, v: u32, bytes: bool) -> Result<(), SyntaxError> {
        if bytes {
            match u8::try_from(v) {
                Ok(b) => out.push(b),
                Err(_) => return err(self.line, "escape out of range in a bytes literal"),
            }
        } else {
            match char::from_u32(v) {
                Some(ch) => out.extend_from_slice(ch.encode_utf8(&mut [0; 4]).as_bytes()),
                None => return err(self.line, format!("invalid character code {v:#x}")),
            }
        }
        Ok(())
    }

    fn string(&mut self, raw: bool) -> Result<String, SyntaxError> {
        let line = self.line;
        let b = self.quoted(raw, false)?;
        String::from_utf8(b).or_else(|_| err(line, "string is not valid UTF-8"))
    }

    fn bytes_literal(&mut self, raw: bool) -> Result<Vec<u8>, SyntaxError> {
        self.quoted(raw, true)
    }
}

struct Parser<'a> {
    lex: Lexer<'a>,
    tok: Tok,
    line: usize,
}

impl<'a> Parser<'a> {
    fn advance(&mut self) -> Result<(), SyntaxError> {
        let (t, l) = self.lex.next()?;
        self.tok = t;
        self.line = l;
        Ok(())
    }

    fn value(&mut self, depth: usize) -> Result<Node, SyntaxError> {
        if depth > MAX_DEPTH {
            return err(self.line, format!("nesting deeper than {MAX_DEPTH} levels"));
        }
        let line = self.line;
        let tok = std::mem::replace(&mut self.tok, Tok::Eof);
        let value = match tok {
            Tok::Open('{') => {
                self.advance()?;
                let mut items: Vec<(String, Node)> = Vec::new();
                loop {
                    if self.tok == Tok::Close('}') {
                        break;
                    }
                    let key_line = self.line;
                    let key = match std::mem::replace(&mut self.tok, Tok::Eof) {
                        Tok::Str(s) => s,
                        other => {
                            return err(
                                key_line,
                                format!("expected a string key or '}}', got {}", describe(&other)),
                            );
                        }
                    };
                    if items.iter().any(|(k, _)| *k == key) {
                        return err(key_line, format!("duplicate key '{key}'"));
                    }
                    self.advance()?;
                    if self.tok != Tok::Colon {
                        return err(
                            self.line,
                            format!(
                                "expected ':' after key '{key}', got {}",
                                describe(&self.tok)
                            ),
                        );
                    }
                    self.advance()?;
                    let v = self.value(depth + 1)?;
                    items.push((key, v));
                    match &self.tok {
                        Tok::Comma => self.advance()?,
                        Tok::Close('}') => break,
                        other => {
                            return err(
                                self.line,
                                format!(
                                    "expected ',' or '}}' in the dict opened on line {line}, got {}",
                                    describe(other)
                                ),
                            );
                        }
                    }
                }
                Value::Dict(items)
            }
            Tok::Open(open @ ('[' | '(')) => {
                let close = if open == '[' { ']' } else { ')' };
                self.advance()?;
                let mut items = Vec::new();
                let mut saw_comma = false;
                loop {
                    if self.tok == Tok::Close(close) {
                        break;
                    }
                    items.push(self.value(depth + 1)?);
                    match &self.tok {
                        Tok::Comma => {
                            saw_comma = true;
                            self.advance()?
                        }
                        Tok::Close(c) if *c == close => break,
                        other => {
                            return err(
                                self.line,
                                format!(
                                    "expected ',' or '{close}' in the {} opened on line {line}, got {}",
                                    if open == '[' { "list" } else { "tuple" },
                                    describe(other)
                                ),
                            );
                        }
                    }
                }
                if open == '[' {
                    Value::List(items)
                } else if items.len() == 1 && !saw_comma {
                    // `(x)` is just x in Python.
                    return self.finish(items.pop().expect("one item"));
                } else {
                    Value::Tuple(items)
                }
            }
            Tok::Str(s) => Value::Str(s),
            Tok::Bytes(b) => Value::Bytes(b),
            Tok::Num(text) => number(&text, line)?,
            Tok::Ident(w) => match w.as_str() {
                "True" | "true" => Value::Bool(true),
                "False" | "false" => Value::Bool(false),
                "None" | "null" => Value::None,
                "nan" | "NaN" | "inf" | "Infinity" => {
                    return err(line, format!("'{w}' is not a finite number"));
                }
                _ => {
                    return err(
                        line,
                        format!(
                            "expected a literal value, got the name '{w}' (code is never evaluated)"
                        ),
                    );
                }
            },
            other => {
                return err(line, format!("expected a value, got {}", describe(&other)));
            }
        };
        self.advance()?;
        Ok(Node { line, value })
    }

    /// Called after a parenthesised single value: consumes the ')'.
    fn finish(&mut self, node: Node) -> Result<Node, SyntaxError> {
        self.advance()?;
        Ok(node)
    }
}

fn number(text: &str, line: usize) -> Result<Value, SyntaxError> {
    let is_float = text.contains(['.', 'e', 'E']);
    if !is_float {
        return match text.parse::<i64>() {
            Ok(i) => Ok(Value::Int(i)),
            Err(_)
                if text
                    .trim_start_matches(['-', '+'])
                    .bytes()
                    .all(|c| c.is_ascii_digit())
                    && text.len() > 1 =>
            {
                err(line, format!("integer {text} does not fit in 64 bits"))
            }
            Err(_) => err(line, format!("malformed number '{text}'")),
        };
    }
    match text.parse::<f64>() {
        Ok(f) if f.is_finite() => Ok(Value::Float(f)),
        Ok(_) => err(
            line,
            format!("number {text} overflows a 64-bit float (largest is about 1.8e308)"),
        ),
        Err(_) => err(line, format!("malformed number '{text}'")),
    }
}

/// Parses one literal that must make up the whole text.
pub fn parse(text: &str) -> Result<Node, SyntaxError> {
    let mut p = Parser {
        lex: Lexer {
            src: text.as_bytes(),
            pos: 0,
            line: 1,
        },
        tok: Tok::Eof,
        line: 1,
    };
    p.advance()?;
    if p.tok == Tok::Eof {
        return err(p.line, "empty file: expected a dict");
    }
    let node = p.value(0)?;
    if p.tok != Tok::Eof {
        return err(
            p.line,
            format!(
                "expected the end of the file after the value, got {}",
                describe(&p.tok)
            ),
        );
    }
    Ok(node)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_mrcal_style_literal() {
        let text = "# comment\n{\n 'a': [1, -2.5e-3, .5,],\n \"b\": (1, 2),\n 'c': b'x\\x00\\'y',\n 'd': None, 'e': True, # trailing\n}\n";
        let n = parse(text).unwrap();
        let a = n.get("a").unwrap();
        assert_eq!(a.line, 3);
        let a = a.value.as_seq().unwrap();
        assert_eq!(a[0].value, Value::Int(1));
        assert_eq!(a[1].value, Value::Float(-2.5e-3));
        assert_eq!(a[2].value, Value::Float(0.5));
        assert_eq!(n.get("b").unwrap().value.as_seq().unwrap().len(), 2);
        assert_eq!(n.get("c").unwrap().value, Value::Bytes(b"x\0'y".to_vec()));
        assert_eq!(n.get("d").unwrap().value, Value::None);
        assert_eq!(n.get("e").unwrap().value, Value::Bool(true));
    }

    #[test]
    fn errors_name_line_and_expectation() {
        let e = parse("{\n 'a': [1, 2\n").unwrap_err();
        assert_eq!(e.line, 3);
        assert!(e.message.contains("expected ',' or ']'"), "{}", e.message);
        let e = parse("{'a': 1e400}").unwrap_err();
        assert!(e.message.contains("overflows"), "{}", e.message);
        let e = parse("{'a': __import__('os')}").unwrap_err();
        assert!(e.message.contains("never evaluated"), "{}", e.message);
        let e = parse("{'a': [1, -inf]}").unwrap_err();
        assert!(
            e.message.contains("'-inf' is not a finite number"),
            "{}",
            e.message
        );
        let e = parse("{'a': 'abc}").unwrap_err();
        assert!(e.message.contains("unterminated string"), "{}", e.message);
        let e = parse(&"[".repeat(1000)).unwrap_err();
        assert!(e.message.contains("nesting"), "{}", e.message);
    }
}
