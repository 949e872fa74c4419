//! A small XML-RPC codec: methodCall, methodResponse and fault with the value types the FR5
//! controller uses (int/i4, double, boolean, string, array, struct).
//!
//! Hand-written on purpose: the controller is the only peer, the subset is small, and the
//! decoder must survive hostile input (a wrong controller, a fuzzing proxy, a test) with a
//! clear error, never a panic or an unbounded allocation. It rejects DOCTYPE (no entity
//! expansion), limits nesting depth, and accepts only UTF-8.

use std::fmt::Write as _;

/// Deepest array/struct nesting accepted; the controller never nests deeper than 2.
pub const MAX_DEPTH: usize = 16;
/// Largest document accepted by the decoder (the HTTP layer enforces the same bound).
pub const MAX_DOCUMENT_BYTES: usize = 1 << 20;

/// An XML-RPC value.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    Int(i32),
    Double(f64),
    Bool(bool),
    Str(String),
    Array(Vec<Value>),
    Struct(Vec<(String, Value)>),
}

impl Value {
    pub fn type_name(&self) -> &'static str {
        match self {
            Value::Int(_) => "int",
            Value::Double(_) => "double",
            Value::Bool(_) => "boolean",
            Value::Str(_) => "string",
            Value::Array(_) => "array",
            Value::Struct(_) => "struct",
        }
    }

    pub fn as_i32(&self) -> Option<i32> {
        match self {
            Value::Int(v) => Some(*v),
            _ => None,
        }
    }

    /// Numbers as f64: the controller sometimes answers an int where a double is documented
    /// (a whole-degree joint), so both are accepted for numeric payloads.
    pub fn as_f64(&self) -> Option<f64> {
        match self {
            Value::Int(v) => Some(f64::from(*v)),
            Value::Double(v) => Some(*v),
            _ => None,
        }
    }

    pub fn as_array(&self) -> Option<&[Value]> {
        match self {
            Value::Array(v) => Some(v),
            _ => None,
        }
    }

    pub fn as_str(&self) -> Option<&str> {
        match self {
            Value::Str(s) => Some(s),
            _ => None,
        }
    }

    pub fn member(&self, name: &str) -> Option<&Value> {
        match self {
            Value::Struct(m) => m.iter().find(|(k, _)| k == name).map(|(_, v)| v),
            _ => None,
        }
    }

    /// A flat array of doubles.
    pub fn doubles(values: &[f64]) -> Value {
        Value::Array(values.iter().map(|v| Value::Double(*v)).collect())
    }
}

/// A decoded methodResponse.
#[derive(Debug, Clone, PartialEq)]
pub enum Response {
    /// The single return value.
    Value(Value),
    /// An XML-RPC fault (the controller uses -506 for an unknown method, -502 for a wrong
    /// number of parameters).
    Fault { code: i32, message: String },
}

/// A decoded methodCall (used by the emulator).
#[derive(Debug, Clone, PartialEq)]
pub struct Call {
    pub method: String,
    pub params: Vec<Value>,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum XmlRpcError {
    #[error("document is not UTF-8 (at byte {0})")]
    NotUtf8(usize),
    #[error("document of {0} bytes exceeds the {MAX_DOCUMENT_BYTES}-byte limit")]
    TooLarge(usize),
    #[error("document ends early: {0}")]
    Truncated(&'static str),
    #[error("malformed XML at byte {at}: {what}")]
    Malformed { at: usize, what: String },
    #[error("nesting deeper than {MAX_DEPTH}")]
    TooDeep,
    #[error("expected {expected} at byte {at}, found {found}")]
    Unexpected {
        at: usize,
        expected: String,
        found: String,
    },
    #[error("invalid {kind} value {text:?}")]
    BadScalar { kind: &'static str, text: String },
    #[error("fault without an int faultCode and a string faultString")]
    BadFault,
    #[error("cannot encode a non-finite double ({0})")]
    NonFinite(f64),
    #[error("DOCTYPE declarations are not accepted")]
    Doctype,
}

// ------------------------------------------------------------------------------------ encoding

fn escape_into(out: &mut String, s: &str) {
    for c in s.chars() {
        match c {
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '&' => out.push_str("&amp;"),
            '"' => out.push_str("&quot;"),
            '\r' => out.push_str("&#13;"),
            c => out.push(c),
        }
    }
}

fn encode_value(out: &mut String, v: &Value, depth: usize) -> Result<(), XmlRpcError> {
    if depth > MAX_DEPTH {
        return Err(XmlRpcError::TooDeep);
    }
    out.push_str("<value>");
    match v {
        Value::Int(i) => {
            let _ = write!(out, "<int>{i}</int>");
        }
        Value::Double(d) => {
            if !d.is_finite() {
                return Err(XmlRpcError::NonFinite(*d));
            }
            // Rust's Display never uses an exponent, which XML-RPC forbids.
            let _ = write!(out, "<double>{d}</double>");
        }
        Value::Bool(b) => {
            let _ = write!(out, "<boolean>{}</boolean>", u8::from(*b));
        }
        Value::Str(s) => {
            out.push_str("<string>");
            escape_into(out, s);
            out.push_str("</string>");
        }
        Value::Array(items) => {
            out.push_str("<array><data>");
            for item in items {
                encode_value(out, item, depth + 1)?;
            }
            out.push_str("</data></array>");
        }
        Value::Struct(members) => {
            out.push_str("<struct>");
            for (name, item) in members {
                out.push_str("<member><name>");
                escape_into(out, name);
                out.push_str("</name>");
                encode_value(out, item, depth + 1)?;
                out.push_str("</member>");
            }
            out.push_str("</struct>");
        }
    }
    out.push_str("</value>");
    Ok(())
}

/// Encodes a methodCall document.
pub fn encode_call(method: &str, params: &[Value]) -> Result<String, XmlRpcError> {
    let mut out = String::with_capacity(128 + 64 * params.len());
    out.push_str("<?xml version=\"1.0\"?>\n<methodCall><methodName>");
    escape_into(&mut out, method);
    out.push_str("</methodName><params>");
    for p in params {
        out.push_str("<param>");
        encode_value(&mut out, p, 0)?;
        out.push_str("</param>");
    }
    out.push_str("</params></methodCall>\n");
    Ok(out)
}

/// Encodes a successful methodResponse.
pub fn encode_response(value: &Value) -> Result<String, XmlRpcError> {
    let mut out = String::from("<?xml version=\"1.0\"?>\n<methodResponse><params><param>");
    encode_value(&mut out, value, 0)?;
    out.push_str("</param></params></methodResponse>\n");
    Ok(out)
}

/// Encodes a fault methodResponse.
pub fn encode_fault(code: i32, message: &str) -> String {
    let v = Value::Struct(vec![
        ("faultCode".into(), Value::Int(code)),
        ("faultString".into(), Value::Str(message.into())),
    ]);
    let mut out = String::from("<?xml version=\"1.0\"?>\n<methodResponse><fault>");
    // Cannot fail: no doubles, depth 1.
    let _ = encode_value(&mut out, &v, 0);
    out.push_str("</fault></methodResponse>\n");
    out
}

// ------------------------------------------------------------------------------------ decoding

#[derive(Debug, Clone, PartialEq)]
enum Tok {
    Open(String),
    Close(String),
    /// `<name/>`
    Empty(String),
    Text(String),
    Eof,
}

impl Tok {
    fn describe(&self) -> String {
        match self {
            Tok::Open(n) => format!("<{n}>"),
            Tok::Close(n) => format!("</{n}>"),
            Tok::Empty(n) => format!("<{n}/>"),
            Tok::Text(t) => format!("text {:?}", truncate(t, 24)),
            Tok::Eof => "end of document".into(),
        }
    }
}

fn truncate(s: &str, n: usize) -> String {
    s.chars().take(n).collect()
}

struct Lexer<'a> {
    src: &'a str,
    pos: usize,
    peeked: Option<(usize, Tok)>,
}

impl<'a> Lexer<'a> {
    fn new(src: &'a str) -> Self {
        Self {
            src,
            pos: 0,
            peeked: None,
        }
    }

    fn malformed(&self, at: usize, what: &str) -> XmlRpcError {
        XmlRpcError::Malformed {
            at,
            what: what.into(),
        }
    }

    fn rest(&self) -> &'a str {
        &self.src[self.pos..]
    }

    fn skip_past(&mut self, end: &str, what: &'static str) -> Result<(), XmlRpcError> {
        match self.rest().find(end) {
            Some(i) => {
                self.pos += i + end.len();
                Ok(())
            }
            None => Err(XmlRpcError::Truncated(what)),
        }
    }

    fn lex(&mut self) -> Result<(usize, Tok), XmlRpcError> {
        loop {
            let start = self.pos;
            let rest = self.rest();
            if rest.is_empty() {
                return Ok((start, Tok::Eof));
            }
            if !rest.starts_with('<') {
                let end = rest.find('<').unwrap_or(rest.len());
                let raw = &rest[..end];
                self.pos += end;
                return Ok((start, Tok::Text(unescape(raw, start)?)));
            }
            if rest.starts_with("<?") {
                self.skip_past("?>", "processing instruction")?;
                continue;
            }
            if rest.starts_with("<!--") {
                self.skip_past("-->", "comment")?;
                continue;
            }
            if let Some(body) = rest.strip_prefix("<![CDATA[") {
                let end = body.find("]]>").ok_or(XmlRpcError::Truncated("CDATA section"))?;
                let text = body[..end].to_string();
                self.pos += "<![CDATA[".len() + end + 3;
                return Ok((start, Tok::Text(text)));
            }
            if rest.starts_with("<!") {
                return Err(XmlRpcError::Doctype);
            }
            let close = rest.starts_with("</");
            let name_start = if close { 2 } else { 1 };
            let mut end_of_tag = None;
            let mut quote: Option<char> = None;
            for (i, c) in rest.char_indices().skip(name_start) {
                match (quote, c) {
                    (Some(q), c) if c == q => quote = None,
                    (Some(_), _) => {}
                    (None, '"') | (None, '\'') => quote = Some(c),
                    (None, '<') => return Err(self.malformed(start + i, "'<' inside a tag")),
                    (None, '>') => {
                        end_of_tag = Some(i);
                        break;
                    }
                    _ => {}
                }
            }
            let end = end_of_tag.ok_or(XmlRpcError::Truncated("tag"))?;
            let inner = &rest[name_start..end];
            self.pos += end + 1;
            let self_closing = !close && inner.ends_with('/');
            let inner = inner.strip_suffix('/').unwrap_or(inner);
            let name = inner
                .split(|c: char| c.is_ascii_whitespace())
                .next()
                .unwrap_or("");
            if name.is_empty()
                || !name
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-' || c == '.' || c == ':')
            {
                return Err(self.malformed(start, "bad element name"));
            }
            let name = name.to_string();
            return Ok((
                start,
                if close {
                    Tok::Close(name)
                } else if self_closing {
                    Tok::Empty(name)
                } else {
                    Tok::Open(name)
                },
            ));
        }
    }

    fn peek(&mut self) -> Result<&(usize, Tok), XmlRpcError> {
        if self.peeked.is_none() {
            let t = self.lex()?;
            self.peeked = Some(t);
        }
        // Just filled.
        self.peeked.as_ref().ok_or(XmlRpcError::Truncated("token"))
    }

    fn next(&mut self) -> Result<(usize, Tok), XmlRpcError> {
        match self.peeked.take() {
            Some(t) => Ok(t),
            None => self.lex(),
        }
    }

    /// Next token, skipping whitespace-only text (insignificant between structural tags).
    fn next_structural(&mut self) -> Result<(usize, Tok), XmlRpcError> {
        loop {
            let t = self.next()?;
            match &t.1 {
                Tok::Text(s) if s.trim().is_empty() => continue,
                _ => return Ok(t),
            }
        }
    }

    fn peek_structural(&mut self) -> Result<Tok, XmlRpcError> {
        loop {
            let is_ws = matches!(&self.peek()?.1, Tok::Text(s) if s.trim().is_empty());
            if is_ws {
                self.next()?;
                continue;
            }
            return Ok(self.peek()?.1.clone());
        }
    }

    fn expect_open(&mut self, name: &str) -> Result<(), XmlRpcError> {
        let (at, t) = self.next_structural()?;
        match t {
            Tok::Open(n) if n == name => Ok(()),
            Tok::Eof => Err(XmlRpcError::Truncated("document")),
            other => Err(unexpected(at, &format!("<{name}>"), &other)),
        }
    }

    fn expect_close(&mut self, name: &str) -> Result<(), XmlRpcError> {
        let (at, t) = self.next_structural()?;
        match t {
            Tok::Close(n) if n == name => Ok(()),
            Tok::Eof => Err(XmlRpcError::Truncated("document")),
            other => Err(unexpected(at, &format!("</{name}>"), &other)),
        }
    }

    /// Text content up to `</name>` (the open tag already consumed); empty when none.
    fn text_until_close(&mut self, name: &str) -> Result<String, XmlRpcError> {
        let mut text = String::new();
        loop {
            let (at, t) = self.next()?;
            match t {
                Tok::Text(s) => text.push_str(&s),
                Tok::Close(n) if n == name => return Ok(text),
                Tok::Eof => return Err(XmlRpcError::Truncated("text element")),
                other => return Err(unexpected(at, &format!("text or </{name}>"), &other)),
            }
        }
    }

    fn expect_eof(&mut self) -> Result<(), XmlRpcError> {
        let (at, t) = self.next_structural()?;
        match t {
            Tok::Eof => Ok(()),
            other => Err(unexpected(at, "end of document", &other)),
        }
    }
}

fn unexpected(at: usize, expected: &str, found: &Tok) -> XmlRpcError {
    XmlRpcError::Unexpected {
        at,
        expected: expected.into(),
        found: found.describe(),
    }
}

fn unescape(raw: &str, at: usize) -> Result<String, XmlRpcError> {
    if !raw.contains('&') {
        return Ok(raw.to_string());
    }
    let mut out = String::with_capacity(raw.len());
    let mut rest = raw;
    while let Some(i) = rest.find('&') {
        out.push_str(&rest[..i]);
        let after = &rest[i + 1..];
        let semi = after
            .find(';')
            .filter(|s| *s <= 10)
            .ok_or_else(|| XmlRpcError::Malformed {
                at: at + (raw.len() - rest.len()) + i,
                what: "unterminated entity".into(),
            })?;
        let ent = &after[..semi];
        let c = match ent {
            "lt" => '<',
            "gt" => '>',
            "amp" => '&',
            "quot" => '"',
            "apos" => '\'',
            _ => {
                let code = if let Some(hex) = ent.strip_prefix("#x").or_else(|| ent.strip_prefix("#X")) {
                    u32::from_str_radix(hex, 16).ok()
                } else if let Some(dec) = ent.strip_prefix('#') {
                    dec.parse::<u32>().ok()
                } else {
                    None
                };
                code.and_then(char::from_u32)
                    .ok_or_else(|| XmlRpcError::Malformed {
                        at: at + (raw.len() - rest.len()) + i,
                        what: format!("unknown entity &{};", truncate(ent, 12)),
                    })?
            }
        };
        out.push(c);
        rest = &after[semi + 1..];
    }
    out.push_str(rest);
    Ok(out)
}

fn parse_scalar(kind: &'static str, text: &str) -> Result<Value, XmlRpcError> {
    let t = text.trim();
    let bad = || XmlRpcError::BadScalar {
        kind,
        text: truncate(text, 40),
    };
    match kind {
        "int" => t.parse::<i32>().map(Value::Int).map_err(|_| bad()),
        "double" => {
            // Rust accepts "inf"/"NaN"; XML-RPC does not, and a NaN joint is never usable.
            let ok_chars = !t.is_empty()
                && t.chars()
                    .all(|c| c.is_ascii_digit() || matches!(c, '+' | '-' | '.' | 'e' | 'E'));
            let v = if ok_chars { t.parse::<f64>().ok() } else { None };
            match v {
                Some(v) if v.is_finite() => Ok(Value::Double(v)),
                _ => Err(bad()),
            }
        }
        "boolean" => match t {
            "0" => Ok(Value::Bool(false)),
            "1" => Ok(Value::Bool(true)),
            _ => Err(bad()),
        },
        _ => Err(bad()),
    }
}

fn parse_value(lx: &mut Lexer<'_>, depth: usize) -> Result<Value, XmlRpcError> {
    if depth > MAX_DEPTH {
        return Err(XmlRpcError::TooDeep);
    }
    let (at, t) = lx.next_structural()?;
    match t {
        Tok::Open(n) if n == "value" => {}
        Tok::Empty(n) if n == "value" => return Ok(Value::Str(String::new())),
        Tok::Eof => return Err(XmlRpcError::Truncated("value")),
        other => return Err(unexpected(at, "<value>", &other)),
    }
    // An untyped <value>text</value> is a string.
    let (at, t) = lx.next()?;
    let v = match t {
        Tok::Close(n) if n == "value" => return Ok(Value::Str(String::new())),
        Tok::Text(s) => {
            // Either untyped string content or whitespace before a typed element.
            match lx.peek_structural()? {
                Tok::Close(n) if n == "value" => {
                    lx.expect_close("value")?;
                    return Ok(Value::Str(s));
                }
                _ if s.trim().is_empty() => return parse_typed_after_ws(lx, depth),
                other => return Err(unexpected(at, "</value>", &other)),
            }
        }
        Tok::Open(n) => parse_typed(lx, &n, at, depth)?,
        Tok::Empty(n) => match n.as_str() {
            "string" => Value::Str(String::new()),
            "array" => Value::Array(Vec::new()),
            "struct" => Value::Struct(Vec::new()),
            _ => return Err(unexpected(at, "a typed value", &Tok::Empty(n))),
        },
        Tok::Eof => return Err(XmlRpcError::Truncated("value")),
        other => return Err(unexpected(at, "a typed value", &other)),
    };
    lx.expect_close("value")?;
    Ok(v)
}

fn parse_typed_after_ws(lx: &mut Lexer<'_>, depth: usize) -> Result<Value, XmlRpcError> {
    let (at, t) = lx.next_structural()?;
    let v = match t {
        Tok::Open(n) => parse_typed(lx, &n, at, depth)?,
        Tok::Eof => return Err(XmlRpcError::Truncated("value")),
        other => return Err(unexpected(at, "a typed value", &other)),
    };
    lx.expect_close("value")?;
    Ok(v)
}

fn parse_typed(lx: &mut Lexer<'_>, name: &str, at: usize, depth: usize) -> Result<Value, XmlRpcError> {
    match name {
        "int" | "i4" => {
            let text = lx.text_until_close(name)?;
            parse_scalar("int", &text)
        }
        "double" => {
            let text = lx.text_until_close(name)?;
            parse_scalar("double", &text)
        }
        "boolean" => {
            let text = lx.text_until_close(name)?;
            parse_scalar("boolean", &text)
        }
        "string" => lx.text_until_close("string").map(Value::Str),
        "array" => {
            if depth + 1 > MAX_DEPTH {
                return Err(XmlRpcError::TooDeep);
            }
            let mut items = Vec::new();
            match lx.peek_structural()? {
                Tok::Empty(n) if n == "data" => {
                    lx.next_structural()?;
                }
                _ => {
                    lx.expect_open("data")?;
                    loop {
                        match lx.peek_structural()? {
                            Tok::Close(n) if n == "data" => {
                                lx.next_structural()?;
                                break;
                            }
                            Tok::Eof => return Err(XmlRpcError::Truncated("array")),
                            _ => items.push(parse_value(lx, depth + 1)?),
                        }
                    }
                }
            }
            lx.expect_close("array")?;
            Ok(Value::Array(items))
        }
        "struct" => {
            if depth + 1 > MAX_DEPTH {
                return Err(XmlRpcError::TooDeep);
            }
            let mut members = Vec::new();
            loop {
                match lx.peek_structural()? {
                    Tok::Close(n) if n == "struct" => {
                        lx.next_structural()?;
                        break;
                    }
                    Tok::Eof => return Err(XmlRpcError::Truncated("struct")),
                    _ => {
                        lx.expect_open("member")?;
                        lx.expect_open("name")?;
                        let key = lx.text_until_close("name")?;
                        let v = parse_value(lx, depth + 1)?;
                        lx.expect_close("member")?;
                        members.push((key, v));
                    }
                }
            }
            Ok(Value::Struct(members))
        }
        other => Err(unexpected(
            at,
            "int, i4, double, boolean, string, array or struct",
            &Tok::Open(other.into()),
        )),
    }
}

fn document(bytes: &[u8]) -> Result<&str, XmlRpcError> {
    if bytes.len() > MAX_DOCUMENT_BYTES {
        return Err(XmlRpcError::TooLarge(bytes.len()));
    }
    std::str::from_utf8(bytes).map_err(|e| XmlRpcError::NotUtf8(e.valid_up_to()))
}

/// Decodes a methodResponse.
pub fn decode_response(bytes: &[u8]) -> Result<Response, XmlRpcError> {
    let src = document(bytes)?;
    let mut lx = Lexer::new(src);
    lx.expect_open("methodResponse")?;
    let (at, t) = lx.next_structural()?;
    let resp = match t {
        Tok::Open(n) if n == "params" => {
            lx.expect_open("param")?;
            let v = parse_value(&mut lx, 0)?;
            lx.expect_close("param")?;
            lx.expect_close("params")?;
            Response::Value(v)
        }
        Tok::Open(n) if n == "fault" => {
            let v = parse_value(&mut lx, 0)?;
            lx.expect_close("fault")?;
            let code = v.member("faultCode").and_then(Value::as_i32);
            let message = v.member("faultString").and_then(Value::as_str);
            match (code, message) {
                (Some(code), Some(m)) => Response::Fault {
                    code,
                    message: m.to_string(),
                },
                _ => return Err(XmlRpcError::BadFault),
            }
        }
        Tok::Eof => return Err(XmlRpcError::Truncated("methodResponse")),
        other => return Err(unexpected(at, "<params> or <fault>", &other)),
    };
    lx.expect_close("methodResponse")?;
    lx.expect_eof()?;
    Ok(resp)
}

/// Decodes a methodCall.
pub fn decode_call(bytes: &[u8]) -> Result<Call, XmlRpcError> {
    let src = document(bytes)?;
    let mut lx = Lexer::new(src);
    lx.expect_open("methodCall")?;
    lx.expect_open("methodName")?;
    let method = lx.text_until_close("methodName")?.trim().to_string();
    if method.is_empty() {
        return Err(XmlRpcError::BadScalar {
            kind: "methodName",
            text: String::new(),
        });
    }
    let mut params = Vec::new();
    match lx.peek_structural()? {
        Tok::Empty(n) if n == "params" => {
            lx.next_structural()?;
        }
        Tok::Open(n) if n == "params" => {
            lx.next_structural()?;
            loop {
                match lx.peek_structural()? {
                    Tok::Close(n) if n == "params" => {
                        lx.next_structural()?;
                        break;
                    }
                    Tok::Eof => return Err(XmlRpcError::Truncated("params")),
                    _ => {
                        lx.expect_open("param")?;
                        params.push(parse_value(&mut lx, 0)?);
                        lx.expect_close("param")?;
                    }
                }
            }
        }
        _ => {}
    }
    lx.expect_close("methodCall")?;
    lx.expect_eof()?;
    Ok(Call { method, params })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Value {
        Value::Array(vec![
            Value::Int(0),
            Value::Int(-7),
            Value::Double(-425.125),
            Value::Double(1e-9),
            Value::Bool(true),
            Value::Str("a<b & \"c\" \u{00e9}".into()),
            Value::Array(vec![]),
            Value::Struct(vec![("k".into(), Value::doubles(&[1.0, 2.5]))]),
        ])
    }

    #[test]
    fn call_round_trip() {
        let doc = encode_call("MoveL", &[sample(), Value::Int(3)]).unwrap();
        let call = decode_call(doc.as_bytes()).unwrap();
        assert_eq!(call.method, "MoveL");
        assert_eq!(call.params, vec![sample(), Value::Int(3)]);
    }

    #[test]
    fn response_and_fault_round_trip() {
        let doc = encode_response(&sample()).unwrap();
        assert_eq!(
            decode_response(doc.as_bytes()).unwrap(),
            Response::Value(sample())
        );
        let doc = encode_fault(-506, "Method 'GetDO' not defined");
        assert_eq!(
            decode_response(doc.as_bytes()).unwrap(),
            Response::Fault {
                code: -506,
                message: "Method 'GetDO' not defined".into()
            }
        );
    }

    #[test]
    fn decodes_python_style_documents() {
        // What Python's xmlrpc.client/server write: newlines, <int>, untyped-free.
        let doc = b"<?xml version='1.0'?>\n<methodResponse>\n<params>\n<param>\n<value><array><data>\n\
<value><int>0</int></value>\n<value><double>152.0</double></value>\n<value><i4>-3</i4></value>\n\
<value>plain</value>\n<value><string></string></value>\n<value><boolean>0</boolean></value>\n\
</data></array></value>\n</param>\n</params>\n</methodResponse>\n";
        let r = decode_response(doc).unwrap();
        assert_eq!(
            r,
            Response::Value(Value::Array(vec![
                Value::Int(0),
                Value::Double(152.0),
                Value::Int(-3),
                Value::Str("plain".into()),
                Value::Str(String::new()),
                Value::Bool(false),
            ]))
        );
        let fault = b"<?xml version='1.0'?>\n<methodResponse>\n<fault>\n<value><struct>\n<member>\n\
<name>faultCode</name>\n<value><int>-502</int></value>\n</member>\n<member>\n<name>faultString</name>\n\
<value><string>MoveL expects a 33-element array, got 32</string></value>\n</member>\n</struct></value>\n\
</fault>\n</methodResponse>\n";
        assert!(matches!(
            decode_response(fault).unwrap(),
            Response::Fault { code: -502, .. }
        ));
    }

    #[test]
    fn rejects_every_truncation() {
        let doc = encode_response(&sample()).unwrap();
        let doc = doc.trim_end();
        for cut in 0..doc.len() {
            if !doc.is_char_boundary(cut) {
                continue;
            }
            let r = decode_response(&doc.as_bytes()[..cut]);
            assert!(r.is_err(), "prefix of {cut} bytes decoded: {r:?}");
        }
        let call = encode_call(
            "GetInverseKin",
            &[Value::Int(0), Value::doubles(&[1.0; 6]), Value::Int(-1)],
        )
        .unwrap();
        let call = call.trim_end();
        for cut in 0..call.len() {
            if call.is_char_boundary(cut) {
                assert!(decode_call(&call.as_bytes()[..cut]).is_err(), "call prefix {cut}");
            }
        }
    }

    #[test]
    fn rejects_wrong_types_and_bad_scalars() {
        let bad = [
            "<methodResponse><params><param><value><int>12x</int></value></param></params></methodResponse>",
            "<methodResponse><params><param><value><int>99999999999</int></value></param></params></methodResponse>",
            "<methodResponse><params><param><value><double>nan</double></value></param></params></methodResponse>",
            "<methodResponse><params><param><value><double>inf</double></value></param></params></methodResponse>",
            "<methodResponse><params><param><value><double>1e999</double></value></param></params></methodResponse>",
            "<methodResponse><params><param><value><boolean>2</boolean></value></param></params></methodResponse>",
            "<methodResponse><params><param><value><base64>AA==</base64></value></param></params></methodResponse>",
            "<methodResponse><params><param><value><nil/></value></param></params></methodResponse>",
            "<methodResponse><fault><value><struct><member><name>faultCode</name><value><string>x</string></value></member></struct></value></fault></methodResponse>",
            "<methodResponse><params><param><value><int>1</int></value></param></params></methodResponse><extra/>",
            "<methodResponse><params><param><value><int>1</double></value></param></params></methodResponse>",
            "<methodCall><methodName></methodName></methodCall>",
            "<!DOCTYPE x [<!ENTITY a \"aaaa\">]><methodResponse></methodResponse>",
            "<methodResponse><params><param><value><string>&bogus;</string></value></param></params></methodResponse>",
            "<methodResponse><params><param><value><string>&#xFFFFFFFF;</string></value></param></params></methodResponse>",
            "<methodResponse><params><param><value><string>a & b</string></value></param></params></methodResponse>",
            "<methodResponse><params><param><value><int <>1</int></value></param></params></methodResponse>",
            "",
            "garbage",
        ];
        for doc in bad {
            assert!(decode_response(doc.as_bytes()).is_err(), "accepted {doc}");
        }
        assert!(decode_call(b"<methodResponse/>").is_err());
    }

    #[test]
    fn rejects_non_utf8_and_huge_documents() {
        let mut doc = encode_response(&Value::Str("x".into())).unwrap().into_bytes();
        let i = doc.iter().position(|b| *b == b'x').unwrap();
        doc[i] = 0xFF;
        assert!(matches!(decode_response(&doc), Err(XmlRpcError::NotUtf8(_))));
        let huge = vec![b' '; MAX_DOCUMENT_BYTES + 1];
        assert!(matches!(decode_response(&huge), Err(XmlRpcError::TooLarge(_))));
    }

    #[test]
    fn nesting_is_limited_both_ways() {
        let mut v = Value::Int(1);
        for _ in 0..(MAX_DEPTH + 2) {
            v = Value::Array(vec![v]);
        }
        assert!(matches!(encode_response(&v), Err(XmlRpcError::TooDeep)));
        // A hand-built deep document (what a hostile peer would send).
        let depth = 10_000;
        let mut doc = String::from("<methodResponse><params><param>");
        for _ in 0..depth {
            doc.push_str("<value><array><data>");
        }
        doc.push_str("<value><int>1</int></value>");
        for _ in 0..depth {
            doc.push_str("</data></array></value>");
        }
        doc.push_str("</param></params></methodResponse>");
        assert!(matches!(
            decode_response(doc.as_bytes()),
            Err(XmlRpcError::TooDeep)
        ));
        // Just inside the limit decodes.
        let mut ok = Value::Int(1);
        for _ in 0..MAX_DEPTH {
            ok = Value::Array(vec![ok]);
        }
        let doc = encode_response(&ok).unwrap();
        assert_eq!(decode_response(doc.as_bytes()).unwrap(), Response::Value(ok));
    }

    #[test]
    fn non_finite_doubles_are_not_encoded() {
        assert!(matches!(
            encode_call("SetSpeed", &[Value::Double(f64::NAN)]),
            Err(XmlRpcError::NonFinite(_))
        ));
    }

    #[test]
    fn entities_cdata_and_comments() {
        let doc = "<?xml version=\"1.0\"?><!-- hi --><methodResponse><params><param><value><string>&lt;&#65;&#x42;<![CDATA[<raw>]]></string></value></param></params></methodResponse>";
        assert_eq!(
            decode_response(doc.as_bytes()).unwrap(),
            Response::Value(Value::Str("<AB<raw>".into()))
        );
    }

    #[test]
    fn random_bytes_never_panic() {
        // A cheap deterministic fuzz: mutate a valid document byte by byte.
        let doc = encode_response(&sample()).unwrap().into_bytes();
        let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
        for _ in 0..3000 {
            let mut d = doc.clone();
            for _ in 0..4 {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                let i = (x as usize) % d.len();
                d[i] = (x >> 32) as u8;
            }
            let _ = decode_response(&d);
            let _ = decode_call(&d);
        }
    }
}
